"""`phongfit fit` from process start to exit at this commit against commit 74cce31 (before),
whose stored solves were called through `jax.jit` of their export: that compiled again for
arguments committed to the device and under keys a later process did not look up. Here each
is compiled once for its export's own argument types (`phongfit.fitting._stored._compiled`).

Experiment 05's dataset (256², 3 lights, float64, progress on), Phong, GGX and Strauss, each
way with a cache folder of its own: the first run (empty caches: every program traced,
exported and compiled), the second (what a user meets on the next fit of the same shapes)
and `ROUNDS` warm runs taken in turns with the import; and how far the two ways' fitted
parameters are apart. The earlier way runs 74cce31's `phongfit` and `data_synth` (taken with
`git archive`) from a folder of their own.

Writes experiments/results/40_start_up_programs.md. Two runs of designs tried and reverted
(each file names its commit): `40_start_up_programs_split_only.md` (ee09145: the fit's solve
as three stored programs, the starts, their race and the solve on every pixel, which the
read-ahead read on two threads at once) and `40_start_up_programs_ahead.md` (17a8f02: those
three made ready ahead of their calls, a first run compiling them on the read-ahead threads
while the fit's thread exported the next). Neither paid on this machine's two cores.
Run: `python experiments/40_start_up_programs.py` (about 10 minutes on 2 cores).
"""

import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
from _results import _timed, publish  # noqa: E402
from _results import commit as results_commit  # noqa: E402

BEFORE = "74cce31"
ROUNDS = 7
MODELS = ("phong", "ggx", "strauss")
WAYS = {"now": "compiled once for the export's types (as phongfit does)",
        "before": f"jax.jit of the export ({BEFORE}, before)"}


def _sources(tmp: Path) -> dict:
    """Per way, the folder its `phongfit` is imported from."""
    root = Path(__file__).resolve().parent.parent
    before = tmp / "before-sources"
    before.mkdir()
    archive = subprocess.run(["git", "archive", BEFORE, "phongfit", "data_synth"], cwd=root,
                             check=True, capture_output=True).stdout
    subprocess.run(["tar", "-x", "-C", str(before)], input=archive, check=True)
    return {"now": root, "before": before}


def main() -> None:
    commit = results_commit()
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        sources = _sources(tmp)
        dataset = tmp / "sphere"
        subprocess.run([sys.executable, "-m", "phongfit", "synth", "sphere", "--lights", "3",
                        "--size", "256", "--seed", "0", "--out", str(dataset)], check=True,
                       capture_output=True, env={**os.environ, "PHONGFIT_CACHE": str(tmp / "x")})

        def run(key):
            model, way = key
            env = {**os.environ, "PHONGFIT_CACHE": str(tmp / f"cache-{way}"),
                   "PYTHONPATH": str(sources[way])}
            return _timed([sys.executable, "-m", "phongfit", "fit", str(dataset), "--model",
                           model, "--out", str(tmp / f"{model}-{way}.json")], env)

        keys = [(model, way) for model in MODELS for way in WAYS]
        first, second = {}, {}
        for key in keys:
            first[key] = run(key)
            second[key] = run(key)
            print(key, f"first {first[key]:.2f} second {second[key]:.2f}", file=sys.stderr,
                  flush=True)
        imports, warm = [], {key: [] for key in keys}
        for _ in range(ROUNDS):
            imports.append(_timed([sys.executable, "-c", "import jax, optimistix, phongfit"],
                                  os.environ))
            for key in keys:
                warm[key].append(run(key))
                print(key, f"{warm[key][-1]:.2f}", file=sys.stderr, flush=True)
        apart = {}
        for model in MODELS:
            params = [json.loads((tmp / f"{model}-{way}.json").read_text())["params"]
                      for way in WAYS]
            apart[model] = max(_relative(a, b) for a, b in zip(*(_leaves(p) for p in params)))
    base = statistics.median(imports)
    lines = [f"# The fit's stored programs at start-up (commit {commit})", "",
             "`phongfit fit` on 256², 3 lights, float64, progress on, from process start to "
             "exit; each way a cache folder of its own. First run: empty caches. Second: the "
             f"run after it. Warm: the median of {ROUNDS} rounds taken in turns (min-max "
             f"beside), and over the import's median ({base:.2f} s, "
             f"{min(imports):.2f}-{max(imports):.2f}).", "",
             "| model | way | first run (s) | second run (s) | warm (s) | warm over the import "
             "| warm faster than before in rounds |", "|---|---|---|---|---|---|---|"]
    for model, way in keys:
        each = warm[(model, way)]
        faster = sum(a < b for a, b in zip(warm[(model, "now")], warm[(model, "before")]))
        lines.append(f"| {model} | {WAYS[way]} | {first[(model, way)]:.1f} | "
                     f"{second[(model, way)]:.2f} | {statistics.median(each):.2f} "
                     f"({min(each):.2f}-{max(each):.2f}) | +{statistics.median(each) - base:.2f}"
                     f" | {f'{faster} of {ROUNDS}' if way == 'now' else ''} |")
    lines += ["", "Largest relative difference of a fitted parameter between the ways: "
              + ", ".join(f"{model} {apart[model]:.1e}" for model in MODELS) + "."]
    publish("40_start_up_programs", lines)


def _leaves(value) -> list:
    if isinstance(value, dict):
        return [x for key in sorted(value) for x in _leaves(value[key])]
    if isinstance(value, list):
        return [x for item in value for x in _leaves(item)]
    return [] if isinstance(value, str) else [float(value)]  # the model's name: no number


def _relative(a: float, b: float) -> float:
    return abs(a - b) / max(abs(a), abs(b), 1e-300)


if __name__ == "__main__":
    main()
