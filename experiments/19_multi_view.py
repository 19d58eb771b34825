"""Experiment 19: a multi-view fit costs its images at their own views' pixels.

For V = 1 to 32 views of a 64² sphere (each view the same sphere, so every view has the same
pixels), one image per view, image v lit by directional light v alone (M = V lights): the
time of a warm fit (median of 3, after a first call that compiles) with the data grouped by
view (`fit(..., views=...)`, what a multi-view `Dataset` fits), and with every image read at
every view's pixels and the other views' masked out (`fit(..., mask=...)` of the stacked
frame's images: the layout every multi-view fit had before the grouping), the time to render
every image at its own view with its own light (median of 5), the fit/render ratio, the
values a pass reads (pixel-images of the data), steps and the largest relative difference
between the two fits' parameters. Noise-free images, Ia and IL[0] known, `compare=False`.
Each (model, precision) runs in its own process; the masked row stops after a warm fit
longer than `LONGEST`.

Writes experiments/results/19_multi_view.md.
Run: `python experiments/19_multi_view.py [MODEL ...]` (default: phong ggx; several minutes
on 2 cores).
"""

import json
import subprocess
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
from _results import median_time, publish  # noqa: E402

COUNTS = (1, 2, 4, 8, 16, 32)
SIZE = 64
LONGEST = 10.0  # s: after a masked fit this long, larger counts are not fitted that way


def worker(model: str, precision: str) -> list:
    import jax

    jax.config.update("jax_enable_x64", precision == "float64")
    import numpy as np

    import data_synth as ds
    import phongfit as pf
    from phongfit.fitting._observe import pixel_count

    rows, masked_on = [], True
    for count in COUNTS:
        synth = ds.make_scene("sphere", size=SIZE, num_lights=count, seed=1,
                              light_kind="directional")
        one = synth.phongfit_scene()
        scene = pf.Scene.from_views([(one.camera, one.gbuffer)] * max(count, 2), one.lights)
        rng = np.random.default_rng(0)
        truth = _truth(pf, model, count, rng)
        views, lights = list(range(count)), [[v] for v in range(count)]
        spec = pf.get_model(model)
        parts = spec.split(np.asarray(spec.to_vector(truth)), count)

        def own(v):
            return pf.Scene(one.camera, [one.lights[v]], one.gbuffer)

        def render_all():
            for v in views:
                params = spec.params_type(**{**parts, "IL": parts["IL"][[v]]})
                pf.render(params, own(v), model=model).block_until_ready()

        images = [np.asarray(pf.render(truth, scene.single_view(v), model=model, lights=[v]))
                  for v in views]
        known = {"Ia": [0.3] * 3,
                 "IL": [np.asarray(truth.IL[0]).tolist()] + [None] * (count - 1)}
        kw = dict(model=model, lights=lights, known=known, saturation=None, compare=False)
        render_all()
        render_s = median_time(render_all, 5)
        start = time.perf_counter()
        grouped = pf.fit(scene, images, views=views, **kw)
        first = time.perf_counter() - start
        grouped_s = median_time(lambda: pf.fit(scene, images, views=views, **kw), 3)
        pixels = int(np.asarray(one.gbuffer.mask).sum())
        row = {"views": count, "render_s": render_s, "grouped_s": grouped_s,
               "compile_s": max(first - grouped_s, 0.0), "steps": grouped.steps,
               "ok": grouped.ok, "grouped_values": count * pixel_count(pixels),
               "masked_values": count * pixel_count(scene.num_views * pixels)}
        if masked_on:
            stacked = [scene.lift(image, v) for image, v in zip(images, views)]
            seen = np.stack([np.isfinite(image[..., 0]) for image in stacked])
            by_masks = pf.fit(scene, stacked, mask=seen, **kw)
            masked_s = median_time(lambda: pf.fit(scene, stacked, mask=seen, **kw), 3)
            a, b = (np.asarray(spec.to_vector(r.params)) for r in (grouped, by_masks))
            row.update(masked_s=masked_s, masked_steps=by_masks.steps,
                       difference=float(np.max(np.abs(a - b) / np.maximum(np.abs(b), 1e-12))))
            masked_on = masked_s <= LONGEST
        rows.append(row)
        print(json.dumps({"model": model, "precision": precision, **row}), file=sys.stderr,
              flush=True)
    return rows


def _truth(pf, model, num_lights, rng):
    intensities = [0.3] * 3, rng.uniform(0.3, 0.8, (num_lights, 3))
    if model == "ggx":
        return pf.GGXParams([0.8, 0.5, 0.3], 0.3, 0.4, [0.2, 0.15, 0.1], *intensities)
    return pf.PhongParams([0.2, 0.15, 0.1], [0.6, 0.35, 0.2], [0.4, 0.4, 0.45], 35.0,
                          *intensities)


def main(models) -> None:
    lines = ["# Multi-view fits: each image at its own view's pixels", "",
             f"V views of a {SIZE}² sphere, one image per view (its own directional light), "
             "noise-free; warm fit = median of 3; render = median of 5 of rendering every "
             "image at its own view with its own light. *grouped*: the data grouped by view "
             "(`fit(..., views=...)`, a multi-view Dataset's fit); *masked*: every image read "
             "at every view's pixels, the other views' masked out (the layout before). Values "
             "= pixel-images a pass reads; difference = the largest relative difference of "
             "the two fits' parameters.", "",
             "| model | precision | views | render all (ms) | grouped fit (ms) | grouped / "
             "render | compile (s) | steps | ok | masked fit (ms) | masked / grouped | "
             "grouped values | masked values | difference |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for model in models:
        for precision in ("float64", "float32"):
            done = subprocess.run([sys.executable, __file__, "--worker", model, precision],
                                  capture_output=True, text=True)
            if done.returncode != 0:
                lines.append(f"| {model} | {precision} | failed: "
                             f"{done.stderr.strip().splitlines()[-1][:120]} |")
                continue
            for row in json.loads(done.stdout):
                masked = (f"{1e3 * row['masked_s']:.0f} | "
                          f"{row['masked_s'] / row['grouped_s']:.1f} |"
                          if "masked_s" in row else "not run (over 10 s before) | |")
                difference = f"{row['difference']:.1e}" if "difference" in row else ""
                lines.append(
                    f"| {model} | {precision} | {row['views']} | {1e3 * row['render_s']:.1f} | "
                    f"{1e3 * row['grouped_s']:.0f} | {row['grouped_s'] / row['render_s']:.1f} "
                    f"| {row['compile_s']:.1f} | {row['steps']} | {row['ok']} | {masked} "
                    f"{row['grouped_values']} | {row['masked_values']} | {difference} |")
    publish("19_multi_view", lines)


if __name__ == "__main__":
    if len(sys.argv) > 1 and sys.argv[1] == "--worker":
        print(json.dumps(worker(sys.argv[2], sys.argv[3])))
    else:
        main(sys.argv[1:] or ["phong", "ggx"])
