"""Writing a dataset folder in the on-disk format (docs/dataset-format.md): `scene.json`, the
G-buffer(s), the images and `truth.json`, all or nothing."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np

from .._errors import InputError
from .._scene import EyeCamera, GBuffer, PointLight, Scene
from ._imageio import (
    FORMATS,
    READ_FORMATS,
    _atomic_write,
    atomic_folder,
    atomic_write_text,
    write_image,
)


def _stored_as_integer(file: str, bits: int | None) -> bool:
    """PNG is always integer; TIFF is integer when `bits` is given, else float."""
    suffix = Path(file).suffix.lower()
    return suffix == ".png" or (suffix in (".tif", ".tiff") and bits is not None)


def _floats(a) -> list[float]:
    return [float(x) for x in np.asarray(a)]


def scene_json(scene: Scene) -> tuple[dict, list]:
    """The spec's `camera` and `lights` JSON of a single-view `Scene`."""
    if scene.views:
        raise InputError("a multi-view scene has one camera per view (view_cameras)",
                         field="camera")
    camera = ({"eye": _floats(scene.camera.eye)} if isinstance(scene.camera, EyeCamera)
              else {"view_dir": _floats(scene.camera.view_dir)})
    lights = [_light_json(light, _floats) for light in scene.lights]
    return camera, lights


def view_cameras(scene: Scene) -> list[dict]:
    """The `camera` JSON of each view of a multi-view `Scene`."""
    return [scene_json(scene.single_view(v))[0] for v in range(len(scene.views))]


def _gbuffer_arrays(scene: Scene, view: int) -> dict:
    g = scene.gbuffer
    arrays = {"position": np.asarray(g.position), "normal": np.asarray(g.normal),
              "mask": np.asarray(g.mask)}
    if g.visibility is not None:
        arrays["visibility"] = np.asarray(g.visibility)
    return {name: scene.crop(array, view) for name, array in arrays.items()}


def _light_json(light, floats) -> dict:
    if not isinstance(light, PointLight):
        return {"type": "directional", "direction": floats(light.direction)}
    out = {"type": "point", "position": floats(light.position)}
    if light.falloff != "none":  # version-1 readers see no new key unless it is used
        out["falloff"] = light.falloff
    return out


def save_dataset(path, scene: Scene, images, *, lights=None, files=None,
                 encoding: str = "srgb", bits: int | None = 16, known=None,
                 truth=None, saturation: float | None = None, overwrite: bool = False,
                 views=None, copy: bool = False) -> Path:
    """Write a dataset folder: scene.json, gbuffer.npz (or one G-buffer per view), the
    images and truth.json.

    **Arguments:**

    - `images`: linear `(H, W, 3)` arrays; `lights`: per image, the lights on (None: all).
    - `files`: file names (default `image_000.png`, ...); the suffix picks the format.
    - `encoding`, `bits`: how integer files are stored (see `write_image`). PNG files are
      integer; TIFF files are integer when `bits` is given, else float32 linear.
    - `known`, `truth`: known values and the true parameters (`PhongParams` or
      `StraussParams`), if any.
    - `saturation`: the linear level at which the images saturate, if they do below their
      format's (float files hold HDR values: without it, every value is data).
    - `views`: for a multi-view scene (`Scene.from_views`), the view of each image; the
      images are then view-sized (or stacked-frame, and cropped to their view).
    - `copy`: `images` are paths of image files, copied as they are (an importer's
      capture, byte for byte); `encoding` None then leaves each file its format's default.

    The folder is written beside its destination and renamed into place, so a reader never
    sees half a dataset."""
    root = Path(path)
    if root.exists() and any(root.iterdir()) and not overwrite:
        raise InputError("the folder exists and is not empty (pass overwrite=True)",
                         file=str(root))
    images = list(images)
    files = files or [f"image_{i:03d}.png" for i in range(len(images))]
    lights = lights or [None] * len(images)
    for name in files:
        if Path(name).suffix.lower().lstrip(".") not in (READ_FORMATS if copy else FORMATS):
            raise InputError(f"unsupported image format for {name!r}", field="files")
    views = _image_views(scene, views, len(images))
    if scene.views and not copy:
        images = [image if np.shape(image)[:2] == scene.view_shape(v)
                  else scene.crop(np.asarray(image), v) for image, v in zip(images, views)]
    doc = _scene_document(scene, files, lights, views)
    doc["encoding"] = encoding
    if known:
        doc["known"] = known
    if saturation is not None:
        doc["saturation"] = float(saturation)
    if saturation is not None or "IL_scale" in (known or {}):
        doc["format"] = 2  # it uses keys a version-1 reader would miss
    with atomic_folder(root) as tmp:
        for v, name in enumerate(_gbuffer_files(scene)):
            np.savez_compressed(tmp / name, **_gbuffer_arrays(scene, v))
        integer = [_stored_as_integer(name, bits) for name in files]
        for name, image, is_int in zip(files, images, integer):
            if copy:
                shutil.copyfile(image, tmp / name)
            else:
                write_image(tmp / name, image, encoding=encoding if is_int else "linear",
                            bits=bits if is_int else None)
        if not any(integer) or encoding is None:
            doc.pop("encoding")
        (tmp / "scene.json").write_text(json.dumps(doc, indent=2) + "\n")
        if truth is not None:
            (tmp / "truth.json").write_text(json.dumps(truth.to_dict(), indent=2) + "\n")
    return root




