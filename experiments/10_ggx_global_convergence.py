"""GGX: the share of random noise-free problems on which the fit's default start reaches the
global optimum.

Problems: a sphere, plane-and-sphere or cylinder at 32², seen by a random pinhole camera, 1-4
point or directional lights (the first makes a visible highlight), base colour uniform in
[0.02, 1], roughness uniform in [0.05, 1], metallic 0 or 1 (half of the problems) or uniform
in [0, 1], ra in [0.05, 1], intensities in [0.1, 2]; Ia and IL[0] known, the rest fitted. A
problem counts as solved when the fit's RMS residual is below 1e-6 of the data's RMS (the
data are noise-free, so the global optimum has residual 0). Writes
experiments/results/10_ggx_global_convergence.md, listing every failure with its seed.

Run: `python experiments/10_ggx_global_convergence.py [PROBLEMS]` (default 100; about 1 s a
problem on 2 cores, plus compiles).
"""

import datetime
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)
import numpy as np  # noqa: E402

import data_synth as ds  # noqa: E402
import phongfit as pf  # noqa: E402

sys.path.insert(0, str(Path(__file__).parent))
from _results import publish  # noqa: E402


def problem(seed: int):
    rng = np.random.default_rng(seed)
    num_lights = int(rng.integers(1, 5))
    shape = str(rng.choice(["sphere", "plane-sphere", "cylinder"]))
    kind = str(rng.choice(["point", "directional"]))
    camera = ds.Pinhole(eye=tuple(ds._geometry._unit(rng.normal(size=3) * [0.3, 0.3, 0.1]
                                                     + [0, 0.2, 1]) * 4))
    scene = ds.make_scene(shape, size=32, num_lights=num_lights, camera=camera,
                          seed=int(rng.integers(2**31)), light_kind=kind).phongfit_scene()
    metallic = float(rng.choice([0.0, 1.0])) if seed % 2 else float(rng.uniform(0, 1))
    truth = pf.GGXParams(rng.uniform(0.02, 1, 3), float(rng.uniform(0.05, 1)), metallic,
                         rng.uniform(0.05, 1, 3), rng.uniform(0.1, 2, 3),
                         rng.uniform(0.1, 2, (num_lights, 3)))
    image = np.asarray(pf.render(truth, scene))
    known = {"Ia": np.asarray(truth.Ia).tolist(),
             "IL": [np.asarray(truth.IL[0]).tolist()] + [None] * (num_lights - 1)}
    return scene, image, known, truth


def _commit() -> str:
    done = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True,
                          text=True, cwd=Path(__file__).parent)
    return done.stdout.strip() or "unknown"


def main(count: int) -> None:
    solved, failures, begin = 0, [], time.perf_counter()
    for seed in range(count):
        scene, image, known, truth = problem(seed)
        mask = np.asarray(scene.gbuffer.mask)
        data_rms = float(np.sqrt(np.mean(image[mask] ** 2)))
        result = pf.fit(scene, image, model="ggx", known=known, saturation=None)
        if result.rmse < 1e-6 * data_rms:
            solved += 1
        else:
            failures.append(f"| {seed} | {float(truth.roughness):.3f} | "
                            f"{float(truth.metallic):.3f} | {result.rmse / data_rms:.2e} | "
                            f"{float(result.params.roughness):.3f} | "
                            f"{float(result.params.metallic):.3f} |")
        print(f"{seed}: rmse/data {result.rmse / data_rms:.1e}", flush=True)
    elapsed = time.perf_counter() - begin
    machine = (f"{platform.machine()}, {os.cpu_count()} cores, CPU only, "
               f"JAX {jax.__version__}")
    lines = [f"# GGX global convergence ({machine}; commit {_commit()}; "
             f"{datetime.date.today()})", "",
             f"{solved} of {count} random noise-free problems solved "
             f"({100 * solved / count:.1f}%), float64, {elapsed:.0f} s in all (compiles "
             "included).", ""]
    if failures:
        lines += ["| seed | true roughness | true metallic | rmse / data rms | fitted "
                  "roughness | fitted metallic |", "|---|---|---|---|---|---|", *failures]
    publish("10_ggx_global_convergence", lines)


if __name__ == "__main__":
    main(int(sys.argv[1]) if len(sys.argv) > 1 else 100)
