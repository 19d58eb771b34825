"""The starts' pseudo-inverse by the Cholesky factor where it provably cuts nothing, against
the eigen-decomposition of every Gram matrix (before).

The Phong family's start solves a linear least-squares problem per channel at each of 32
trial values of h (`phongfit._start`), each by the pseudo-inverse of a (1 + 2M)^2 Gram
matrix: with 128 lights, K = 257. `psd_pinv` now inverts by the Cholesky factor where
`1 / |L^-1|_F^2` (no more than the least eigenvalue) is at least the cut-off times the trace
(no less than the largest), and by the eigen-decomposition, as before, elsewhere; GGX's and
Strauss's starts use it for their lights' intensities (at most `START_LIGHTS` lights).

On experiment 11's problems (128² sphere, one directional light per image, noise 0.001, Ia
and IL[0] known): Phong at 1, 8, 32 and 128 images, GGX and Strauss at 128, float64 and
float32. Each way runs in processes of its own (a compiled fit holds the pseudo-inverse it
was traced with), the two ways' processes in turn, twice; each process times the median of
3 warm fits per row, and a row's figure is the median over its processes. Also recorded:
the fit's parameters both ways (largest difference) and the evaluations on every pixel.

Writes experiments/results/27_start_pinv.md.
Run: `python experiments/27_start_pinv.py` (about 25 minutes on 2 cores); `python
experiments/27_start_pinv.py MODEL PRECISION` runs one model in one precision and writes
`27_start_pinv_MODEL_PRECISION.md`.
"""

import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
from _results import commit as results_commit  # noqa: E402
from _results import publish, way_rows, way_worker, ways_in_turn  # noqa: E402

NOISE = 1e-3
CASES = (("phong", (1, 8, 32, 128)), ("ggx", (128,)), ("strauss", (128,)))
MODES = ("Cholesky where it holds (as fit does)", "eigen-decomposition always (before)")
ROUNDS = 2


def worker(mode: str, model: str, precision: str) -> list:
    """Per image count: render time, warm fit time (median of 3), parameters, steps."""
    import phongfit._start as start_module

    if mode == MODES[1]:
        start_module._scaled_pinv = start_module._eigh_pinv
    return way_worker(model, precision, dict(CASES)[model], NOISE)


def main(only=None) -> None:
    """Every case, or `only` = (model, precision), whose table is written to a file of its
    own (`27_start_pinv_MODEL_PRECISION.md`)."""
    precisions = ("float64", "float32") if only is None else (only[1],)
    cases = [(model, precision, counts) for model, counts in CASES for precision in precisions
             if only is None or model == only[0]]
    runs = ways_in_turn(__file__, MODES, cases, ROUNDS)
    lines = [f"# The starts' pseudo-inverse (commit {results_commit()})", "",
             f"Experiment 11's problems: 128² sphere, one directional light per image, noise "
             f"{NOISE:g}, Ia and IL[0] known. Fit: the median over {ROUNDS} processes per way "
             "(the ways' processes in turn) of each one's median of 3 warm fits, s, and over "
             "rendering every image (its median of 3). Parameter difference: the largest of "
             "any entry between the two ways' fits; steps: evaluations on every pixel, "
             "Cholesky / before.", "",
             "| model | precision | images | render (ms) | fit, Cholesky where it holds | "
             "fit, eigen-decomposition (before) | speed-up | parameter difference | steps |",
             "|---|---|---|---|---|---|---|---|---|"]
    lines += way_rows(runs, MODES, cases)
    publish("27_start_pinv" if only is None else f"27_start_pinv_{only[0]}_{only[1]}", lines)


if __name__ == "__main__":
    if len(sys.argv) > 1 and sys.argv[1] == "--worker":
        print(json.dumps(worker(*sys.argv[2:5])))
    else:
        main(tuple(sys.argv[1:3]) if len(sys.argv) == 3 else None)
