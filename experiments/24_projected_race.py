"""The race of starts on the material alone, the intensities projected out: the same optimum,
and at what cost?

GGX's and Strauss's colours are linear in the light intensities, so at each material the
intensities that fit best solve a linear problem (`phongfit._project`). Since that module,
the race of starts solves for the material alone (5 parameters for GGX), each evaluation
finding the best intensities for it, where it had solved for the material and three
intensities per light (p = 389 at 128 images). This experiment fits both ways: with the
projection (as `fit` does now) and without (as before, `projection` made to return None).

- **Same optimum.** Experiment 22's 30 random problems per model (64² shapes, 16 images of
  one directional light each, Ia and IL[0] known, noise 0.001, float64): the RMS residuals
  within 1e-9 of each other (relative), or which is lower.
- **Scale.** Experiment 11's problems (128² sphere, one directional light per image, noise
  0.001, Ia and IL[0] known) at 1, 8, 32 and 128 images, float64 and float32: one warm fit each
  way, after a fit that compiles it, against the time to render every image (median of 3),
  as experiment 11 measures it. Each (model, precision) runs in its own process.

`compare` is off (the Phong yardstick fit is not timed).

Writes experiments/results/24_projected_race.md.
Run: `python experiments/24_projected_race.py [PROBLEMS]` (default 30 per model; about 30
minutes on 2 cores).
"""

import json
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
from _results import commit as results_commit  # noqa: E402
from _results import noisy_same_optimum, publish, scale_cases, scale_rows  # noqa: E402

NOISE = 1e-3
SAME = 1e-9
COUNTS = (1, 8, 32, 128)
MODES = ("projected (as fit does)", "whole (before)")


def use(mode: str) -> None:
    """`fit` races its starts with the projection or without (compiled fits dropped, so that
    none made the other way is reused)."""
    import jax

    import phongfit._project as project_module
    import phongfit.fitting._fit as fit_module

    fit_module.projection = (project_module.projection if mode == MODES[0]
                             else lambda *args: None)
    jax.clear_caches()


def same_optimum(count: int) -> list:
    """Rows for the table of experiment 22's problems, and rows of those whose optima
    differ."""
    return noisy_same_optimum(count, MODES, use, NOISE, SAME, "the projected race's")


def scale_worker(model: str, precision: str) -> list:
    """Per image count: render time, and per mode the warm fit's time and its RMS."""
    rows = []
    for row, fit, vector in scale_cases(model, precision, COUNTS, NOISE):
        for mode in MODES:
            use(mode)
            fit()
            begin = time.perf_counter()
            result = fit()
            row[mode] = (time.perf_counter() - begin, result.rmse, vector(result))
        print(json.dumps(row), file=sys.stderr, flush=True)
        rows.append(row)
    return rows


def main(count: int) -> None:
    commit = results_commit()
    scale = scale_rows(__file__, MODES)
    rows, differ = same_optimum(count)
    lines = [f"# The race of starts with the intensities projected out (commit {commit})", "",
             f"## Same optimum: {count} random problems per model", "",
             "Experiment 22's problems (64² shapes, 16 images of one directional light each, "
             f"Ia and IL[0] known), Gaussian noise {NOISE:g}, float64. The same optimum: RMS "
             f"residuals within {SAME:g} of each other (relative). Warm fit times (one each, "
             "after a fit that compiled it).", "",
             "| model | race | median s | min s | max s | total s |",
             "|---|---|---|---|---|---|", *rows, ""]
    if differ:
        lines += ["Problems whose optima differ (RMS residual over the noise):", "",
                  "| model | seed | projected | whole | relative gap | largest parameter "
                  "difference |", "|---|---|---|---|---|---|", *differ, ""]
    else:
        lines += ["Every problem reached the same optimum both ways.", ""]
    lines += ["## Scale: experiment 11's problems", "",
              f"128² sphere, one directional light per image, noise {NOISE:g}, Ia and IL[0] "
              "known. Render = median of 3 of rendering every image with only its own light; "
              "one warm fit each way (s, and over the render). RMS gap: (projected - whole) / "
              "whole; parameter difference: the largest of any entry.", "",
              "| model | precision | images | render (ms) | fit, projected | fit, whole "
              "(before) | speed-up | RMS gap | parameter difference |",
              "|---|---|---|---|---|---|---|---|---|", *scale]
    publish("24_projected_race", lines)


if __name__ == "__main__":
    if len(sys.argv) > 1 and sys.argv[1] == "--scale":
        print(json.dumps(scale_worker(sys.argv[2], sys.argv[3])))
    else:
        main(int(sys.argv[1]) if len(sys.argv) > 1 else 30)