def save_capture_plan(folder, scene: Scene, plan) -> None:
    """Write the captures `plan` (a `phongfit.plan` result for `scene`) chose as a folder
    ready for capture: `scene.json` with the chosen lights, one image entry per capture
    (its lights on, its view) and the G-buffer(s), without the visibility of the scene's own
    lights. Capture each image under its file name and the folder is a dataset."""
    flat = [light for group in plan.lights for light in group]
    on, at = [], 0
    for group in plan.lights:
        on.append(list(range(at, at + len(group))))
        at += len(group)
    g = scene.gbuffer
    capture = Scene(scene.camera, flat, GBuffer(g.position, g.normal, g.mask), scene.views)
    write_capture_scene(folder, capture, on, list(plan.views) if scene.views else None)


def write_capture_scene(folder, scene: Scene, lights, views=None) -> None:
    """`scene.json` and the G-buffer(s) of a capture still to be made, in `folder` (which
    may hold other files): one image entry per element of `lights` (the lights on in it),
    named `image_000.png`, ..., and no images. Capture each image under its name and the
    folder is a dataset. Each file is written whole (through a temporary file)."""
    root = Path(folder)
    lights = [list(on) for on in lights]
    files = [f"image_{i:03d}.png" for i in range(len(lights))]
    doc = _scene_document(scene, files, lights, _image_views(scene, views, len(lights)))
    for v, name in enumerate(_gbuffer_files(scene)):
        arrays = _gbuffer_arrays(scene, v)
        _atomic_write(root / name, lambda tmp, a=arrays: np.savez_compressed(tmp, **a))
    atomic_write_text(root / "scene.json", json.dumps(doc, indent=2) + "\n")


def _image_views(scene: Scene, views, count: int) -> list[int] | None:
    """Per image, its view (None for a single-view scene), checked."""
    if not scene.views:
        return None
    views = [0] * count if views is None else [int(v) for v in views]
    if len(views) != count or not all(0 <= v < len(scene.views) for v in views):
        raise InputError(f"expected one view index (0 to {len(scene.views) - 1}) per "
                         f"image ({count}), got {views}", field="views")
    return views


def _gbuffer_files(scene: Scene) -> list[str]:
    return ([f"view_{v:03d}.npz" for v in range(len(scene.views))] if scene.views
            else ["gbuffer.npz"])


def _scene_document(scene: Scene, files, lights, views) -> dict:
    """`scene.json` without encoding, known values or saturation: the camera(s), the
    G-buffer file(s), the lights and one entry per image file (its lights on, its view)."""
    light_json = [_light_json(light, _floats) for light in scene.lights]
    if scene.views:
        layout = {"views": [{"camera": camera, "gbuffer": name} for camera, name
                            in zip(view_cameras(scene), _gbuffer_files(scene))]}
    else:
        layout = {"camera": scene_json(scene)[0], "gbuffer": "gbuffer.npz"}
    entries = []
    for i, (name, on) in enumerate(zip(files, lights)):
        entry = {"file": name}
        if on is not None:
            entry["lights"] = [int(k) for k in on]
        if views is not None:
            entry["view"] = views[i]
        entries.append(entry)
    # version 2 where it uses keys a version-1 reader would miss
    version = 2 if scene.views or any("falloff" in light for light in light_json) else 1
    return {"format": version, **layout, "lights": light_json, "images": entries}
