"""One pass over the pixels per point a solve evaluates, against two more per solve (before).

Each solve (`phongfit._solve.solve_normals`) used to make a pass over the pixels at its
start for the solver's scaling, another there for its first evaluation, and, in the fit on
every pixel and its polishes, one more at the answer for the J^T J and |r|^2 the report
reads. Now the pass at the start serves the first evaluation too (`First`), and the answer's
J^T J and |r|^2 are those the solver kept from evaluating it (its state's aux). The way
before is rebuilt here by ignoring `First` and making the pass at the answer again, so that
both ways compute the same points; only the passes differ.

On experiment 11's problems (128² sphere, one directional light per image, noise 0.001, Ia
and IL[0] known): every model at 8 and 128 images, float64 and float32. Each way runs in
processes of its own, the two ways' processes in turn, twice, the way run first alternating
(experiment 27 found the way run first up to 30% slower with identical code); each process
times the median of 3 warm fits per row, and a row's figure is the median over its
processes. Also recorded: the fit's parameters both ways (largest difference) and the
solve's evaluations on every pixel (its passes there now; before, two more).

Writes experiments/results/28_passes_per_solve.md.
Run: `python experiments/28_passes_per_solve.py` (about 20 minutes on 2 cores).
"""

import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
from _results import commit as results_commit  # noqa: E402
from _results import publish, way_rows, way_worker, ways_in_turn  # noqa: E402

NOISE = 1e-3
COUNTS = (8, 128)
MODELS = ("phong", "ggx", "strauss")
MODES = ("one pass per evaluation (as fit does)", "two passes more per solve (before)")
ROUNDS = 2


def _before():
    """The passes of the way before: the first evaluation makes its own pass, and the fit's
    solves make one more at their answer."""
    import phongfit._solve as solve_module
    import phongfit.fitting._bounds as bounds_module
    import phongfit.fitting._fit as fit_module
    import phongfit.fitting._texture_model as texture_module

    compress, normals = solve_module._compress, solve_module.solve_normals

    def without_first(theta, data, normal_fn, bounds, first=None):
        return compress(theta, data, normal_fn, bounds)

    def pass_at_the_answer(phi0, data, solver, *, max_steps, callback=None,
                           normal_fn=solve_module.normal_equations, bounds=None):
        phi, result, steps, _ = normals(phi0, data, solver, max_steps=max_steps,
                                        callback=callback, normal_fn=normal_fn, bounds=bounds)
        return phi, result, steps, normal_fn(phi, data)

    solve_module._compress = without_first
    # (solve_from drops them: no pass there)
    for module in (fit_module, bounds_module, texture_module):
        module.solve_normals = pass_at_the_answer


def worker(mode: str, model: str, precision: str) -> list:
    """Per image count: render time, warm fit time (median of 3), parameters, steps."""
    if mode == MODES[1]:
        _before()
    return way_worker(model, precision, COUNTS, NOISE)


def main() -> None:
    cases = [(model, precision, COUNTS) for model in MODELS
             for precision in ("float64", "float32")]
    runs = ways_in_turn(__file__, MODES, cases, ROUNDS, alternate=True)
    lines = [f"# One pass per evaluation (commit {results_commit()})", "",
             f"Experiment 11's problems: 128² sphere, one directional light per image, noise "
             f"{NOISE:g}, Ia and IL[0] known. Fit: the median over {ROUNDS} processes per way "
             "(the ways' processes in turn, the first alternating) of each one's median of 3 "
             "warm fits, s, and over rendering every image (its median of 3). Parameter "
             "difference: the largest of any entry between the two ways' fits; steps: the "
             "solve's evaluations on every pixel (now / before), each a pass over every pixel "
             "now, with two more passes per solve before.", "",
             "| model | precision | images | render (ms) | fit, one pass per evaluation | "
             "fit, two passes more (before) | speed-up | parameter difference | steps |",
             "|---|---|---|---|---|---|---|---|---|"]
    publish("28_passes_per_solve", lines + way_rows(runs, MODES, cases, digits=2))


if __name__ == "__main__":
    if len(sys.argv) > 1 and sys.argv[1] == "--worker":
        print(json.dumps(worker(*sys.argv[2:5])))
    else:
        main()
