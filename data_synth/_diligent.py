"""Synthetic captures in the DiLiGenT photometric-stereo layout (what `phongfit import
diligent` reads): an orthographic view along +z, one directional light per image, 16-bit
linear PNGs, and the ground-truth normals as a MATLAB file."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

import phongfit
from phongfit.io._imageio import atomic_folder

from ._geometry import Orthographic
from ._synth import MATERIALS, Sensor, make_params, make_scene, random_params, render_images


def write_diligent(out, shape="sphere", *, size=64, num_lights=8, noise=0.0, seed=0,
                   material=None, model="phong", intensity=(0.3, 1.0),
                   overwrite=False) -> Path:
    """Write a DiLiGenT-layout object folder at `out`: `filenames.txt`,
    `light_directions.txt`, `light_intensities.txt` (the true intensities), `mask.png`,
    `Normal_gt.mat` and `001.png`, ... (one per light), plus `truth.json` (not part of the
    layout; the ambient intensity is 1, as the importer's gauge takes it). Needs scipy for
    the MATLAB file."""
    from scipy.io import savemat

    root = Path(out)
    if root.exists() and any(root.iterdir()) and not overwrite:
        raise phongfit.InputError("the folder exists and is not empty (pass --overwrite)",
                                  file=str(root))
    rng = np.random.default_rng(seed)
    scene = make_scene(shape, size=size, num_lights=num_lights, seed=seed,
                       camera=Orthographic(), light_kind="directional")
    if phongfit.get_model(model).params_type is phongfit.PhongParams:
        preset = MATERIALS[material] if material else {
            "ra": [0.02, 0.02, 0.02], "rd": rng.uniform(0.2, 0.8, 3).tolist(),
            "rs": rng.uniform(0.1, 0.5, 3).tolist(), "h": float(rng.uniform(10, 60))}
        truth = make_params(preset, num_lights, rng, intensity=intensity, ambient=[1.0] * 3)
    else:
        truth = random_params(model, num_lights, rng, intensity=intensity)
        truth = type(truth)(**{**{f: getattr(truth, f) for f in
                                  phongfit.get_model(model).fields()}, "Ia": np.ones(3)})
    sensor = Sensor(read_noise=noise, bits=16, encoding="linear", clip=True)
    images = render_images(scene, truth, [[k] for k in range(num_lights)], sensor,
                           seed=seed + 1, model=model)
    names = [f"{k + 1:03d}.png" for k in range(num_lights)]
    with atomic_folder(root) as tmp:
        (tmp / "filenames.txt").write_text("\n".join(names) + "\n")
        rows = lambda a: "\n".join(" ".join(f"{v:.17g}" for v in r) for r in a) + "\n"  # noqa: E731
        (tmp / "light_directions.txt").write_text(
            rows([light["direction"] for light in scene.lights]))
        (tmp / "light_intensities.txt").write_text(rows(np.asarray(truth.IL)))
        mask = np.repeat(scene.mask[..., None].astype(float), 3, axis=-1)
        phongfit.write_image(tmp / "mask.png", mask, encoding="linear", bits=8)
        normals = np.where(scene.mask[..., None], scene.normal, 0.0)
        savemat(str(tmp / "Normal_gt.mat"), {"Normal_gt": normals})
        for name, image in zip(names, images):
            phongfit.write_image(tmp / name, image, encoding="linear", bits=16)
        doc = phongfit.get_model(model).to_dict(truth)
        (tmp / "truth.json").write_text(json.dumps(doc, indent=2) + "\n")
    return root
