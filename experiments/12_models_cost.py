"""Experiment 12: what each model costs, and how well each predicts images it was not fitted
to when the data come from another model.

Cost: one 256² sphere, 3 point lights, one image with every light on, noise 0.005, Ia and
IL[0] known; per model, in its own process: a warm fit (median of 3) against one render
(median of 5), the steps, the compile time (first call less a warm one) and the peak
resident memory beyond the loaded data. `compare=False`, so the Phong yardstick fit of
Strauss and GGX is not in the time.

Held-out error: photometric-stereo data (a 96² sphere, 8 directional lights, one image per
light, noise 0.002) rendered by each model; every model fitted to 6 images and scored by the
RMS error on the other 2 (unsaturated pixels), relative to their RMS. Ia and every IL known
(calibrated lights: the held-out images' lights are on in no training image; intensities
mean the same in every model), so the fit is of the material alone.

Writes experiments/results/12_models_cost.md.
Run: `python experiments/12_models_cost.py` (a few minutes on 2 cores).
"""

import datetime
import json
import os
import platform
import resource
import subprocess
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
from _results import commit as results_commit  # noqa: E402
from _results import median_time, publish  # noqa: E402

MODELS = ("phong", "blinn-phong", "normalized-phong", "strauss", "ggx")


def truth(pf, model, num_lights, rng):
    intensities = [0.3] * 3, rng.uniform(0.4, 0.9, (num_lights, 3))
    if model == "strauss":
        return pf.StraussParams([0.8, 0.5, 0.3], 0.75, 0.3, 0.0, *intensities)
    if model == "ggx":
        return pf.GGXParams([0.8, 0.5, 0.3], 0.3, 0.3, [0.2, 0.15, 0.1], *intensities)
    return pf.PhongParams([0.2, 0.15, 0.1], [0.6, 0.35, 0.2], [0.4, 0.4, 0.45], 30.0,
                          *intensities)


def cost_worker(model: str) -> dict:
    import jax

    jax.config.update("jax_enable_x64", True)
    import numpy as np

    import data_synth as ds
    import phongfit as pf

    scene = ds.make_scene("sphere", size=256, num_lights=3, seed=1).phongfit_scene()
    params = truth(pf, model, 3, np.random.default_rng(0))
    clean = np.asarray(pf.render(params, scene))
    noise = np.random.default_rng(1).normal(0, 0.005, clean.shape)
    image = clean + np.asarray(scene.gbuffer.mask)[..., None] * noise
    known = {"Ia": [0.3] * 3, "IL": [np.asarray(params.IL[0]).tolist(), None, None]}
    render_s = median_time(lambda: pf.render(params, scene).block_until_ready(), 5)
    baseline = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    start = time.perf_counter()
    result = pf.fit(scene, image, model=model, known=known, compare=False)
    first = time.perf_counter() - start
    fit_s = median_time(lambda: pf.fit(scene, image, model=model, known=known,
                                       compare=False), 3)
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return {"render_s": render_s, "fit_s": fit_s, "compile_s": max(first - fit_s, 0.0),
            "steps": result.steps, "ok": result.ok,
            "peak_mb": max(peak - baseline, 0) / 1024, "data_mb": image.nbytes / 2**20}


def held_out() -> list[str]:
    import jax

    jax.config.update("jax_enable_x64", True)
    import numpy as np

    import data_synth as ds
    import phongfit as pf

    scene = ds.make_scene("sphere", size=96, num_lights=8, seed=3,
                          light_kind="directional").phongfit_scene()
    mask = np.asarray(scene.gbuffer.mask)
    lights = [[k] for k in range(8)]
    lines = ["| data from \\ fitted | " + " | ".join(MODELS) + " |",
             "|---" * (len(MODELS) + 1) + "|"]
    for source in MODELS:
        params = truth(pf, source, 8, np.random.default_rng(2))
        rng = np.random.default_rng(4)
        images = [np.asarray(pf.render(params, scene, model=source, lights=on))
                  for on in lights]
        images = [im + mask[..., None] * rng.normal(0, 0.002, im.shape) for im in images]
        # Calibrated lights, as in a photometric-stereo rig: a held-out image has a light no
        # training image had on, so its intensity must be known for any model to predict it.
        known = {"Ia": [0.3] * 3, "IL": np.asarray(params.IL).tolist()}
        cells = []
        for model in MODELS:
            result = pf.fit(scene, images[:6], model=model, lights=lights[:6], known=known,
                            compare=False)
            errors, scale = [], []
            for k in (6, 7):
                predicted = np.asarray(pf.render(result.params, scene, model=model,
                                                 lights=[k]))
                usable = mask & np.all(images[k] < 1, axis=-1)
                errors.append((predicted - images[k])[usable])
                scale.append(images[k][usable])
            error = np.sqrt(np.mean(np.concatenate(errors) ** 2))
            cells.append(f"{error / np.sqrt(np.mean(np.concatenate(scale) ** 2)):.2e}")
        lines.append(f"| {source} | " + " | ".join(cells) + " |")
    return lines


def main() -> None:
    commit = results_commit()
    machine = f"{platform.machine()}, {os.cpu_count()} cores, CPU only"
    lines = [f"# What each model costs ({machine}; commit {commit}; "
             f"{datetime.date.today()})", "",
             "256² sphere, 3 point lights, one image, float64; each model in its own "
             "process.", "",
             "| model | render (ms) | fit (ms) | fit / render | compile (s) | steps | ok | "
             "peak MB | data MB |", "|---|---|---|---|---|---|---|---|---|"]
    for model in MODELS:
        done = subprocess.run([sys.executable, __file__, "--cost", model],
                              capture_output=True, text=True)
        if done.returncode != 0:
            lines.append(f"| {model} | failed: {done.stderr.strip().splitlines()[-1]} |")
            continue
        row = json.loads(done.stdout)
        lines.append(f"| {model} | {1e3 * row['render_s']:.1f} | {1e3 * row['fit_s']:.0f} | "
                     f"{row['fit_s'] / row['render_s']:.0f} | {row['compile_s']:.1f} | "
                     f"{row['steps']} | {row['ok']} | {row['peak_mb']:.0f} | "
                     f"{row['data_mb']:.1f} |")
    lines += ["", "Held-out relative RMS error (2 of 8 photometric-stereo images, each "
              "model fitted to the other 6):", "", *held_out()]
    publish("12_models_cost", lines)


if __name__ == "__main__":
    if len(sys.argv) > 2 and sys.argv[1] == "--cost":
        print(json.dumps(cost_worker(sys.argv[2])))
    else:
        main()
