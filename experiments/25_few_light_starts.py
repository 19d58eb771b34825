"""Starts from the images of a few lights: the same optimum, and at what cost?

GGX's and Strauss's starts solve linear least-squares problems over every light, each by the
eigen-decomposition of a (1 + 3M)^2 (GGX) Gram matrix; at 128 images that was about half of
a GGX fit. Since the race of starts solves for the material alone (experiment 24), a start's
intensities do not matter, so with more than `START_LIGHTS` (16) lights on, the starts are
made from the images of 16 lights (`phongfit.fitting._starts.start_lights`) and each start's
intensities are then the best ones for its material over every image. This experiment fits
both ways: from the few lights' images (as `fit` does now) and from every image (as before,
`START_LIGHTS` made larger than any count).

- **Global convergence.** Experiment 20's random problems (64² sphere, plane-and-sphere or
  cylinder, a random pinhole camera, materials in experiment 10's ranges, Ia and IL[0]
  known), with 48 images of one directional light each, noise-free, float64: the problems
  each way solves (RMS residual below 1e-6 of the data's), and whether both reach the same
  optimum.
- **Scale.** Experiment 11's problems (128² sphere, one directional light per image, noise
  0.001, Ia and IL[0] known) at 32, 64 and 128 images (at 16 or fewer the two ways are the
  same code), float64 and float32: the median of 3 warm fits each way, after a fit that
  compiles it (one warm fit of GGX at 128 images in float64 took 7.42 s in the first run,
  against 3.5-4.0 s in three by hand: this machine's spread), against the time to render
  every image (median of 3), as experiment 11 measures it. Each (model, precision) runs in
  its own process.

`compare` is off (the Phong yardstick fit is not timed).

Writes experiments/results/25_few_light_starts.md.
Run: `python experiments/25_few_light_starts.py [PROBLEMS]` (default 10 per model; about 35
minutes on 2 cores).
"""

import json
import statistics
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
from _results import commit as results_commit  # noqa: E402
from _results import module, problems_each_way, publish, scale_rows, two_way_scale  # noqa: E402

NOISE = 1e-3
SOLVED = 1e-6
IMAGES = 48
COUNTS = (32, 64, 128)
MODES = ("few lights (as fit does)", "every light (before)")


def use(mode: str) -> None:
    """`fit` makes its starts from a few lights' images or from every image (compiled fits
    dropped, so that none made the other way is reused)."""
    import jax

    import phongfit.fitting._starts as starts_module

    starts_module.START_LIGHTS = 16 if mode == MODES[0] else 10**9
    jax.clear_caches()


def convergence(count: int) -> tuple[list, list]:
    """Rows of the table of experiment 20's problems at `IMAGES` images, and rows of those
    that one way solves and the other does not, or whose optima differ."""
    import jax

    jax.config.update("jax_enable_x64", True)
    import numpy as np

    import phongfit as pf

    many = module("many", "20_start_subsample.py")
    many.IMAGES = IMAGES
    rows, differ = [], []
    for model in ("ggx", "strauss"):
        problems = {seed: many.problem(model, seed)[:3] for seed in range(count)}
        scale = {seed: float(np.sqrt(np.mean(np.concatenate(
            [np.asarray(image)[np.asarray(scene.gbuffer.mask)] for image in images]) ** 2)))
            for seed, (scene, images, _) in problems.items()}
        fits = problems_each_way(
            model, MODES, use, count, problems.__getitem__,
            lambda seed, result: f"rmse/data {result.rmse / scale[seed]:.1e}")
        out = {mode: {seed: (result.rmse / scale[seed], seconds,
                             np.asarray(pf.get_model(model).to_vector(result.params)))
                      for seed, (result, seconds) in fits[mode].items()}
               for mode in MODES}
        for mode in MODES:
            times = [out[mode][s][1] for s in range(count)]
            solved = sum(out[mode][s][0] < SOLVED for s in range(count))
            rows.append(f"| {model} | {mode} | {solved} of {count} | "
                        f"{statistics.median(times):.2f} | {min(times):.2f} | "
                        f"{max(times):.2f} | {sum(times):.1f} |")
        largest = 0.0
        for seed in range(count):
            a, b = out[MODES[0]][seed], out[MODES[1]][seed]
            both = a[0] < SOLVED and b[0] < SOLVED
            difference = float(np.max(np.abs(a[2] - b[2])))
            if both:
                largest = max(largest, difference)
            else:
                differ.append(f"| {model} | {seed} | {a[0]:.2e} | {b[0]:.2e} | "
                              f"{difference:.2e} |")
        rows.append(f"| {model} | largest parameter difference where both solve: "
                    f"{largest:.1e} | | | | | |")
    return rows, differ


def scale_worker(model: str, precision: str) -> list:
    """Per image count: render time, and per mode the warm fit's time and its RMS."""
    return two_way_scale(model, precision, COUNTS, NOISE, MODES, use)


def main(count: int) -> None:
    commit = results_commit()
    scale = scale_rows(__file__, MODES)
    rows, differ = convergence(count)
    lines = [f"# Starts from the images of a few lights (commit {commit})", "",
             f"## Global convergence: {count} random problems per model", "",
             f"Experiment 20's problems (64² shapes, a random pinhole camera) with {IMAGES} "
             "images of one directional light each, Ia and IL[0] known, noise-free, float64. "
             f"Solved: RMS residual below {SOLVED:g} of the data's RMS. Warm fit times (one "
             "each, after a fit that compiled it).", "",
             "| model | starts from | solved | median s | min s | max s | total s |",
             "|---|---|---|---|---|---|---|", *rows, ""]
    if differ:
        lines += ["Problems that one way solves and the other does not (RMS residual over "
                  "the data's):", "",
                  "| model | seed | few lights | every light | largest parameter difference |",
                  "|---|---|---|---|---|", *differ, ""]
    else:
        lines += ["Every problem was solved both ways.", ""]
    lines += ["## Scale: experiment 11's problems", "",
              f"128² sphere, one directional light per image, noise {NOISE:g}, Ia and IL[0] "
              "known. Render = median of 3 of rendering every image with only its own light; "
              "fit = median of 3 warm fits each way (s, and over the render). RMS gap: "
              "(few - every) / every; parameter difference: the largest of any entry.", "",
              "| model | precision | images | render (ms) | fit, few lights | fit, every "
              "light (before) | speed-up | RMS gap | parameter difference |",
              "|---|---|---|---|---|---|---|---|---|", *scale]
    publish("25_few_light_starts", lines)


if __name__ == "__main__":
    if len(sys.argv) > 1 and sys.argv[1] == "--scale":
        print(json.dumps(scale_worker(sys.argv[2], sys.argv[3])))
    else:
        main(int(sys.argv[1]) if len(sys.argv) > 1 else 10)
