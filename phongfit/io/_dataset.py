"""The on-disk dataset format, version 1 (docs/dataset-format.md)."""

from __future__ import annotations

import dataclasses
import json
import os
import warnings
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import jax
import numpy as np

from .._errors import InputError
from .._params import PhongParams
from .._scene import (
    DirectionalLight,
    DistantCamera,
    EyeCamera,
    GBuffer,
    PointLight,
    Scene,
    lights_on_vector,
)
from ..fitting import _distributed
from ..models import MODELS, get_model, params_from_dict
from ._imageio import read_image_and_range

SCENE_KEYS = {"camera", "lights", "gbuffer", "images", "image", "encoding", "known", "format",
              "model", "saturation", "views"}


@dataclasses.dataclass(frozen=True)
class ImageEntry:
    """One observed image: its file, the lights that were on (None: all), its encoding, its
    linear `(H, W, 3)` pixels (in JAX's default float precision, as the G-buffer: float32
    unless float64 is enabled; in a multi-view dataset, its own view's `(h, w, 3)`, as in
    its file, so that a dataset's images hold each view's pixels once, not the stacked
    frame's; None once handed over to a donated fit, `Dataset.hand_over_pixels`), the linear
    level at which it saturates (None: nowhere, a float HDR image without a scene
    `saturation`) and its view."""

    file: str
    lights: tuple[int, ...] | None
    encoding: str
    pixels: np.ndarray
    saturation: float | None = 1.0
    view: int = 0


@dataclasses.dataclass(frozen=True)
class Dataset:
    """A loaded dataset: the scene, the observed images, the known values, the truth."""

    path: Path
    scene: Scene
    images: tuple[ImageEntry, ...]
    known: dict
    truth: PhongParams | None  # or StraussParams, where truth.json says "model": "strauss"
    encoding: str | None

    @property
    def saturation(self) -> list[float | None]:
        """Per image, the linear level at which it saturates (None: nowhere)."""
        return [entry.saturation for entry in self.images]

    def hand_over_pixels(self) -> list[np.ndarray]:
        """The images' pixels, handed over to the caller: each entry's `pixels` becomes None,
        so that the list returned holds their only reference here (a donated fit,
        `phongfit.fit(..., donate=True)`, lets each go once it has read it)."""
        pixels = [entry.pixels for entry in self.images]
        for entry in self.images:
            # The entries are frozen for their readers; handing over is the one change made
            # to them, by their own class.
            object.__setattr__(entry, "pixels", None)
        return pixels


def _fail(message, field=None, file="scene.json"):
    raise InputError(message, file=file, field=field)


def _read_json(path: Path):
    if not path.is_file():
        _fail("the file does not exist", file=str(path))
    try:
        return json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as error:
        _fail(f"not valid JSON ({error})", file=str(path))


def _camera(data, file):
    if not isinstance(data, dict) or len({"eye", "view_dir"} & set(data)) != 1:
        _fail('expected {"eye": [x, y, z]} or {"view_dir": [x, y, z]}', "camera", file)
    try:
        return EyeCamera(data["eye"]) if "eye" in data else DistantCamera(data["view_dir"])
    except InputError as error:
        _fail(error.message, error.field, file)


def _lights(data, file):
    if not isinstance(data, list) or not data:
        _fail("expected a non-empty list of lights", "lights", file)
    lights = []
    for k, light in enumerate(data):
        field = f"lights[{k}]"
        kind = light.get("type") if isinstance(light, dict) else None
        need = {"point": "position", "directional": "direction"}.get(kind)
        if need is None:
            _fail('expected an object with "type": "point" or "directional"', field, file)
        if need not in light:
            _fail(f'a {kind} light needs "{need}": [x, y, z]', field, file)
        if "falloff" in light and kind != "point":
            _fail('only a point light has a "falloff"', f"{field}.falloff", file)
        try:
            lights.append(PointLight(light[need], light.get("falloff", "none"))
                          if kind == "point" else DirectionalLight(light[need]))
        except InputError as error:
            name = "falloff" if error.field == "light.falloff" else need
            _fail(error.message, f"{field}.{name}", file)
    return lights


