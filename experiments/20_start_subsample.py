"""The start's subsample against many-image convergence: is a smaller one as good, and how
much faster?

GGX and Strauss refine each of their starts (eight or four) on a subsample of the pixels
before the solve on every pixel, and that refinement is most of their fit's time: it holds
at most `START_VALUES` pixel-images (65536: 8 images of 8192 pixels), so with many images
each start is refined on nearly all the data. This experiment fits random noise-free
photometric-stereo problems with the subsample as it is and with a quarter of it (16384
pixel-images; the step limit of the refinement scaled with it, as `REFINE_WORK` is), and
counts the problems each solves, beside the time of each fit.

Problems: a sphere, plane-and-sphere or cylinder at 64², seen by a random pinhole camera
(as in experiment 10), 16 images with one directional light each (the first makes a
visible highlight), intensities in [0.1, 2], Ia and IL[0] known; materials in experiment
10's ranges. A problem counts as solved when the fit's RMS residual is below 1e-6 of the
data's. At 64² each image has 2000-3000 masked pixels, so the subsample as it is holds every
pixel (the refinement runs on all the data) and the quarter holds 1024 pixels of each image.
Each fit is timed once, after a first fit of the same problem that compiles it; `compare`
is off (the Phong yardstick is not timed).

Writes experiments/results/20_start_subsample.md.
Run: `python experiments/20_start_subsample.py [PROBLEMS]` (default 30 per model; about 30
minutes on 2 cores).
"""

import importlib.util
import statistics
import sys
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)
import numpy as np  # noqa: E402

import data_synth as ds  # noqa: E402
import phongfit as pf  # noqa: E402
import phongfit.fitting._observe as observe  # noqa: E402
import phongfit.fitting._starts as starts_module  # noqa: E402

sys.path.insert(0, str(Path(__file__).parent))
from _results import commit as results_commit  # noqa: E402
from _results import publish  # noqa: E402

_spec = importlib.util.spec_from_file_location(
    "convergence", Path(__file__).parent / "10_global_convergence.py")
convergence = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(convergence)

IMAGES = 16
SIZE = 64
SUBSAMPLES = (observe.START_VALUES, observe.START_VALUES // 4)


def problem(model: str, seed: int):
    rng = np.random.default_rng(10_000 + seed)
    shape = str(rng.choice(["sphere", "plane-sphere", "cylinder"]))
    camera = ds.Pinhole(eye=tuple(ds._geometry._unit(rng.normal(size=3) * [0.3, 0.3, 0.1]
                                                     + [0, 0.2, 1]) * 4))
    scene = ds.make_scene(shape, size=SIZE, num_lights=IMAGES, camera=camera,
                          seed=int(rng.integers(2**31)),
                          light_kind="directional").phongfit_scene()
    truth = convergence.material(model, rng, seed, IMAGES)
    images = [np.asarray(pf.render(truth, scene, model=model, lights=[k]))
              for k in range(IMAGES)]
    known = {"Ia": np.asarray(truth.Ia).tolist(),
             "IL": [np.asarray(truth.IL[0]).tolist()] + [None] * (IMAGES - 1)}
    return scene, images, known, truth


def use_subsample(values: int) -> None:
    """The start's subsample holds at most `values` pixel-images; the refinement's step limit
    follows it, as it follows START_VALUES in the library."""
    observe.START_VALUES = values
    starts_module.REFINE_WORK = starts_module.REFINE_STEPS * values


def main(count: int) -> None:
    commit = results_commit()
    rows, failures = [], []
    for model in ("ggx", "strauss"):
        for values in SUBSAMPLES:
            use_subsample(values)
            times, fitted, ok = [], {}, set()
            for seed in range(count):
                scene, images, known, truth = problem(model, seed)
                mask = np.asarray(scene.gbuffer.mask)
                rms = float(np.sqrt(np.mean(np.stack(images)[:, mask] ** 2)))
                options = dict(model=model, known=known, saturation=None, compare=False,
                               lights=[[k] for k in range(IMAGES)])
                pf.fit(scene, images, **options)  # compiles (where the shapes are new)
                begin = time.perf_counter()
                result = pf.fit(scene, images, **options)
                times.append(time.perf_counter() - begin)
                ratio = result.rmse / rms
                if ratio < 1e-6:
                    ok.add(seed)
                else:
                    failures.append(f"| {model} | {values} | {seed} | "
                                    f"{convergence._describe(model, truth)} | {ratio:.2e} | "
                                    f"{convergence._describe(model, result.params)} |")
                fitted[seed] = np.asarray(pf.get_model(model).to_vector(result.params))
                print(f"{model} {values} {seed}: rmse/data {ratio:.1e}, {times[-1]:.2f} s",
                      flush=True)
            if values == SUBSAMPLES[0]:
                reference, reference_ok = fitted, ok
            both = ok & reference_ok
            gap = max((float(np.max(np.abs(fitted[s] - reference[s]))) for s in both),
                      default=float("nan"))
            rows.append(f"| {model} | {values} | {len(ok)} of {count} | "
                        f"{statistics.median(times):.2f} | {min(times):.2f} | "
                        f"{max(times):.2f} | {sum(times):.1f} | {gap:.1e} |")
    use_subsample(SUBSAMPLES[0])
    lines = [f"# The start's subsample against many-image convergence (commit {commit})", "",
             f"{count} random noise-free problems per model: {SIZE}² shapes, {IMAGES} images "
             "of one directional light each, Ia and IL[0] known, float64. Warm fit times "
             "(one each, after a fit that compiled it).", "",
             "| model | subsample (pixel-images) | solved | median s | min s | max s | "
             "total s | largest difference from the first row's parameters (problems both "
             "solve) |",
             "|---|---|---|---|---|---|---|---|", *rows, ""]
    if failures:
        lines += ["| model | subsample | seed | truth | rmse / data rms | fitted |",
                  "|---|---|---|---|---|---|", *failures]
    else:
        lines += ["Every problem solved with either subsample."]
    publish("20_start_subsample", lines)


if __name__ == "__main__":
    main(int(sys.argv[1]) if len(sys.argv) > 1 else 30)
