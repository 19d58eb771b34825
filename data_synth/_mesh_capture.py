"""Synthetic mesh captures, in the layout `phongfit import mesh` reads: a mesh file, a
cameras JSON (OpenCV `K`, `R`, `t` per image), a lights JSON and the images, rendered with the
G-buffers the importer rasterises (so a fit of the imported dataset recovers the truth to
rounding). Needs trimesh (`pip install 'phongfit[mesh]'`)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

import phongfit
from phongfit.importers import mesh_capture
from phongfit.io._imageio import atomic_folder

from ._geometry import Pinhole
from ._synth import make_params

MESH_SHAPES = ("sphere", "cube-on-plane")


def shape_mesh(shape: str = "sphere"):
    """A trimesh mesh: the unit sphere (icosphere, 5120 triangles), or a cube of side 1
    standing on a 6 x 6 plane at y = -0.5."""
    import trimesh

    if shape == "sphere":
        return trimesh.creation.icosphere(subdivisions=4)
    if shape == "cube-on-plane":
        cube = trimesh.creation.box((1.0, 1.0, 1.0))
        plane = trimesh.Trimesh([[-3, -0.5, -3], [3, -0.5, -3], [3, -0.5, 3], [-3, -0.5, 3]],
                                [[0, 2, 1], [0, 3, 2]], process=False)
        return trimesh.util.concatenate([cube, plane])
    raise phongfit.InputError(f"unknown mesh shape {shape!r}; choose one of "
                              f"{', '.join(MESH_SHAPES)}", field="shape")


def view_cameras(views: int, *, distance: float = 4.0, elevation: float = 20.0,
                 fov: float = 35.0) -> list[Pinhole]:
    """`views` pinhole cameras on a ring about the y axis, looking at the origin."""
    out = []
    for v in range(views):
        azimuth = np.radians(360.0 * v / views)
        up = np.radians(elevation)
        eye = distance * np.array([np.sin(azimuth) * np.cos(up), np.sin(up),
                                   np.cos(azimuth) * np.cos(up)])
        out.append(Pinhole(eye=tuple(eye), fov=fov))
    return out


def write_mesh_capture(out, shape: str = "sphere", *, size: int = 48, views: int = 2,
                       lights=None, images_per_view: int = 2, seed: int = 0,
                       material=None) -> Path:
    """Write a mesh capture folder at `out`: `mesh.obj`, `cameras.json`, `lights.json`,
    `truth.json` (not part of the layout) and the images (`.npy`, linear float64, so a
    fit recovers the truth to rounding). `lights`: the lights (dataset-format JSON; default
    three point lights); each image has one light on, in turn."""
    root = Path(out)
    rng = np.random.default_rng(seed)
    lights = lights or [{"type": "point", "position": [3.0, 3.0, 4.0]},
                        {"type": "point", "position": [-3.0, 2.0, 3.0]},
                        {"type": "directional", "direction": [0.0, 1.0, 0.3]}]
    cameras = view_cameras(views)
    entries = []
    for v, camera in enumerate(cameras):
        for j in range(images_per_view):
            entries.append({"file": f"view{v}_{j}.npy", **camera.opencv(size),
                            "width": size, "height": size,
                            "lights": [(v * images_per_view + j) % len(lights)]})
    material = material or {"ra": [0.05, 0.04, 0.03], "rd": rng.uniform(0.2, 0.7, 3).tolist(),
                            "rs": rng.uniform(0.2, 0.5, 3).tolist(),
                            "h": float(rng.uniform(10, 40))}
    truth = make_params(material, len(lights), rng, intensity=(0.5, 1.5))
    with atomic_folder(root) as tmp:
        shape_mesh(shape).export(tmp / "mesh.obj")
        (tmp / "cameras.json").write_text(json.dumps({"images": entries}, indent=2) + "\n")
        (tmp / "lights.json").write_text(json.dumps({"lights": lights}, indent=2) + "\n")
        capture = mesh_capture(tmp / "mesh.obj", tmp / "cameras.json", tmp / "lights.json")
        scene = capture.scene
        for entry, on, view in zip(entries, capture.lights, capture.views):
            image = np.asarray(phongfit.render(truth, scene.single_view(view), lights=on))
            np.save(tmp / entry["file"], np.where(np.isfinite(image), image, 0.0))
        (tmp / "truth.json").write_text(json.dumps(truth.to_dict(), indent=2) + "\n")
    return root