def _gbuffer(path: Path, num_lights: int):
    if not path.is_file():
        _fail("the G-buffer file does not exist", file=str(path))
    def read(npz, name):
        try:
            return npz[name]
        except Exception as error:  # numpy, zipfile and zlib each raise their own errors
            _fail(f"cannot read the G-buffer ({type(error).__name__}: {error})",
                  file=str(path))

    try:
        npz = np.load(path, allow_pickle=False)
    except Exception as error:
        _fail(f"cannot read the G-buffer ({type(error).__name__}: {error})", file=str(path))
    with npz:
        for name in ("position", "normal", "mask"):
            if name not in npz.files:
                _fail(f"missing array '{name}' (has {sorted(npz.files)})", file=str(path))
        vis = read(npz, "visibility") if "visibility" in npz.files else None
        if vis is not None and (vis.ndim != 3 or vis.shape[-1] != num_lights):
            _fail(f"expected shape (H, W, {num_lights}) (one layer per light), got "
                  f"{vis.shape}", "visibility", str(path))
        try:
            with warnings.catch_warnings(record=True) as caught:
                warnings.simplefilter("always")
                # position and normal read when each is converted: one host copy at a time
                gbuffer = GBuffer(lambda: read(npz, "position"), lambda: read(npz, "normal"),
                                  read(npz, "mask"), vis)
            for warning in caught:
                warnings.warn(f"{path}: {warning.message}", stacklevel=4)
            return gbuffer
        except InputError as error:
            _fail(error.message, error.field, str(path))


def _entries(data, file, num_lights):
    if "images" in data and "image" in data:
        _fail('give either "images" or the shorthand "image", not both', "images", file)
    if "image" in data:
        if not isinstance(data["image"], str):
            _fail("expected a file name", "image", file)
        return [{"file": data["image"]}]
    entries = data.get("images")
    if not isinstance(entries, list) or not entries:
        _fail('expected a non-empty list "images" (or the shorthand "image")', "images", file)
    for i, entry in enumerate(entries):
        if not isinstance(entry, dict) or not isinstance(entry.get("file"), str):
            _fail('expected an object with "file"', f"images[{i}]", file)
        if "lights" in entry:
            try:
                lights_on_vector(entry["lights"], num_lights)
            except (InputError, TypeError):
                _fail(f"expected a list of light indices 0 to {num_lights - 1}, got "
                      f"{entry['lights']!r}", f"images[{i}].lights", file)
    return entries


def _views(data, root: Path, file: str, lights):
    """The scene of a multi-view dataset (version 2 `views`), or of one camera."""
    if "views" not in data:
        if "camera" not in data:
            _fail('needs "camera" (or "views")', file=file)
        gbuffer_name = data.get("gbuffer", "gbuffer.npz")
        if not isinstance(gbuffer_name, str):
            _fail("expected a file name", "gbuffer", file)
        return Scene(_camera(data["camera"], file), lights,
                     _gbuffer(root / gbuffer_name, len(lights)))
    both = sorted({"camera", "gbuffer"} & set(data))
    if both:
        _fail(f'give either "views" or {both}, not both', "views", file)
    views = data["views"]
    if not isinstance(views, list) or not views:
        _fail('expected a non-empty list of {"camera": ..., "gbuffer": FILE}', "views", file)
    pairs = []
    for v, view in enumerate(views):
        field = f"views[{v}]"
        if not isinstance(view, dict) or "camera" not in view \
                or not isinstance(view.get("gbuffer"), str):
            _fail('expected {"camera": ..., "gbuffer": FILE}', field, file)
        try:
            camera = _camera(view["camera"], file)
        except InputError as error:
            _fail(error.message, f"{field}.camera", file)
        pairs.append((camera, _gbuffer(root / view["gbuffer"], len(lights))))
    return Scene.from_views(pairs, lights)


def _image_view(entry, i: int, num_views: int, file: str) -> int:
    view = entry.get("view", 0 if num_views == 1 else None)
    if view is None:
        _fail(f'the scene has {num_views} views: each image needs "view", the index of '
              "the view it was taken from", f"images[{i}].view", file)
    if isinstance(view, bool) or not isinstance(view, int) or not 0 <= view < num_views:
        _fail(f"expected a view index 0 to {num_views - 1}, got {view!r}",
              f"images[{i}].view", file)
    return view


