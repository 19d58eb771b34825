"""The race's hopeless stop: a start given up where the Gauss-Newton model's least |r|^2
lies over `HOPELESS` times the best loss of the starts refined before it
(`phongfit._lookahead.RaceLM`, as `fit` does), against refining every start to its end
(before: the ceiling infinite).

On data with noise no start of GGX or Strauss fits exactly, so the race refines each one;
a start in a poor basin crawled there for hundreds of evaluations (on experiment 11's noisy
1-image GGX problem of three lights, 352 of the race's 422, at 4500 times the best loss).
This experiment fits both ways:

- Convergence: experiment 22's problems (experiment 20's 64² shapes, a random pinhole
  camera, 16 images of one directional light each, Ia and IL[0] known, materials in
  experiment 10's ranges, Gaussian noise `NOISE`), float64: in how many both ways reach the
  same optimum (RMS residuals within `SAME` of each other, relative), or which is lower, and
  the warm fit times (one each, after a fit that compiled it).
- Scale: experiment 11's problems (128² sphere, one directional light per image, noise
  `NOISE`, Ia and IL[0] known) at `COUNTS` images, float64 and float32: the median of 3 warm
  fits each way against rendering every image (median of 3), the RMS gap and the largest
  parameter difference. Each (model, precision) runs in a process of its own. With
  `--lights 3`, the scale part alone, three lights on in each image (image i has lights i,
  i+1, i+2 of max(N, 3), as experiment 11's): where experiment 11 found GGX's and
  Strauss's highest ratios; with `--clipped` too, at 1-8 images, the fit's default
  saturation (pixels at 1 or above in any channel left out, as `fit` does unless told
  otherwise), which cuts the tops of the highlights: the problem on which the crawl above
  was seen.

`compare` is off (the Phong yardstick fit is not timed).

Writes experiments/results/33_hopeless_stop.md (with `--lights 3`,
33_hopeless_stop_3_lights.md).
Run: `python experiments/33_hopeless_stop.py [PROBLEMS]` (default 30 per model; about 35
minutes on 2 cores), `python experiments/33_hopeless_stop.py --lights 3 [--clipped]` (about
25 and 10), which writes 33_hopeless_stop_3_lights.md (or ..._3_lights_clipped.md).
"""

import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
from _results import commit as results_commit  # noqa: E402
from _results import (  # noqa: E402
    convergence_lines,
    noisy_same_optimum,
    publish,
    scale_rows,
    two_way_scale,
)

NOISE = 1e-3
SAME = 1e-9
COUNTS = (1, 2, 4, 8, 32, 128)
CLIPPED = (1, 2, 4, 8)
MODES = ("hopeless stop (as fit does)", "every start to its end (before)")


def use(mode: str) -> None:
    """`fit`'s race with the hopeless stop or without it (compiled fits dropped, so that
    none made the other way is reused)."""
    import jax

    import phongfit.fitting._starts as starts_module
    from phongfit import _lookahead

    starts_module.HOPELESS = _lookahead.HOPELESS if mode == MODES[0] else float("inf")
    jax.clear_caches()


def convergence(count: int) -> tuple[list, list]:
    """Rows of the table of experiment 22's problems, and rows of those whose optima
    differ."""
    return noisy_same_optimum(count, MODES, use, NOISE, SAME, "with the stop")


def scale_worker(model: str, precision: str, per_image: int = 1, clipped: int = 0) -> list:
    """Per image count: render time, and per mode the warm fit's time, RMS and parameters
    (`clipped`: at `CLIPPED` images, the fit's default saturation)."""
    return two_way_scale(model, precision, CLIPPED if clipped else COUNTS, NOISE, MODES, use,
                         per_image, "auto" if clipped else None)


def _scale_table(scale, per_image: int, clipped: bool = False) -> list:
    lights = "one directional light" if per_image == 1 else f"{per_image} directional lights"
    saturation = ("the fit's default saturation (pixels at 1 or above left out)" if clipped
                  else "no pixel left out (saturation None)")
    return [f"128² sphere, {lights} per image, noise {NOISE:g}, Ia and IL[0] known, "
            f"{saturation}. "
            "Render = median of 3 of rendering every image with only its own lights; fit = "
            "median of 3 warm fits each way (s, and over the render). RMS gap: (stop - "
            "before) / before; parameter difference: the largest of any entry.", "",
            "| model | precision | images | render (ms) | fit, hopeless stop | fit, every "
            "start (before) | speed-up | RMS gap | parameter difference |",
            "|---|---|---|---|---|---|---|---|---|", *scale]


def main(count: int) -> None:
    commit = results_commit()
    scale = scale_rows(__file__, MODES)
    rows, differ = convergence(count)
    lines = [f"# The race's hopeless stop (commit {commit})", "",
             *convergence_lines(count, rows, differ, "race", ("hopeless stop", "every start"),
                                NOISE, SAME)]
    lines += ["## Scale: experiment 11's problems", "", *_scale_table(scale, 1)]
    publish("33_hopeless_stop", lines)


def main_lights(per_image: int, clipped: bool) -> None:
    """The scale part alone, `per_image` lights on in each image (`clipped`: the fit's
    default saturation)."""
    commit = results_commit()
    scale = scale_rows(__file__, MODES, extra=(str(per_image), str(int(clipped))))
    publish(f"33_hopeless_stop_{per_image}_lights" + ("_clipped" if clipped else ""), [
        f"# The race's hopeless stop, {per_image} lights per image"
        + (", highlights clipped" if clipped else "") + f" (commit {commit})", "",
        "## Scale: experiment 11's problems", "", *_scale_table(scale, per_image, clipped)])


if __name__ == "__main__":
    if len(sys.argv) > 1 and sys.argv[1] == "--scale":
        print(json.dumps(scale_worker(sys.argv[2], sys.argv[3], *map(int, sys.argv[4:]))))
    elif len(sys.argv) > 2 and sys.argv[1] == "--lights":
        main_lights(int(sys.argv[2]), "--clipped" in sys.argv[3:])
    else:
        main(int(sys.argv[1]) if len(sys.argv) > 1 else 30)
