"""Synthetic datasets on disk, in phongfit's dataset format."""

from __future__ import annotations

import json

import numpy as np

import phongfit

from ._synth import (
    MATERIALS,
    Sensor,
    make_params,
    make_scene,
    random_material,
    random_params,
    render_images,
)


def write_dataset(out, shape="sphere", *, size=64, num_lights=3, noise=0.0, seed=0,
                  material=None, capture="single", bits=16, file_format="png",
                  known=("Ia", "IL0"), camera=None, shadows=False, light_kind="point",
                  light_preset=None, model="phong", intensity=(0.3, 1.0), overwrite=False):
    """Synthesise a dataset with `truth.json` and write it to `out`.

    **Arguments:**

    - `shape`: one of `data_synth.SHAPES`; `material`: a preset name from `MATERIALS` or
      None for a random one; `capture`: `"single"` (one image, every light on) or
      `"stereo"` (one image per light).
    - `light_preset`: a key of `LIGHT_PRESETS` (then `num_lights` is the preset's);
      `noise`: Gaussian read noise sigma; `bits`/`file_format`: how images are stored.
    - `known`: which values `scene.json` lists as known (`"Ia"`, `"IL0"` for light 0).
    - `model`: the reflectance model the images are rendered with (`truth.json` then says
      which, as `"model"`).
    """
    rng = np.random.default_rng(seed)
    scene = make_scene(shape, size=size, num_lights=num_lights, seed=seed, camera=camera,
                       shadows=shadows, light_kind=light_kind, light_preset=light_preset)
    num_lights = len(scene.lights)
    spec = phongfit.get_model(model)
    if spec.params_type is phongfit.PhongParams:
        preset = MATERIALS[material] if material else random_material(
            rng, coefficient=(0.1, 0.9), h=(5.0, 80.0))
        truth = make_params(preset, num_lights, rng, intensity=intensity)
    elif material:
        raise phongfit.InputError(f"the material presets are Phong materials; the {model} "
                                  "model takes a random material (leave --material out)",
                                  field="--material")
    else:
        truth = random_params(model, num_lights, rng, intensity=intensity)
    lights = [None] if capture == "single" else [[k] for k in range(num_lights)]
    integer = file_format in ("png",) or (file_format in ("tif", "tiff") and bits)
    sensor = Sensor(read_noise=noise, bits=bits if integer else None,
                    encoding="srgb" if integer else "linear", clip=True)
    images = render_images(scene, truth, lights, sensor, seed=seed + 1, model=model)
    known_values = {}
    if "Ia" in known:
        known_values["Ia"] = np.asarray(truth.Ia).tolist()
    if "IL0" in known:
        known_values["IL"] = [np.asarray(truth.IL[0]).tolist()] + [None] * (num_lights - 1)
    files = [f"image_{i:03d}.{file_format}" for i in range(len(images))]
    path = phongfit.save_dataset(out, scene.phongfit_scene(), images, lights=lights,
                                 files=files, bits=bits if integer else None,
                                 known=known_values, truth=truth, overwrite=overwrite,
                                 # The sensor clips at 1; float files would otherwise be HDR.
                                 saturation=None if integer else 1.0)
    if model != "phong":  # truth.json names the model (the format's default is phong)
        doc = spec.to_dict(truth)
        (path / "truth.json").write_text(json.dumps(doc, indent=2) + "\n")
    return path
