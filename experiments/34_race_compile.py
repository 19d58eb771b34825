"""The cold fit: its compile with the race's rounds reading their ends' normal equations
from the solves that reached them, against the code before (`BEFORE`), which evaluated each
round's end and each start's winning end again; and a later process's first fit with
`phongfit.keep_compiled` (its compiled fits kept on disk by an earlier process).

A `jit(_solve)` of GGX or Strauss holds the model's normal equations (a pass over the
pixels) wherever a solve or a round evaluates them, and XLA compiles each copy in full: on
GGX's 1-image problem of three lights, thirteen copies before, ten now. The rounds of
`phongfit.fitting._starts._settled` now take the loss, J^T J and J^T r at a round's end from
its solve (`solve_normals`: those of its last point accepted), and the projection's three
per-channel solves are one mapped solve (`phongfit._project`).

Each way runs in processes of its own, importing phongfit from its checkout: this tree
("now", as `fit` does; no cache), `BEFORE` checked out in a temporary git worktree
("before"; no cache), and this tree in a later process whose `keep_compiled` folder an
earlier process of this tree filled ("now, kept"; the folder is filled once per model and
precision, by a process not timed here). Per round the first two run in turn (which goes
first alternating between rounds), then the third; `ROUNDS` rounds. Per model (GGX and
Strauss, whose race the change is in, and Phong, which has no race and only carries J^T r
along; `CASES`, or `model:precision ...` given), precision and problem (experiment 11's: 1
image of three lights and 128 images of one light each, noise 0.001, `fit`'s default
saturation, so the tops of the highlights are left out as a user's fit leaves them): the
backend compile of `jit(_solve)` (JAX's log of compiles), the wall time of the first fit of
those shapes in the process (tracing, lowering and compiling everything) and the CPU time
the process spent in it (every thread; on this shared machine a steadier measure than the
wall time), the median of 3 warm fits, the RMS and the parameters.

Run: `python experiments/34_race_compile.py [MODEL:PRECISION ...]` (about 40 minutes for
`CASES`); writes experiments/results/34_race_compile.md.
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
MODES = ("now", "before", "now, kept")
# (model, precision): the default run's, about 40 minutes on 2 cores (every model and
# precision, `model:precision ...` on the command line, takes about twice as long)
CASES = (("ggx", "float64"), ("ggx", "float32"), ("strauss", "float64"), ("phong", "float64"))
PROBLEMS = ((1, 3), (128, 1))  # (images, lights on in each)
NOISE = 0.001
SATURATION = 1.0  # fit's default for images given as arrays
ROUNDS = 2


def worker(model: str, precision: str, problems: str, kept: str | None = None) -> list:
    """Per problem of `problems` ("1x3,128x1": images x lights on in each): `_solve`'s
    backend compile, the first fit's wall time, the median of 3 warm fits, the RMS, the
    parameters (in this process, whose phongfit is its way's; with its compiled fits kept
    in the folder `kept`, `phongfit.keep_compiled`)."""
    compiles = []

    class Compiles(logging.Handler):
        def emit(self, record):
            found = re.search(r"Finished XLA compilation of jit\(_solve\) in ([0-9.e-]+) s",
                              record.getMessage())
            if found:
                compiles.append(float(found.group(1)))

    import jax

    if kept is not None:
        import phongfit as pf

        jax.config.update("jax_enable_x64", precision == "float64")
        pf.keep_compiled(kept)
    jax.config.update("jax_log_compiles", True)
    for name in ("jax._src.interpreters.pxla", "jax._src.dispatch"):
        logger = logging.getLogger(name)
        logger.addHandler(Compiles())
        logger.setLevel(logging.DEBUG)
        logger.propagate = False
    rows = []
    for count, per_image in (map(int, p.split("x")) for p in problems.split(",")):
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


def _run(checkout: Path, model: str, precision: str, problems, kept: Path | None = None):
    env = {**os.environ, "PYTHONPATH": str(checkout), "JAX_PLATFORMS": "cpu"}
    named = ",".join(f"{count}x{per_image}" for count, per_image in problems)
    done = subprocess.run([sys.executable, __file__, "--worker", model, precision, named,
                           *([] if kept is None else [str(kept)])],
                          capture_output=True, text=True, env=env, cwd=checkout)
    if done.returncode != 0:
        raise SystemExit(f"{model} {precision} ({checkout}): "
                         f"{done.stderr.strip().splitlines()[-1]}")
    return json.loads(done.stdout)


def main(cases, before_commit: str = BEFORE, problems=PROBLEMS, stem: str = "34_race_compile",
         heading: str = "The cold fit: one site per round, and compiled fits kept") -> None:
    """Every way of `MODES` on `cases` and `problems`, "before" at `before_commit`; the
    table written to results/`stem`.md under `heading` (experiment 35 runs it too)."""
    root = Path(__file__).resolve().parent.parent
    runs = {}
    with tempfile.TemporaryDirectory() as tmp:
        before = Path(tmp) / "before"
        subprocess.run(["git", "worktree", "add", "--detach", "-q", str(before),
                        before_commit],
                       check=True, cwd=root)
        try:
            for model, precision in cases:
                kept = Path(tmp) / f"kept-{model}-{precision}"
                _run(root, model, precision, problems, kept)  # fills the folder
                for turn in range(ROUNDS):
                    pair = MODES[:2] if turn % 2 == 0 else MODES[1::-1]
                    for mode in (*pair, MODES[2]):
                        rows = _run(before if mode == MODES[1] else root, model, precision,
                                    problems, kept if mode == MODES[2] else None)
                        runs.setdefault((model, precision, mode), []).append(rows)
                        print(model, precision, mode, json.dumps(rows), file=sys.stderr,
                              flush=True)
        finally:
            subprocess.run(["git", "worktree", "remove", "--force", str(before)], cwd=root)
    publish(stem, _table(runs, cases, before_commit, problems, heading))


def _table(runs, cases, before_commit, problems, heading) -> list:
    import numpy as np

    now, old, kept = MODES
    lines = [f"# {heading} (commit {STARTED} against {before_commit})", "",
             f"Experiment 11's problems, noise {NOISE}, saturation {SATURATION}; {ROUNDS} "
             "processes per way. Compile: XLA's backend compile of `jit(_solve)`. First "
             "fit: its wall time in a process that had fitted no data of those shapes, and "
             "the CPU time of the process's threads in it; for `now, kept`, a process whose "
             "`keep_compiled` folder an earlier one filled. Warm: the median of 3 fits after "
             "it. Each cell: the median over the processes; the RMS gap and the largest "
             f"parameter difference are {now}'s less {old}'s.", "",
             f"| model | precision | images x lights | compile (s), {now} / {old} | "
             f"first fit (s), {now} / {old} / {kept} | first fit, CPU (s), {now} / {old} | "
             f"warm fit (ms), {now} / {old} | RMS gap | largest parameter difference "
             "(absolute) |", "|---|---|---|---|---|---|---|---|---|"]
    for model, precision in cases:
        ways = [runs[(model, precision, mode)] for mode in MODES]
        for at, (count, per_image) in enumerate(problems):
            def cells(key, ways, scale=1.0, digits=1):
                return " / ".join(
                    f"{statistics.median(r[at][key] for r in rows) * scale:.{digits}f}"
                    for rows in ways)

            a, b = (np.asarray(ways[i][0][at]["params"]) for i in (0, 1))
            gap = ways[0][0][at]["rmse"] - ways[1][0][at]["rmse"]
            lines.append(f"| {model} | {precision} | {count} x {per_image} | "
                         f"{cells('compile_s', ways[:2])} | {cells('first_s', ways)} | "
                         f"{cells('first_cpu_s', ways[:2])} | "
                         f"{cells('warm_s', ways[:2], 1e3, 0)} | {gap:.1e} | "
                         f"{float(np.max(np.abs(a - b))):.1e} |")
    return lines


if __name__ == "__main__":
    if sys.argv[1:2] == ["--worker"]:
        print(json.dumps(worker(*sys.argv[2:6])))
    else:
        main([tuple(case.split(":")) for case in sys.argv[1:]] or CASES)
