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
"""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
from _results import module  # noqa: E402

BEFORE = "425ed49"  # the last commit before the change
CASES = (("ggx", "float64"), ("strauss", "float64"), ("ggx", "float32"))
PROBLEMS = ((1, 3), (8, 1), (128, 1))  # (images, lights on in each)

if __name__ == "__main__":
    race_compile = module("race_compile", "34_race_compile.py")
    race_compile.main([tuple(case.split(":")) for case in sys.argv[1:]] or CASES,
                      before_commit=BEFORE, problems=PROBLEMS, stem="35_skip_refine",
                      heading="The race's winner straight to the solve on every pixel")
