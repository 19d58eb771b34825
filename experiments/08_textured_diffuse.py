"""Experiment 8: textured diffuse at 256x256, time and memory against the core fit.

A sphere with a checkerboard albedo, 3 point lights, 4 images (each light alone, then all),
noise-free; Ia and IL[0] known. Times (second call, after compilation) `fit_textured` beside
the untextured `fit` of the same images and beside rendering the 4 images, and records the
largest albedo error, the memory XLA allocates for each compiled fit (arguments, outputs and
temporaries: what a fit holds while it runs), and the process's peak resident memory after each
stage (rendering, then the untextured fit, then the textured one), which adds compilation.

Then the same for GGX's base colour map (`phongfit.fitting._texture_model`), a dielectric
(metallic 0.3) and a metal (0.9): time (one run after the compiling one: a GGX fit here takes
seconds to a minute), steps, the largest error of the determined colours, how many colour
values are not determined (no light reaches them, or two colours fit: the count the result's
warning gives), and the error of the global roughness and metallic.

Writes experiments/results/08_textured_diffuse.md.
Run: `python experiments/08_textured_diffuse.py` (a few minutes).
"""

import re
import resource
import sys
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)
sys.path.insert(0, str(Path(__file__).parent))

import numpy as np  # noqa: E402
from _results import median_time, publish  # noqa: E402

import data_synth as ds  # noqa: E402
import phongfit as pf  # noqa: E402

LIGHTS = [[0], [1], [2], [0, 1, 2]]
KNOWN = {"Ia": 0.3, "IL": [0.7, None, None]}


def main() -> None:
    scene = ds.make_scene("sphere", size=256, num_lights=3, seed=1).phongfit_scene()
    rows, cols = np.mgrid[0:256, 0:256]
    check = ((rows // 16 + cols // 16) % 2).astype(float)
    albedo = np.stack([0.2 + 0.5 * check, 0.6 - 0.3 * check, 0.3 + 0.2 * check], -1)
    params = pf.PhongParams([0.2, 0.15, 0.1], 0.5, [0.4, 0.4, 0.45], 35.0, 0.3,
                            [0.7, [0.4, 0.5, 0.6], [0.5, 0.45, 0.4]])
    images = [np.asarray(pf.render(params, scene, lights=on, albedo=albedo)) for on in LIGHTS]
    def render_all():
        return [pf.render(params, scene, lights=on).block_until_ready() for on in LIGHTS]

    render_all()  # compile first
    renders = median_time(render_all, 7)
    peaks = [peak_mb()]
    pf.fit(scene, images, lights=LIGHTS, known=KNOWN)  # compile first
    plain = median_time(lambda: pf.fit(scene, images, lights=LIGHTS, known=KNOWN), 5)
    peaks.append(peak_mb())
    result = pf.fit_textured(scene, images, lights=LIGHTS, known=KNOWN)
    textured = median_time(lambda: pf.fit_textured(scene, images, lights=LIGHTS, known=KNOWN), 9)
    peaks.append(peak_mb())
    textured_fit, plain_fit = compiled_fits(scene, images)
    seen = np.isfinite(result.albedo_stderr).all(-1) & np.asarray(scene.gbuffer.mask)
    error = float(np.abs(result.albedo - albedo)[seen].max())
    publish("08_textured_diffuse", [
        "# Experiment 8: textured diffuse, 256x256, 4 images (2-core x86_64 CPU)", "",
        "| measure | value |", "|---|---|",
        f"| `fit_textured` (s) | {textured:.2f} |",
        f"| untextured `fit` of the same images (s) | {plain:.3f} |",
        f"| rendering the 4 images (s) | {renders:.3f} |",
        f"| `fit_textured` / 4 renders | {textured / renders:.0f} |",
        f"| solver steps on every pixel (after the start's on a subsample) | {result.steps} |",
        f"| largest albedo error on lit pixels | {error:.1e} |",
        f"| XLA buffers of the textured fit (MB) | {xla_mb(textured_fit):.0f} |",
        f"| XLA buffers of the untextured fit (MB) | {xla_mb(plain_fit):.0f} |",
        f"| peak resident memory after rendering (MB) | {peaks[0]:.0f} |",
        f"| ... after the untextured fit (MB) | {peaks[1]:.0f} |",
        f"| ... after the textured fit (MB) | {peaks[2]:.0f} |", "", *ggx_rows(scene, albedo,
                                                                        renders)])


def ggx_rows(scene, albedo, renders):
    """The table of GGX's base colour map (see the module docstring)."""
    from phongfit.models import GGXParams

    out = ["## GGX: a base colour map", "",
           "| metallic | `fit_textured` (s) | / 4 Phong renders | steps | largest error, "
           "determined colours | colour values not determined | of them, two colours fit | "
           "roughness, metallic rel. error |", "|---|---|---|---|---|---|---|---|"]
    mask = np.asarray(scene.gbuffer.mask)
    for metallic in (0.3, 0.9):
        truth = GGXParams([0.5] * 3, 0.35, metallic, [0.2, 0.15, 0.1], 0.3,
                          [[0.7] * 3, [0.4, 0.5, 0.6], [0.5, 0.45, 0.4]])
        images = [np.asarray(pf.render(truth, scene, lights=on, albedo=albedo))
                  for on in LIGHTS]
        run = lambda: pf.fit_textured(scene, images, lights=LIGHTS, known=KNOWN,  # noqa: E731
                                      model="ggx")
        run()  # compile first
        start = time.perf_counter()
        result = run()
        seconds = time.perf_counter() - start
        seen = np.isfinite(result.albedo_stderr) & mask[..., None]
        error = float(np.abs(result.albedo - albedo)[seen].max())
        undetermined = int((~seen & mask[..., None]).sum())  # unlit, or two colours fit
        said = [re.match(r"(\d+) of \d+ albedo values have a second", w)
                for w in result.warnings]
        ambiguous = next((int(m.group(1)) for m in said if m), 0)
        rel = [abs(float(getattr(result.params, k)) / v - 1)
               for k, v in (("roughness", 0.35), ("metallic", metallic))]
        out.append(f"| {metallic} | {seconds:.2f} | {seconds / renders:.0f} | "
                   f"{result.steps} | {error:.1e} | {undetermined} of "
                   f"{int(mask.sum()) * 3} | {ambiguous} | {rel[0]:.1e}, {rel[1]:.1e} |")
    return out


def compiled_fits(scene, images):
    """The compiled textured and untextured fits of these images (as the API runs them)."""
    from phongfit import _solve
    from phongfit.fitting import _texture
    from phongfit.fitting._observe import lights_per_image, phong_data

    solver = _solve.make_solver("lm", *_solve.default_tolerances(np.float64))
    _, data, start_data, _, _ = _texture._problem(scene, images, LIGHTS, KNOWN, 1.0)
    textured = _texture._solve.lower(data, start_data, solver, solver, 100).compile()
    values, free = pf.get_model("phong").parse_known(KNOWN, scene.num_lights)
    data, start_data, _, _ = phong_data(scene, images, lights_per_image(LIGHTS, 4, 3), values,
                                       free, None, 1.0)
    plain = _solve.solve.lower(data, start_data, solver, max_steps=256).compile()
    return textured, plain


def xla_mb(compiled) -> float:
    stats = compiled.compiled.memory_analysis()
    return (stats.argument_size_in_bytes + stats.output_size_in_bytes
            + stats.temp_size_in_bytes) / 2**20


def peak_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


if __name__ == "__main__":
    main()
