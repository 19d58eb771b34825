"""The cold fit's compile with the race's rounds reading their ends' normal equations from
the solves that reached them, against the code before (`BEFORE`), which evaluated each
round's end and each start's winning end again.

A `jit(_solve)` of GGX or Strauss holds the model's normal equations (a pass over the
pixels) wherever a solve or a round evaluates them, and XLA compiles each copy in full: on
GGX's 1-image problem of three lights, thirteen copies, most of the compile of a cold fit.
The rounds of `phongfit.fitting._starts._settled` now take the loss, J^T J and J^T r at a
round's end from its solve (`solve_normals`: those of its last point accepted), and the
projection's three per-channel solves are one mapped solve (`phongfit._project`).

Both ways run in processes of their own, each importing phongfit from its checkout: this
tree ("one site per round", as `fit` does now) and `BEFORE` checked out in a temporary git
worktree ("before"), in turn (which goes first alternating between rounds), `ROUNDS` rounds.
Per model (GGX and Strauss, whose race the change is in, and Phong, which has no race and
only carries J^T r along), precision and problem (experiment 11's: 1 image of three lights,
16 and 128 images of one light each, noise 0.001, `fit`'s default saturation, so the tops
of the highlights are left out as a user's fit leaves them): the backend compile of
`jit(_solve)` (JAX's log of compiles), the wall time of the first fit of those shapes in the
process (tracing, lowering and compiling everything; no persistent cache) and the CPU time
the process spent in it (every thread; on this shared machine a steadier measure than the
wall time), the median of 3
warm fits, the RMS and the parameters.

Run: `python experiments/34_race_compile.py` (about 40 minutes); writes
experiments/results/34_race_compile.md.
"""

import json
import logging
import os
import re
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
from _results import STARTED, publish, scale_cases  # noqa: E402

BEFORE = "7f80749"  # the last commit before the change
MODES = ("one site per round", "before")
MODELS = ("ggx", "strauss", "phong")
PROBLEMS = ((1, 3), (16, 1), (128, 1))  # (images, lights on in each)
NOISE = 0.001
SATURATION = 1.0  # fit's default for images given as arrays
ROUNDS = 2


def worker(model: str, precision: str) -> list:
    """Per problem: `_solve`'s backend compile, the first fit's wall time, the median of 3
    warm fits, the RMS, the parameters (in this process, whose phongfit is its way's)."""
    compiles = []

    class Compiles(logging.Handler):
        def emit(self, record):
            found = re.search(r"Finished XLA compilation of jit\(_solve\) in ([0-9.e-]+) s",
                              record.getMessage())
            if found:
                compiles.append(float(found.group(1)))

    import jax

    jax.config.update("jax_log_compiles", True)
    for name in ("jax._src.interpreters.pxla", "jax._src.dispatch"):
        logger = logging.getLogger(name)
        logger.addHandler(Compiles())
        logger.setLevel(logging.DEBUG)
        logger.propagate = False
    rows = []
    for count, per_image in PROBLEMS:
        for row, fit, vector in scale_cases(model, precision, [count], NOISE, per_image,
                                            SATURATION):
            compiles.clear()
            start, cpu = time.perf_counter(), _cpu()
            result = fit()
            row.update(per_image=per_image, first_s=time.perf_counter() - start,
                       first_cpu_s=_cpu() - cpu, compile_s=sum(compiles), warm_s=_median(fit),
                       rmse=result.rmse, params=vector(result))
            rows.append(row)
    return rows


def _cpu() -> float:
    """This process's CPU time so far (user and system, every thread), in seconds."""
    usage = resource.getrusage(resource.RUSAGE_SELF)
    return usage.ru_utime + usage.ru_stime


def _median(fit) -> float:
    times = []
    for _ in range(3):
        start = time.perf_counter()
        fit()
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def _run(checkout: Path, model: str, precision: str) -> list:
    env = {**os.environ, "PYTHONPATH": str(checkout), "JAX_PLATFORMS": "cpu"}
    done = subprocess.run([sys.executable, __file__, "--worker", model, precision],
                          capture_output=True, text=True, env=env, cwd=checkout)
    if done.returncode != 0:
        raise SystemExit(f"{model} {precision} ({checkout}): "
                         f"{done.stderr.strip().splitlines()[-1]}")
    return json.loads(done.stdout)


def main() -> None:
    root = Path(__file__).resolve().parent.parent
    runs = {}
    with tempfile.TemporaryDirectory() as tmp:
        before = Path(tmp) / "before"
        subprocess.run(["git", "worktree", "add", "--detach", "-q", str(before), BEFORE],
                       check=True, cwd=root)
        try:
            for model in MODELS:
                for precision in ("float64", "float32"):
                    for turn in range(ROUNDS):
                        for mode in MODES[::-1] if turn % 2 else MODES:
                            checkout = root if mode == MODES[0] else before
                            rows = _run(checkout, model, precision)
                            runs.setdefault((model, precision, mode), []).append(rows)
                            print(model, precision, mode, json.dumps(rows), file=sys.stderr,
                                  flush=True)
        finally:
            subprocess.run(["git", "worktree", "remove", "--force", str(before)], cwd=root)
    publish("34_race_compile", _table(runs))


def _table(runs) -> list:
    import numpy as np

    new, old = MODES
    lines = [f"# One site per round: the cold fit's compile (commit {STARTED} against "
             f"{BEFORE})", "",
             f"Experiment 11's problems, noise {NOISE}, saturation {SATURATION}; {ROUNDS} "
             "processes per way, in turn. Compile: XLA's backend compile of `jit(_solve)`; "
             "first fit: its wall time in a process that had compiled no fit of those "
             "shapes (no persistent cache), and the CPU time of the process's threads in "
             "it; warm: the median of 3 fits after it. Each cell: "
             f"{new} / {old}, the median over the processes.", "",
             "| model | precision | images x lights | compile (s) | first fit (s) | "
             "first fit, CPU (s) | warm fit (ms) | RMS gap | largest parameter difference "
             "(absolute) |", "|---|---|---|---|---|---|---|---|---|"]
    for model in MODELS:
        for precision in ("float64", "float32"):
            mine, theirs = runs[(model, precision, new)], runs[(model, precision, old)]
            for at, (count, per_image) in enumerate(PROBLEMS):
                def both(key, scale=1.0, digits=1):
                    return " / ".join(
                        f"{statistics.median(r[at][key] for r in rows) * scale:.{digits}f}"
                        for rows in (mine, theirs))

                a, b = np.asarray(mine[0][at]["params"]), np.asarray(theirs[0][at]["params"])
                gap = mine[0][at]["rmse"] - theirs[0][at]["rmse"]
                difference = float(np.max(np.abs(a - b)))
                lines.append(f"| {model} | {precision} | {count} x {per_image} | "
                             f"{both('compile_s')} | {both('first_s')} | {both('first_cpu_s')} | "
                             f"{both('warm_s', 1e3, 0)} | {gap:.1e} | {difference:.1e} |")
    return lines


if __name__ == "__main__":
    if sys.argv[1:2] == ["--worker"]:
        print(json.dumps(worker(*sys.argv[2:4])))
    else:
        main()
