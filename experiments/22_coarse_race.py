"""The starts' race on a coarse subsample: does the fit reach the same optimum, and how much
faster?

GGX and Strauss refine each of their starts before the solve on every pixel; on data with
noise no start fits exactly, so every one is refined, and that refinement is most of a fit's
time. Since `best_start` learned the coarse stage, the starts race on a coarse subsample of
the start's (at most `COARSE_VALUES` pixel-images: a quarter of them the brightest by the
model's highlight score, the rest every k-th pixel) and only the winner is refined on the
whole subsample. This experiment fits random photometric-stereo problems with noise both
ways, the race on the coarse subsample (as `fit` does now) and on the whole subsample (as it
did before: `coarse_values` the subsample's size), and compares the optimum each reaches:
the same (RMS residuals within 1e-9 of each other, relative), or which is lower.

Problems: experiment 20's (a sphere, plane-and-sphere or cylinder at 64², a random pinhole
camera, 16 images with one directional light each, Ia and IL[0] known, materials in
experiment 10's ranges; every pixel is in the start's subsample, about 40000 pixel-images,
so the coarse one holds a tenth of them; the first run, with every k-th pixel alone, lost
seed 13 of GGX, a sharp highlight, which the brightest pixels now keep), with Gaussian
noise of standard deviation `NOISE` added to each image. Float64. Each fit is timed once,
after a first fit of the same problem that compiles it; `compare` is off (the Phong
yardstick is not timed).

Writes experiments/results/22_coarse_race.md.
Run: `python experiments/22_coarse_race.py [PROBLEMS]` (default 30 per model; about 20
minutes on 2 cores).
"""

import functools
import sys
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import phongfit.fitting._fit as fit_module  # noqa: E402
from phongfit.fitting import _starts  # noqa: E402
from phongfit.fitting._observe import START_VALUES  # noqa: E402

sys.path.insert(0, str(Path(__file__).parent))
from _results import commit as results_commit  # noqa: E402
from _results import noisy_same_optimum, publish  # noqa: E402

NOISE = 1e-3
SAME = 1e-9
MODES = (("coarse (as fit does)", _starts.COARSE_VALUES), ("whole (before)", START_VALUES))


def use_race(coarse_values: int) -> None:
    """`fit` races its starts on at most `coarse_values` pixel-images (compiled fits are
    dropped, so that none made with the other setting is reused)."""
    fit_module.best_start = functools.partial(_starts.best_start,
                                              coarse_values=coarse_values)
    jax.clear_caches()


def main(count: int) -> None:
    commit = results_commit()
    values = dict(MODES)
    rows, differ = noisy_same_optimum(count, [name for name, _ in MODES],
                                      lambda name: use_race(values[name]), NOISE, SAME,
                                      "the coarse race's")
    lines = ["# The starts' race on a coarse subsample against the whole one "
             f"(commit {commit})", "",
             f"{count} random problems per model: experiment 20's (64² shapes, 16 images of "
             f"one directional light each, Ia and IL[0] known), Gaussian noise {NOISE:g} "
             f"added, float64. The coarse race reads at most {_starts.COARSE_VALUES} "
             f"pixel-images; the whole one the start's subsample (at most {START_VALUES}, "
             "here every pixel). The same optimum: RMS residuals within "
             f"{SAME:g} of each other (relative). Warm fit times (one each, after a fit that "
             "compiled it).", "",
             "| model | race | median s | min s | max s | total s |",
             "|---|---|---|---|---|---|", *rows, ""]
    if differ:
        lines += ["Problems whose optima differ (RMS residual over the noise):", "",
                  "| model | seed | coarse | whole | relative gap | largest parameter "
                  "difference |", "|---|---|---|---|---|---|", *differ]
    else:
        lines += ["Every problem reached the same optimum both ways."]
    publish("22_coarse_race", lines)


if __name__ == "__main__":
    main(int(sys.argv[1]) if len(sys.argv) > 1 else 30)
