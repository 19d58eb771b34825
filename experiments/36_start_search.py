"""The starts' search of their shape parameters on the coarse subsample (as `fit` does,
`phongfit.fitting._starts._search`), against the search on the whole start's subsample
(before).

Each model's starts search a shape parameter (the Phong family's h, GGX's roughness,
Strauss's smoothness) by a grid and golden section, each trial a linear fit over the
pixels; the fits that factor each start into its parameters still read the start's
subsample. On experiment 11's noisy 8-image GGX problem the starts took 67 ms of a 219 ms
fit, and a linear fit's cost is in its pixels: the coarse subsample the race reads (at
most 4096 pixel-images, a quarter of them the brightest by the model's highlight) holds an
eighth of the start's 49k there. Data no larger than the coarse subsample (experiment 10's
32² problems) is searched as before. This experiment fits both ways:

- Convergence: experiment 22's problems (experiment 20's 64² shapes, a random pinhole
  camera, 16 images of one directional light each, Ia and IL[0] known, materials in
  experiment 10's ranges, Gaussian noise `NOISE`), GGX and Strauss, float64: in how many
  both ways reach the same optimum (RMS residuals within `SAME` of each other, relative), or
  which is lower, and the warm fit times (one each, after a fit that compiled it).
- Scale: experiment 11's problems (128² sphere, one directional light per image, noise
  `NOISE`, Ia and IL[0] known) at `COUNTS` images, Phong, GGX and Strauss, float64 and
  float32: the median of 3 warm fits each way against rendering every image (median of 3),
  the RMS gap and the largest parameter difference. Each (model, precision) runs in a
  process of its own. With `--lights 3`, the scale part alone, three lights on in each
  image (image i has lights i, i+1, i+2 of max(N, 3), as experiment 11's).

`compare` is off (the Phong yardstick fit is not timed).

With `--sizes`, what the drift of this machine's timings does not move: `jit(_solve)`'s fused
kernels and serialised executable both ways (the search's linear fits on a second shape are
a second copy of their code in the program).

Writes experiments/results/36_start_search.md (with `--lights 3`,
36_start_search_3_lights.md; with `--sizes`, 36_start_search_sizes.md).
Run: `python experiments/36_start_search.py [PROBLEMS]` (default 30 per model; about 40
minutes on 2 cores), `python experiments/36_start_search.py --lights 3` (about 25),
`python experiments/36_start_search.py --sizes` (a few minutes).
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
    scale_cases,
    scale_rows,
    solve_size,
    two_way_scale,
    worker_pairs,
)

NOISE = 1e-3
SAME = 1e-9
COUNTS = (1, 2, 4, 8, 32, 128)
MODELS = ("phong", "ggx", "strauss")
MODES = ("search on the coarse subsample (as fit does)", "search on the start's subsample "
         "(before)")


def use(mode: str) -> None:
    """`fit`'s starts with their search on the coarse subsample or on the start's (compiled
    fits dropped, so that none made the other way is reused)."""
    import jax

    import phongfit.fitting._starts as starts_module

    if not hasattr(starts_module, "_coarse_search"):
        starts_module._coarse_search = starts_module._search
    starts_module._search = (starts_module._coarse_search if mode == MODES[0]
                             else lambda model, data: None)
    jax.clear_caches()


def scale_worker(model: str, precision: str, per_image: int = 1) -> list:
    """Per image count: render time, and per mode the warm fit's time, RMS and
    parameters."""
    return two_way_scale(model, precision, COUNTS, NOISE, MODES, use, per_image)


def _scale_table(scale, per_image: int) -> list:
    lights = "one directional light" if per_image == 1 else f"{per_image} directional lights"
    return [f"128² sphere, {lights} per image, noise {NOISE:g}, Ia and IL[0] known. "
            "Render = median of 3 of rendering every image with only its own lights; fit = "
            "median of 3 warm fits each way (s, and over the render). RMS gap: (coarse - "
            "before) / before; parameter difference: the largest of any entry.", "",
            "| model | precision | images | render (ms) | fit, search on the coarse "
            "subsample | fit, on the start's subsample (before) | speed-up | RMS gap | "
            "parameter difference |", "|---|---|---|---|---|---|---|---|---|", *scale]


def main(count: int) -> None:
    commit = results_commit()
    scale = scale_rows(__file__, MODES, models=MODELS)
    rows, differ = noisy_same_optimum(count, MODES, use, NOISE, SAME, "on the coarse")
    lines = [f"# The starts' search on the coarse subsample (commit {commit})", "",
             *convergence_lines(count, rows, differ, "starts' search",
                                ("on the coarse", "on the start's"), NOISE, SAME)]
    lines += ["## Scale: experiment 11's problems", "", *_scale_table(scale, 1)]
    publish("36_start_search", lines)


def main_lights(per_image: int) -> None:
    """The scale part alone, `per_image` lights on in each image."""
    commit = results_commit()
    scale = scale_rows(__file__, MODES, models=MODELS, extra=(str(per_image),))
    publish(f"36_start_search_{per_image}_lights", [
        f"# The starts' search on the coarse subsample, {per_image} lights per image "
        f"(commit {commit})", "", "## Scale: experiment 11's problems", "",
        *_scale_table(scale, per_image)])


SIZE_PROBLEMS = ((1, 3), (8, 1))  # (images, lights on in each)
SIZE_CASES = (("ggx", "float64"), ("strauss", "float64"), ("phong", "float64"))


def size_worker(model: str, precision: str) -> list:
    """Per problem of `SIZE_PROBLEMS` and way of `MODES`: `jit(_solve)`'s fused kernels and
    serialised size (what a later process reads from the compilation cache), in this
    process."""
    rows = []
    for count, per_image in SIZE_PROBLEMS:
        for row, fit, _ in scale_cases(model, precision, [count], NOISE, per_image):
            for mode in MODES:
                use(mode)
                rows.append({"count": count, "per_image": per_image, "mode": mode,
                             **solve_size(fit)[1]})
    return rows


def sizes() -> None:
    lines = [f"# The starts' search on the coarse subsample: the program's size (commit "
             f"{results_commit()})", "",
             "`jit(_solve)` compiled for experiment 11's problems (noise "
             f"{NOISE:g}) in one process per case, the search on the coarse subsample (as "
             "`fit` does) and on the start's (before): fused kernels in the optimised HLO "
             "and the serialised executable (MB).", "",
             "| model | precision | images x lights | fused kernels, coarse / before | "
             "executable (MB), coarse / before |", "|---|---|---|---|---|"]
    for model, precision, count, per_image, now, old in worker_pairs(
            __file__, SIZE_CASES, SIZE_PROBLEMS, MODES):
        lines.append(f"| {model} | {precision} | {count} x {per_image} | "
                     f"{now['fusions']} / {old['fusions']} | {now['bytes'] / 1e6:.2f} / "
                     f"{old['bytes'] / 1e6:.2f} |")
    publish("36_start_search_sizes", lines)


if __name__ == "__main__":
    if sys.argv[1:2] == ["--size-worker"]:
        print(json.dumps(size_worker(*sys.argv[2:4])))
        raise SystemExit
    if sys.argv[1:2] == ["--sizes"]:
        sizes()
        raise SystemExit
    if len(sys.argv) > 1 and sys.argv[1] == "--scale":
        print(json.dumps(scale_worker(sys.argv[2], sys.argv[3], *map(int, sys.argv[4:]))))
    elif len(sys.argv) > 2 and sys.argv[1] == "--lights":
        main_lights(int(sys.argv[2]))
    else:
        main(int(sys.argv[1]) if len(sys.argv) > 1 else 30)
