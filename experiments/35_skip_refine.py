"""The race's winner straight to the solve on every pixel where the start's subsample is most
of the pixels: the cold fit, a later process's first fit with `keep_compiled`, and the warm
fit, against the code before (`BEFORE`), which refined the winner on the start's subsample
first wherever the race ran on a coarser one.

`fit` races its starts on a coarse subsample (at most 4096 pixel-images), refines the winner
on the start's subsample (at most 8192 pixels of an image), then solves on every pixel. On a
small image the start's subsample is most of the pixels (8192 of a 128² sphere's 12.9k), so
the refinement is the solve on every pixel done twice, at nearly its cost, and a second
solve in the compiled program. Now (`phongfit.fitting._starts.refines`) the winner is
refined there only where every pixel holds more than `REFINE_OVER` (2) times the start's
pixel-images; else the solve on every pixel goes on from the winner.

The comparison is experiment 34's (its worker, processes and table; `ROUNDS` processes per
way, the two ways in turn, then "now, kept"), on experiment 11's problems with noise 0.001
and `fit`'s default saturation: 1 image of three lights and 8 images of one light each
(the start's subsample 8192 and 65536 of 12.9k and 103k pixel-images: no refinement now),
and 128 images of one light each (65536 of 1.65M: refined both ways, the same code, a
control for this machine's drift). GGX and Strauss, whose race has several starts, in
float64; GGX in float32.

Run: `python experiments/35_skip_refine.py [MODEL:PRECISION ...]` (about 35 minutes);
writes experiments/results/35_skip_refine.md.

The compiled program's size, which this machine's drift does not move: `--sizes` compiles
`jit(_solve)` for the same cases and the two problems the change is in, both ways in one
process of this tree (`REFINE_OVER` 2, as `fit` does, and 0, which refines wherever the race
ran on a coarser subsample, as before), and records its fused kernels (in the optimised
HLO), its serialised executable's size (what a later process reads from the compilation
cache) and a fit's steps on every pixel. Run: `python experiments/35_skip_refine.py --sizes`
(about five minutes); writes experiments/results/35_skip_refine_sizes.md.
"""

import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
from _results import (  # noqa: E402
    STARTED,
    module,
    publish,
    scale_cases,
    solve_size,
    worker_pairs,
)

BEFORE = "425ed49"  # the last commit before the change
CASES = (("ggx", "float64"), ("strauss", "float64"), ("ggx", "float32"))
PROBLEMS = ((1, 3), (8, 1), (128, 1))  # (images, lights on in each)

CHANGED = PROBLEMS[:2]  # the problems the change is in
WAYS = ((2, "now"), (0, "before"))  # REFINE_OVER


def size_worker(model: str, precision: str) -> list:
    """Per problem of `CHANGED` and way of `WAYS`: `jit(_solve)`'s fused kernels and
    serialised size, and a fit's steps on every pixel (in this process)."""
    import jax

    from phongfit.fitting import _starts

    rows = []
    for count, per_image in CHANGED:
        for row, fit, _ in scale_cases(model, precision, [count], 0.001, per_image, 1.0):
            for over, way in WAYS:
                _starts.REFINE_OVER = over
                jax.clear_caches()
                result, size, data, start_data = solve_size(fit)
                rows.append({"count": count, "per_image": per_image, "way": way,
                             "refines": _starts.refines(data, start_data), **size,
                             "steps": int(result.steps)})
    return rows


def sizes(cases) -> None:
    lines = [f"# The race's winner straight to the solve on every pixel: the program's size "
             f"(commit {STARTED})", "",
             "`jit(_solve)` compiled for experiment 11's problems (noise 0.001, saturation "
             "1.0) in one process per case, now (`REFINE_OVER` = 2) and before (0: the "
             "winner refined on the start's subsample wherever the race ran on a coarser "
             "one): fused kernels in the optimised HLO, the serialised executable (MB), and "
             "the steps of a fit's solve on every pixel.", "",
             "| model | precision | images x lights | refined now | fused kernels, now / "
             "before | executable (MB), now / before | steps on every pixel, now / before |",
             "|---|---|---|---|---|---|---|"]
    for model, precision, count, per_image, now, old in worker_pairs(
            __file__, cases, CHANGED, [way for _, way in WAYS], key="way"):
        lines.append(f"| {model} | {precision} | {count} x {per_image} | "
                     f"{now['refines']} | {now['fusions']} / {old['fusions']} | "
                     f"{now['bytes'] / 1e6:.2f} / {old['bytes'] / 1e6:.2f} | "
                     f"{now['steps']} / {old['steps']} |")
    publish("35_skip_refine_sizes", lines)


if __name__ == "__main__":
    if sys.argv[1:2] == ["--size-worker"]:
        print(json.dumps(size_worker(*sys.argv[2:4])))
        raise SystemExit
    if sys.argv[1:2] == ["--sizes"]:
        sizes(CASES)
        raise SystemExit
    race_compile = module("race_compile", "34_race_compile.py")
    race_compile.main([tuple(case.split(":")) for case in sys.argv[1:]] or CASES,
                      before_commit=BEFORE, problems=PROBLEMS, stem="35_skip_refine",
                      heading="The race's winner straight to the solve on every pixel")
