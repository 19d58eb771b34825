"""The look-ahead stop: what stopping where the next step could only confirm the answer
saves, and that it ends where optimistix's own test does.

The fit on every pixel (and its polishes at and off a bound) runs `LookAheadLM`
(`phongfit/_lookahead.py`): optimistix's Levenberg-Marquardt that also stops where the
Gauss-Newton step from the point just accepted is within the tolerances, instead of
evaluating that step (a pass over every pixel) to find it small; it solves for that step
only where the step it proposes could let it stop (`_may_stop`, since ab5a514; the runs at
eac6768 and 30ef615 solved for it at every step). This experiment fits both
ways, with it (as `fit` does) and with optimistix's `LevenbergMarquardt` in its place
(before), on experiment 11's problems: the 128² sphere, one directional light per image,
noise 0.001, Ia and IL[0] known, at 1, 8, 32 and 128 images, each model, float64 and
float32; the median of 5 warm fits each way, the two ways in turn after a fit that compiles
each (the first run, at eac6768, timed 3 of one way and then 3 of the other: its times
spread more than the two ways differ, `26_look_ahead_stop_first.md`), against the time to
render every image (median of 3), as experiment 11 measures it. Each (model, precision)
runs in its own process. `steps`: the solve on every pixel's evaluations (`FitResult.steps`,
with the bound polish's where one ran), with / before. A third way, timed in the same turns:
the look-ahead solved at every accepted step (its gate off), which measures what the gate
saves.

`compare` is off (the Phong yardstick fit is not timed).

Writes experiments/results/26_look_ahead_stop.md.
Run: `python experiments/26_look_ahead_stop.py` (about 35 minutes on 2 cores).
"""

import functools
import json
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
from _results import commit as results_commit  # noqa: E402
from _results import publish, scale_cases, scale_rows  # noqa: E402

NOISE = 1e-3
COUNTS = (1, 8, 32, 128)
REPEATS = 5
MODES = ("look-ahead (as fit does)", "optimistix's test (before)",
         "look-ahead solved at every step")


@functools.cache
def _every_step():
    """`LookAheadLM` with its gate off: the look-ahead solved at every accepted step, as
    before ab5a514 (one class of its own, so that its compiled fit is its own)."""
    import jax.numpy as jnp

    import phongfit._lookahead as lookahead

    class EveryStep(lookahead.LookAheadLM):
        def step(self, *args):
            gate, lookahead._may_stop = lookahead._may_stop, lambda *_: jnp.array(True)
            try:  # (the gate is read as the step is traced)
                return super().step(*args)
            finally:
                lookahead._may_stop = gate

    return EveryStep


def use(mode: str) -> None:
    """`fit`'s solve on every pixel with the look-ahead, without it, or with it solved at
    every step. The ways' solvers are static arguments of the compiled solve, so each way
    keeps its own compiled fit and they can be timed in turn."""
    import lineax as lx

    import phongfit._solve as solve_module
    import phongfit.fitting._fit as fit_module

    if mode == MODES[0]:
        fit_module.make_solver = solve_module.make_solver
    elif mode == MODES[1]:
        fit_module.make_solver = lambda name, rtol, atol, polish=False: \
            solve_module.make_solver(name, rtol, atol)
    else:
        every = _every_step()

        def make(name, rtol, atol, polish=False):
            if polish and name == "lm":
                return every(rtol=rtol, atol=atol, linear_solver=lx.QR())
            return solve_module.make_solver(name, rtol, atol)

        fit_module.make_solver = make


def scale_worker(model: str, precision: str) -> list:
    """Per image count: render time, and per mode the warm fit's time, RMS, parameters and
    steps."""
    rows = []
    for row, fit, vector in scale_cases(model, precision, COUNTS, NOISE):
        first, times = {}, {mode: [] for mode in MODES}
        for mode in MODES:  # compiles each way
            use(mode)
            first[mode] = fit()
        for _ in range(REPEATS):  # in turn, so that the machine's drift falls on both
            for mode in MODES:
                use(mode)
                begin = time.perf_counter()
                fit()
                times[mode].append(time.perf_counter() - begin)
        for mode in MODES:
            result = first[mode]
            row[mode] = (statistics.median(times[mode]), result.rmse, vector(result),
                         result.steps)
        print(json.dumps(row), file=sys.stderr, flush=True)
        rows.append(row)
    return rows


def main() -> None:
    commit = results_commit()
    scale = scale_rows(__file__, MODES, models=("phong", "ggx", "strauss"))
    lines = [f"# The look-ahead stop (commit {commit})", "",
             f"Experiment 11's problems: 128² sphere, one directional light per image, noise "
             f"{NOISE:g}, Ia and IL[0] known. Render = median of 3 of rendering every image "
             "with only its own light; fit = median of 5 warm fits each way, in turn (s, and over "
             "the render). RMS gap: (look-ahead - before) / before; parameter difference: the "
             "largest of any entry; steps: the solve on every pixel's evaluations, with / "
             "before. The last column: the look-ahead solved at every accepted step (its gate "
             "off, as before ab5a514), timed in the same turns.", "",
             "| model | precision | images | render (ms) | fit, look-ahead | fit, before | "
             "speed-up | RMS gap | parameter difference | steps | fit, look-ahead solved at "
             "every step |",
             "|---|---|---|---|---|---|---|---|---|---|---|", *scale]
    publish("26_look_ahead_stop", lines)


if __name__ == "__main__":
    if len(sys.argv) > 1 and sys.argv[1] == "--scale":
        print(json.dumps(scale_worker(sys.argv[2], sys.argv[3])))
    else:
        main()
