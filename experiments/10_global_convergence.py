"""Global convergence: the share of random noise-free problems on which the fit's default start
reaches the global optimum, for every model.

Problems: a sphere, plane-and-sphere or cylinder at 32², seen by a random pinhole camera, 1-4
point or directional lights (the first makes a visible highlight), intensities in [0.1, 2],
Ia and IL[0] known, the rest fitted. Materials, by model (the issue's ranges):

- Phong family: ra, rd, rs uniform in [0.05, 1], h log-uniform in [1, 200];
- Strauss: c uniform in [0.02, 1], s in [0, 0.95], m in [0, 1], t = 0 (opaque, its default);
- GGX: base colour uniform in [0.02, 1], roughness in [0.05, 1], metallic 0 or 1 (half of the
  problems) or uniform in [0, 1], ra in [0.05, 1].

A problem counts as solved when the fit's RMS residual is below 1e-6 of the data's RMS (the
data are noise-free, so the global optimum has residual 0). Writes
experiments/results/10_global_convergence_MODEL.md, listing every failure with its seed.

Run: `python experiments/10_global_convergence.py MODEL [PROBLEMS [FIRST]]` (default 500
problems from seed 0; 0.1-1 s a problem on 2 cores, plus compiles). From a FIRST seed other
than 0 (problems no choice of the fit's was made on) it writes
experiments/results/10_global_convergence_MODEL_from_FIRST.md.
"""

import datetime
import os
import platform
import sys
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)
import numpy as np  # noqa: E402

import data_synth as ds  # noqa: E402
import phongfit as pf  # noqa: E402

sys.path.insert(0, str(Path(__file__).parent))
from _results import commit as results_commit  # noqa: E402
from _results import publish  # noqa: E402


def material(model: str, rng, seed: int, num_lights: int):
    """The truth of `model`, in the ranges of the module docstring."""
    intensities = rng.uniform(0.1, 2, 3), rng.uniform(0.1, 2, (num_lights, 3))
    if model == "strauss":
        return pf.StraussParams(rng.uniform(0.02, 1, 3), float(rng.uniform(0, 0.95)),
                                float(rng.uniform(0, 1)), 0.0, *intensities)
    if model == "ggx":
        metallic = float(rng.choice([0.0, 1.0])) if seed % 2 else float(rng.uniform(0, 1))
        return pf.GGXParams(rng.uniform(0.02, 1, 3), float(rng.uniform(0.05, 1)), metallic,
                            rng.uniform(0.05, 1, 3), *intensities)
    h = float(np.exp(rng.uniform(0, np.log(200))))
    return pf.PhongParams(rng.uniform(0.05, 1, 3), rng.uniform(0.05, 1, 3),
                          rng.uniform(0.05, 1, 3), h, *intensities)


def problem(model: str, seed: int):
    rng = np.random.default_rng(seed)
    num_lights = int(rng.integers(1, 5))
    shape = str(rng.choice(["sphere", "plane-sphere", "cylinder"]))
    kind = str(rng.choice(["point", "directional"]))
    camera = ds.Pinhole(eye=tuple(ds._geometry._unit(rng.normal(size=3) * [0.3, 0.3, 0.1]
                                                     + [0, 0.2, 1]) * 4))
    scene = ds.make_scene(shape, size=32, num_lights=num_lights, camera=camera,
                          seed=int(rng.integers(2**31)), light_kind=kind).phongfit_scene()
    truth = material(model, rng, seed, num_lights)
    image = np.asarray(pf.render(truth, scene, model=model))
    known = {"Ia": np.asarray(truth.Ia).tolist(),
             "IL": [np.asarray(truth.IL[0]).tolist()] + [None] * (num_lights - 1)}
    return scene, image, known, truth


def _describe(model: str, params) -> str:
    spec = pf.get_model(model)
    parts = spec.split(np.asarray(spec.to_vector(params)), params.IL.shape[0])
    return ", ".join(f"{k} {float(np.asarray(v)):.3g}" for k, v in parts.items()
                     if k in spec.params_type.SCALARS)


def main(model: str, count: int = 500, first: int = 0) -> None:
    commit = results_commit()  # the code that runs, read before it runs
    solved, failures, begin = 0, [], time.perf_counter()
    for seed in range(first, first + count):
        scene, image, known, truth = problem(model, seed)
        mask = np.asarray(scene.gbuffer.mask)
        data_rms = float(np.sqrt(np.mean(image[mask] ** 2)))
        result = pf.fit(scene, image, model=model, known=known, saturation=None)
        ratio = result.rmse / data_rms
        if ratio < 1e-6:
            solved += 1
        else:
            failures.append(f"| {seed} | {_describe(model, truth)} | {ratio:.2e} | "
                            f"{_describe(model, result.params)} |")
        print(f"{model} {seed}: rmse/data {ratio:.1e}", flush=True)
    elapsed = time.perf_counter() - begin
    machine = (f"{platform.machine()}, {os.cpu_count()} cores, CPU only, "
               f"JAX {jax.__version__}")
    lines = [f"# Global convergence of {model} ({machine}; commit {commit}; "
             f"{datetime.date.today()})", "",
             f"{solved} of {count} random noise-free problems solved (seeds {first} to "
             f"{first + count - 1}) "
             f"({100 * solved / count:.1f}%), float64, {elapsed:.0f} s in all (compiles "
             "included).", ""]
    if failures:
        lines += ["| seed | truth | rmse / data rms | fitted |", "|---|---|---|---|",
                  *failures]
    publish(f"10_global_convergence_{model}" + (f"_from_{first}" if first else ""), lines)


if __name__ == "__main__":
    main(sys.argv[1], *(int(a) for a in sys.argv[2:4]))
