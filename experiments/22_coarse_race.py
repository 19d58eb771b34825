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
import importlib.util
import statistics
import sys
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)
import numpy as np  # noqa: E402

import phongfit as pf  # noqa: E402
import phongfit.fitting._fit as fit_module  # noqa: E402
from phongfit.fitting import _starts  # noqa: E402
from phongfit.fitting._observe import START_VALUES  # noqa: E402

sys.path.insert(0, str(Path(__file__).parent))
from _results import commit as results_commit  # noqa: E402
from _results import publish  # noqa: E402

_spec = importlib.util.spec_from_file_location(
    "many", Path(__file__).parent / "20_start_subsample.py")
many = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(many)

NOISE = 1e-3
SAME = 1e-9
MODES = (("coarse (as fit does)", _starts.COARSE_VALUES), ("whole (before)", START_VALUES))


def use_race(coarse_values: int) -> None:
    """`fit` races its starts on at most `coarse_values` pixel-images (compiled fits are
    dropped, so that none made with the other setting is reused)."""
    fit_module.best_start = functools.partial(_starts.best_start,
                                              coarse_values=coarse_values)
    jax.clear_caches()


def run(model: str, count: int):
    """Per mode, per seed: `(rmse, seconds, parameter vector)`."""
    out = {}
    for name, values in MODES:
        use_race(values)
        out[name] = {}
        for seed in range(count):
            scene, images, known, _ = many.problem(model, seed)
            rng = np.random.default_rng(20_000 + seed)
            images = [image + NOISE * rng.standard_normal(image.shape) for image in images]
            options = dict(model=model, known=known, saturation=None, compare=False,
                           lights=[[k] for k in range(len(images))])
            pf.fit(scene, images, **options)  # compiles (where the shapes are new)
            begin = time.perf_counter()
            result = pf.fit(scene, images, **options)
            seconds = time.perf_counter() - begin
            vector = np.asarray(pf.get_model(model).to_vector(result.params))
            out[name][seed] = (result.rmse, seconds, vector)
            print(f"{model} {name} {seed}: rmse/noise {result.rmse / NOISE:.6f}, "
                  f"{seconds:.2f} s", flush=True)
    return out


def main(count: int) -> None:
    commit = results_commit()
    rows, differ = [], []
    for model in ("ggx", "strauss"):
        out = run(model, count)
        (coarse_name, _), (whole_name, _) = MODES
        same = lower = higher = 0
        for seed in range(count):
            a, b = out[coarse_name][seed], out[whole_name][seed]
            gap = (a[0] - b[0]) / b[0]
            if abs(gap) <= SAME:
                same += 1
                continue
            lower, higher = lower + (gap < 0), higher + (gap > 0)
            differ.append(f"| {model} | {seed} | {a[0] / NOISE:.6f} | {b[0] / NOISE:.6f} | "
                          f"{gap:+.2e} | {float(np.max(np.abs(a[2] - b[2]))):.2e} |")
        for name, _ in MODES:
            times = [out[name][s][1] for s in range(count)]
            rows.append(f"| {model} | {name} | {statistics.median(times):.2f} | "
                        f"{min(times):.2f} | {max(times):.2f} | {sum(times):.1f} |")
        largest = max(float(np.max(np.abs(out[coarse_name][s][2] - out[whole_name][s][2])))
                      for s in range(count))
        rows.append(f"| {model} | same optimum in {same} of {count}; the coarse race's "
                    f"lower in {lower}, higher in {higher}; largest parameter difference "
                    f"{largest:.1e} | | | | |")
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
