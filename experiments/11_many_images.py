"""Experiment 11: fits of many images at the cost of one pass.

For N = 1 to 128 images of a 128² sphere under directional lights, one light on per image
(M = N lights) and three per image (image i has lights i, i+1, i+2 of M = max(N, 3)), each
model in float64 and float32: the time of a warm fit (median of 3, after a first call that
compiles), the time to render every image (median of 5; each image rendered with only its
own lights, the least work a renderer must do), their ratio, the compile time (first call
less a warm one), solver steps, and the peak resident memory of the process beyond what it
held after loading the data. Noise-free images (with `--noise SIGMA`, Gaussian noise of that
standard deviation added to each, as a capture has: no start is then exact, and every one is
refined), Ia and IL[0] known, `compare=False` (the Phong yardstick fit is not timed). Each
(model, precision, lights per image) runs in its own process; a row stops after a warm fit
longer than `LONGEST` (the table then ends early).

Writes experiments/results/11_many_images.md (with noise, 11_many_images_noise.md).
Run: `python experiments/11_many_images.py [--noise SIGMA] [MODEL ...]` (default: phong ggx
strauss; several minutes on 2 cores, up to half an hour with noise).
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

COUNTS = (1, 2, 4, 8, 16, 32, 64, 128)
SIZE = 128
LONGEST = 10.0  # s: after a warm fit this long, larger counts of that row are not run


def _truth(pf, model, num_lights, rng):
    intensities = [0.3] * 3, rng.uniform(0.3, 0.8, (num_lights, 3))
    if model == "strauss":
        return pf.StraussParams([0.8, 0.5, 0.3], 0.8, 0.4, 0.0, *intensities)
    if model == "ggx":
        return pf.GGXParams([0.8, 0.5, 0.3], 0.3, 0.4, [0.2, 0.15, 0.1], *intensities)
    return pf.PhongParams([0.2, 0.15, 0.1], [0.6, 0.35, 0.2], [0.4, 0.4, 0.45], 35.0,
                          *intensities)


def problem(model: str, count: int, per_image: int = 1, noise: float = 0.0):
    """`(scene, images, lights, known, render_all)`: `count` images of the 128² sphere with
    `per_image` directional lights on in each (max(count, per_image) lights in the scene),
    Gaussian `noise` added in the images' own precision, Ia and IL[0] known; `render_all()`
    renders every image with only its own lights. Call it after choosing the precision."""
    import numpy as np

    import data_synth as ds
    import phongfit as pf

    num_lights = max(count, per_image)
    synth = ds.make_scene("sphere", size=SIZE, num_lights=num_lights, seed=1,
                          light_kind="directional")
    scene = synth.phongfit_scene()
    truth = _truth(pf, model, num_lights, np.random.default_rng(0))
    lights = [[(i + j) % num_lights for j in range(per_image)] for i in range(count)]
    images = [np.asarray(pf.render(truth, scene, lights=on)) for on in lights]
    if noise:  # in the images' own precision, as the fit's are
        noisy = np.random.default_rng(1)
        images = [(image + noise * noisy.standard_normal(image.shape)).astype(image.dtype)
                  for image in images]
    known = {"Ia": [0.3] * 3,
             "IL": [np.asarray(truth.IL[0]).tolist()] + [None] * (num_lights - 1)}
    spec = pf.get_model(model)
    parts = spec.split(np.asarray(spec.to_vector(truth)), num_lights)

    def render_all():
        for on in lights:  # each image with only its own lights
            own = pf.Scene(scene.camera, [scene.lights[k] for k in on], scene.gbuffer)
            params = spec.params_type(**{**parts, "IL": parts["IL"][on]})
            pf.render(params, own).block_until_ready()

    return scene, images, lights, known, render_all


def worker(model: str, precision: str, per_image: int, noise: float = 0.0) -> list:
    import jax

    jax.config.update("jax_enable_x64", precision == "float64")

    import phongfit as pf

    rows = []
    for count in COUNTS:
        scene, images, lights, known, render_all = problem(model, count, per_image, noise)
        num_lights = scene.num_lights
        render_all()
        render_s = median_time(render_all, 5)
        baseline = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
        start = time.perf_counter()
        result = pf.fit(scene, images, model=model, lights=lights, known=known,
                        saturation=None, compare=False)
        first = time.perf_counter() - start
        fit_s = median_time(lambda: pf.fit(scene, images, model=model, lights=lights,
                                           known=known, saturation=None, compare=False), 3)
        peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
        rows.append({"count": count, "lights": num_lights, "render_s": render_s,
                     "fit_s": fit_s, "compile_s": max(first - fit_s, 0.0),
                     "steps": result.steps, "ok": result.ok, "rmse": result.rmse,
                     "peak_mb": max(peak - baseline, 0) / 1024,
                     "data_mb": sum(im.nbytes for im in images) / 2**20})
        print(json.dumps({"model": model, "precision": precision, "per_image": per_image,
                          **rows[-1]}), file=sys.stderr, flush=True)
        if fit_s > LONGEST:  # the next count would take twice as long or more
            break
    return rows


def main(models, noise: float = 0.0) -> None:
    commit = results_commit()
    machine = f"{platform.machine()}, {os.cpu_count()} cores, CPU only"
    lines = [f"# Many images at one-pass cost ({machine}; commit {commit}; "
             f"{datetime.date.today()})", "",
             f"{SIZE}² sphere, directional lights, "
             f"{f'Gaussian noise {noise:g}' if noise else 'noise-free'}; warm fit = median of 3, "
             "render = median of 5 of rendering every image with only its own lights; peak "
             "memory beyond the loaded data, per process.", "",
             "| model | precision | lights/image | images | lights | render all (ms) | fit "
             "(ms) | fit / render | compile (s) | steps | ok | peak MB | data MB |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for model in models:
        for precision in ("float64", "float32"):
            for per_image in (1, 3):
                done = subprocess.run([sys.executable, __file__, "--worker", model, precision,
                                       str(per_image), str(noise)], capture_output=True,
                                      text=True)
                if done.returncode != 0:
                    lines.append(f"| {model} | {precision} | {per_image} | failed: "
                                 f"{done.stderr.strip().splitlines()[-1][:120]} |")
                    continue
                for row in json.loads(done.stdout):
                    lines.append(
                        f"| {model} | {precision} | {per_image} | {row['count']} | "
                        f"{row['lights']} | {1e3 * row['render_s']:.1f} | "
                        f"{1e3 * row['fit_s']:.0f} | {row['fit_s'] / row['render_s']:.1f} | "
                        f"{row['compile_s']:.1f} | {row['steps']} | {row['ok']} | "
                        f"{row['peak_mb']:.0f} | {row['data_mb']:.1f} |")
    publish("11_many_images_noise" if noise else "11_many_images", lines)


if __name__ == "__main__":
    if len(sys.argv) > 1 and sys.argv[1] == "--worker":
        print(json.dumps(worker(sys.argv[2], sys.argv[3], int(sys.argv[4]),
                                float(sys.argv[5]))))
    else:
        arguments = sys.argv[1:]
        noisy = arguments[:1] == ["--noise"]
        main(arguments[2 if noisy else 0:] or ["phong", "ggx", "strauss"],
             float(arguments[1]) if noisy else 0.0)