def _saturation(value, file):
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, int | float) or not value > 0 \
            or not np.isfinite(value):
        _fail(f"expected a linear level > 0, got {value!r}", "saturation", file)
    return float(value)


def _encoding(value, field, file):
    if value not in (None, "srgb", "linear"):
        _fail(f'expected "srgb" or "linear", got {value!r}', field, file)
    return value


def load_dataset(path) -> Dataset:
    """Load and validate a dataset folder (format version 1).

    Raises `InputError` naming the file, the field and what was expected."""
    root = Path(path)
    if not root.is_dir():
        raise InputError("the dataset folder does not exist", file=str(root))
    file = str(root / "scene.json")
    data = _read_json(root / "scene.json")
    if not isinstance(data, dict):
        _fail("expected a JSON object", file=file)
    extra = sorted(set(data) - SCENE_KEYS)
    if extra:
        warnings.warn(f"{file}: unknown keys {extra} are ignored", stacklevel=2)
    if "lights" not in data:
        _fail('needs "lights"', file=file)
    lights = _lights(data["lights"], file)
    scene = _views(data, root, file, lights)
    default_encoding = _encoding(data.get("encoding"), "encoding", file)
    level = _saturation(data.get("saturation"), file)
    entries = _entries(data, file, len(lights))
    encodings = [_encoding(entry.get("encoding", default_encoding), f"images[{i}].encoding",
                           file) for i, entry in enumerate(entries)]
    # Each image in the fit's precision as soon as it is decoded (in its thread): a float32
    # fit holds half the bytes, and the values are those it would have cast them to.
    dtype = jax.dtypes.canonicalize_dtype(np.float64)

    def decode(pair):
        pixels, full_range = read_image_and_range(root / pair[0]["file"], pair[1])
        return pixels.astype(dtype, copy=False), full_range

    # Decoding releases the GIL (libpng, zlib, OpenEXR): one thread per core. In a fit over
    # several processes, each decodes its share and they exchange the pixels.
    with ThreadPoolExecutor(max_workers=os.cpu_count() or 1) as pool:
        pairs = list(zip(entries, encodings))
        decoded = (_distributed.decode_shared(decode, pairs, pool.map)
                   if _distributed.active() else list(pool.map(decode, pairs)))
    images = []
    for i, (entry, encoding, (pixels, full_range)) in enumerate(zip(entries, encodings,
                                                                    decoded)):
        view = _image_view(entry, i, scene.num_views, file)
        shape = scene.view_shape(view)
        if pixels.shape[:2] != shape:
            of = f"view {view}'s G-buffer" if scene.views else "the G-buffer"
            _fail(f"image is {pixels.shape[0]}x{pixels.shape[1]}, {of} is "
                  f"{shape[0]}x{shape[1]}", file=str(root / entry["file"]))
        pixels = pixels.astype(dtype, copy=False)
        lights_on = entry.get("lights")
        # An integer file saturates at its maximum code (1 in linear units); a float file
        # holds HDR values, saturated only above the scene's level, if it gives one.
        saturates = level if full_range is None else min(1.0, level or 1.0)
        images.append(ImageEntry(entry["file"], None if lights_on is None else tuple(lights_on),
                                 encoding or _default_encoding(entry["file"]), pixels,
                                 saturates, view))
    known = data.get("known")
    _check_known(known, len(lights), file)
    known = known or {}
    truth = None
    if (root / "truth.json").is_file():
        truth = params_from_dict(_read_json(root / "truth.json"),
                                 source=str(root / "truth.json"))
    return Dataset(root, scene, tuple(images), known, truth, default_encoding)


def _default_encoding(file: str) -> str:
    return "srgb" if Path(file).suffix.lower() == ".png" else "linear"


def _check_known(known, num_lights: int, file: str) -> None:
    """The scene's known values must be parameters of some model (v1: the Phong family's);
    the model's own check says what is wrong with them."""
    errors = []
    for name in MODELS:
        try:
            get_model(name).parse_known(known, num_lights)
            return
        except InputError as error:
            errors.append(error)
    raise InputError(errors[0].message, file=file, field=errors[0].field)
