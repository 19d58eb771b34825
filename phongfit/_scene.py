"""Known geometry: the camera, the lights and the per-pixel G-buffer.

Everything here is validated once, on the host, when it is built; the renderer and the fit
then take it as given.
"""

from __future__ import annotations

import warnings

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Float

from ._custom_types import Vector3
from ._errors import InputError
from ._params import to_device

# Normals further than this from unit length are refused; closer ones are renormalised.
NORMAL_TOLERANCE = 0.1


def _float_array(value, name: str, shape: tuple[int | None, ...]) -> np.ndarray:
    try:
        array = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise InputError(f"expected numbers, got {value!r}", field=name) from None
    mismatch = any(s is not None and s != a for s, a in zip(shape, array.shape))
    if array.ndim != len(shape) or mismatch:
        want = "(" + ", ".join("any" if s is None else str(s) for s in shape) + ")"
        raise InputError(f"expected an array of shape {want}, got shape {array.shape}", field=name)
    return array


def _unit_vector(value, name: str) -> np.ndarray:
    vector = _float_array(value, name, (3,))
    norm = np.linalg.norm(vector)
    if not np.all(np.isfinite(vector)) or norm == 0:
        raise InputError(f"expected a finite, non-zero 3-vector, got {vector.tolist()}",
                         field=name)
    return vector / norm


def _point(value, name: str) -> np.ndarray:
    point = _float_array(value, name, (3,))
    if not np.all(np.isfinite(point)):
        raise InputError(f"expected a finite 3-vector, got {point.tolist()}", field=name)
    return point


def _default_float(array: np.ndarray) -> Array:
    # to_device (device_put) copies a NumPy array once; jnp.asarray of a large one held two
    # copies at its peak, and compiles a staging program per shape.
    return to_device(array, jnp.result_type(float))


def _toward(vector):
    length = jnp.linalg.norm(vector, axis=-1, keepdims=True)
    return vector / jnp.where(length > 0, length, 1)


class EyeCamera(eqx.Module):
    """A viewer at the point `eye`: V = normalize(eye - position) per pixel."""

    eye: Vector3

    def __init__(self, eye):
        self.eye = _default_float(_point(eye, "camera.eye"))

    def view(self, position, index):
        """V, the unit vector toward the viewer, at the points `position` `(pixels, 3)` of
        the flat pixels `index`."""
        return _toward(self.eye - position)


class DistantCamera(eqx.Module):
    """A distant viewer: V is the unit vector `view_dir` (surface towards viewer) everywhere."""

    view_dir: Vector3

    def __init__(self, view_dir):
        self.view_dir = _default_float(_unit_vector(view_dir, "camera.view_dir"))

    def view(self, position, index):
        return jnp.broadcast_to(self.view_dir, position.shape)


class ViewsCamera(eqx.Module):
    """The cameras of a multi-view scene, whose G-buffer stacks one G-buffer per view (see
    `Scene.from_views`): per pixel, the point its view's viewer is at (`anchor`), or, where
    `distant`, the unit vector toward a distant viewer."""

    anchor: Float[Array, "height width 3"]
    distant: Bool[Array, "height width"]

    def view(self, position, index):
        anchor = self.anchor.reshape(-1, 3)[index]
        distant = self.distant.reshape(-1)[index]
        return jnp.where(distant[:, None], anchor, _toward(anchor - position))


FALLOFFS = ("none", "inverse-square")


class PointLight(eqx.Module):
    """A light at `position`: L = normalize(position - surface point). With `falloff`
    `"inverse-square"` a near light's intensity at distance d is IL / d^2 (a point source);
    with `"none"` (the dataset format's version 1) it is IL everywhere."""

    position: Vector3
    falloff: str = eqx.field(static=True)

    def __init__(self, position, falloff: str = "none"):
        self.position = _default_float(_point(position, "light.position"))
        if falloff not in FALLOFFS:
            raise InputError(f"expected one of {', '.join(map(repr, FALLOFFS))}, got "
                             f"{falloff!r}", field="light.falloff")
        self.falloff = falloff


class DirectionalLight(eqx.Module):
    """A distant light; `direction` points from the surface towards the light."""

    direction: Vector3

    def __init__(self, direction):
        self.direction = _default_float(_unit_vector(direction, "light.direction"))


Camera = EyeCamera | DistantCamera | ViewsCamera
Light = PointLight | DirectionalLight


class GBuffer(eqx.Module):
    """Per-pixel geometry of the object seen by each pixel.

    **Arguments:**

    - `position`: `(H, W, 3)` world-space surface points.
    - `normal`: `(H, W, 3)` unit normals; renormalised (with a warning) when within
      `NORMAL_TOLERANCE` of unit length, refused past it.
    - `mask`: `(H, W)` bool, the pixels that see the object. Only these are shaded and fitted;
      outside it `position` and `normal` may hold anything (they are replaced by zeros).
    - `visibility`: optional `(H, W, M)`, 1 where light m reaches the point, 0 in its shadow.

    `position` and `normal` may also be functions returning a new array, called when that
    array is converted: a loader's way to hold one host copy of them at a time.
    """

    position: Float[Array, "height width 3"]
    normal: Float[Array, "height width 3"]
    mask: Bool[Array, "height width"]
    visibility: Float[Array, "height width lights"] | None

    def __init__(self, position, normal, mask, visibility=None):
        mask = np.asarray(mask)
        if mask.ndim != 2:
            raise InputError(f"expected shape (H, W), got {mask.shape}", field="mask")
        if mask.dtype != bool:
            if not np.all(np.isin(mask, (0, 1))):
                raise InputError("expected booleans (or 0/1)", field="mask")
            mask = mask.astype(bool)
        if not mask.any():
            raise InputError("the mask is empty: no pixel sees the object", field="mask")
        # One array at a time, changed in place in our own copy and let go once converted,
        # so that loading a large G-buffer holds one float64 copy beside the arrays made.
        self.position = _default_float(_masked_finite(position, "position", mask))
        self.normal = _default_float(_unit_normals(_masked_finite(normal, "normal", mask),
                                                   mask))
        self.mask = to_device(mask)
        self.visibility = None if visibility is None else _default_float(
            _visibility(visibility, mask.shape)
        )

    @property
    def shape(self) -> tuple[int, int]:
        return tuple(self.mask.shape)


def _masked_finite(value, name: str, mask: np.ndarray) -> np.ndarray:
    """A float64 copy of a `(H, W, 3)` G-buffer array, zero outside `mask`; refused where a
    masked pixel is not finite. `value` may be a function returning a new array (ours to
    change: no copy is made of it)."""
    new = callable(value)
    value = value() if new else value
    try:  # a copy unless the array is new: the caller's array is not changed
        array = np.asarray(value, np.float64) if new else np.array(value, np.float64)
    except (TypeError, ValueError):
        shown = (f"an array of {value.dtype}" if isinstance(value, np.ndarray)
                 else repr(value))
        raise InputError(f"expected numbers, got {shown}", field=name) from None
    del value  # a new array stored in another type is let go once converted
    array = _float_array(array, name, (*mask.shape, 3))  # the shape check (no copy)
    array[~mask] = 0.0
    bad = ~np.all(np.isfinite(array), axis=-1) & mask
    if bad.any():
        row, col = np.argwhere(bad)[0]
        raise InputError(f"{int(bad.sum())} masked pixels are not finite (first at row {row}, "
                         f"column {col})", field=name)
    return array


def _unit_normals(normal: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """`normal` (our own copy, divided in place) at unit length where `mask` is set."""
    length = np.linalg.norm(normal, axis=-1)
    off = np.abs(length - 1.0) * mask
    if off.max() > NORMAL_TOLERANCE:
        row, col = np.unravel_index(np.argmax(off), off.shape)
        raise InputError(
            f"normals must be unit length; {int((off > NORMAL_TOLERANCE).sum())} masked "
            f"pixels are off by more than {NORMAL_TOLERANCE} (worst at row {row}, column {col}: "
            f"length {length[row, col]:.3g})",
            field="normal",
        )
    if off.max() > 1e-3:
        warnings.warn(
            f"normals renormalised: up to {off.max():.2g} from unit length", stacklevel=3
        )
    length[~mask] = 1.0
    normal /= length[..., None]
    return normal


def _visibility(visibility, shape: tuple[int, int]) -> np.ndarray:
    vis = np.asarray(visibility, dtype=np.float64)
    if vis.ndim != 3 or vis.shape[:2] != shape:
        raise InputError(
            f"expected shape ({shape[0]}, {shape[1]}, M), got {vis.shape}", field="visibility"
        )
    if not np.all(np.isfinite(vis)) or vis.min() < 0 or vis.max() > 1:
        raise InputError("expected values in [0, 1]", field="visibility")
    return vis


class Scene(eqx.Module):
    """Camera, lights and G-buffer: everything about a capture that is known and fixed.

    A multi-view scene (`Scene.from_views`) stacks one G-buffer per view, each seen by its
    own camera: `views` holds, per view, `(first_row, height, width)` of its block in the
    stacked G-buffer, and an image of view v sees only that block (`lift`, `crop`)."""

    camera: Camera
    lights: tuple[Light, ...]
    gbuffer: GBuffer
    views: tuple[tuple[int, int, int], ...] = eqx.field(static=True, default=())

    @classmethod
    def from_views(cls, views, lights) -> Scene:
        """A scene seen from several views: `views` a list of `(camera, gbuffer)`, each
        camera an `EyeCamera` or `DistantCamera`."""
        views = list(views)
        if not views:
            raise InputError("a multi-view scene needs at least one view", field="views")
        width = max(g.shape[1] for _, g in views)
        layout, row = [], 0
        for camera, gbuffer in views:
            layout.append((row, *gbuffer.shape))
            row += gbuffer.shape[0]
        stacked = lambda arrays, fill: _stack(layout, row, width, arrays, fill)  # noqa: E731
        grids = [g for _, g in views]
        anchor = stacked([np.broadcast_to(_camera_anchor(c), (*g.shape, 3))
                          for c, g in views], 0.0)
        distant = stacked([np.full(g.shape, isinstance(c, DistantCamera)) for c, g in views],
                          False)
        visibility = None
        if any(g.visibility is not None for g in grids):
            count = len(tuple(lights))
            visibility = stacked([np.ones((*g.shape, count)) if g.visibility is None
                                  else np.asarray(g.visibility) for g in grids], 1.0)
        gbuffer = GBuffer(stacked([np.asarray(g.position) for g in grids], 0.0),
                          stacked([np.asarray(g.normal) for g in grids], 0.0),
                          stacked([np.asarray(g.mask) for g in grids], False), visibility)
        camera = ViewsCamera(_default_float(anchor), to_device(distant))
        return cls(camera, lights, gbuffer, tuple(layout))

    def lift(self, image: np.ndarray, view: int) -> np.ndarray:
        """A view-sized image `(h, w, ...)` placed in its block of the stacked frame (NaN
        elsewhere); a single-view scene's image as it is."""
        if not self.views:
            return image
        row, height, width = self.views[view]
        kind = image.dtype if np.issubdtype(image.dtype, np.floating) else np.float64
        out = np.full((*self.gbuffer.shape, *image.shape[2:]), np.nan, kind)
        out[row:row + height, :width] = image
        return out

    def crop(self, image, view: int):
        """The block of view `view` of a stacked-frame image (a single-view scene's image,
        and an image already of the view's shape, as it is)."""
        if not self.views or np.shape(image)[:2] == tuple(self.views[view][1:]):
            return image
        row, height, width = self.views[view]
        return image[row:row + height, :width]

    def single_view(self, view: int) -> Scene:
        """View `view` as a scene of its own: its camera and its block of the G-buffer
        (a single-view scene: itself)."""
        if not self.views:
            return self
        row = self.views[view][0]
        anchor = np.asarray(self.camera.anchor)[row, 0]
        camera = (DistantCamera(anchor) if bool(np.asarray(self.camera.distant)[row, 0])
                  else EyeCamera(anchor))
        g = self.gbuffer
        crop = lambda a: None if a is None else self.crop(np.asarray(a), view)  # noqa: E731
        return Scene(camera, self.lights, GBuffer(crop(g.position), crop(g.normal),
                                                  crop(g.mask), crop(g.visibility)))

    def view_shape(self, view: int) -> tuple[int, int]:
        return tuple(self.views[view][1:]) if self.views else self.gbuffer.shape

    def __init__(self, camera: Camera, lights, gbuffer: GBuffer, views=()):
        lights = tuple(lights)
        if not lights:
            raise InputError("a scene needs at least one light", field="lights")
        vis = gbuffer.visibility
        if vis is not None and vis.shape[-1] != len(lights):
            raise InputError(
                f"visibility has {vis.shape[-1]} lights, the scene has {len(lights)}",
                field="visibility",
            )
        self.camera = camera
        self.lights = lights
        self.gbuffer = gbuffer
        self.views = tuple(tuple(int(x) for x in view) for view in views)

    @property
    def num_views(self) -> int:
        return max(len(self.views), 1)

    @property
    def num_lights(self) -> int:
        return len(self.lights)


def _camera_anchor(camera) -> np.ndarray:
    if isinstance(camera, ViewsCamera):
        raise InputError("a view's camera must be an EyeCamera or a DistantCamera",
                         field="views")
    return np.asarray(camera.view_dir if isinstance(camera, DistantCamera) else camera.eye)


def _stack(layout, height: int, width: int, arrays, fill) -> np.ndarray:
    """The view-sized `arrays` stacked in their blocks of a `(height, width, ...)` frame."""
    first = np.asarray(arrays[0])
    out = np.full((height, width, *first.shape[2:]), fill, dtype=first.dtype)
    for (row, h, w), array in zip(layout, arrays):
        out[row:row + h, :w] = array
    return out


def lights_on_vector(lights, num_lights: int) -> np.ndarray:
    """A 0/1 vector of the lights that are on, from indices (None: all)."""
    on = np.zeros(num_lights)
    if lights is None:
        on[:] = 1
        return on
    for k in lights:
        if not isinstance(k, int | np.integer) or isinstance(k, bool) or not 0 <= k < num_lights:
            raise InputError(f"light index {k!r} is out of range: the scene has {num_lights} "
                             f"lights (0 to {num_lights - 1})", field="lights")
        on[k] = 1
    return on


def falling_lights(scene) -> list[int]:
    """The point lights with inverse-square falloff."""
    return [k for k, light in enumerate(scene.lights)
            if isinstance(light, PointLight) and light.falloff == "inverse-square"]


def light_attenuation(scene, position, visibility=None):
    """What multiplies each light's intensity at the points `position` `(pixels, 3)`:
    `(pixels, lights)`, the visibility (1 where there is none) times 1/d^2 for point lights
    with inverse-square falloff."""
    ones = jnp.ones((position.shape[0], scene.num_lights), position.dtype)
    factor = ones if visibility is None else visibility
    falling = falling_lights(scene)
    if not falling:
        return factor
    anchor = jnp.stack([scene.lights[k].position for k in falling])  # falling, 3
    squared = jnp.sum((anchor[None] - position[:, None, :]) ** 2, axis=-1)
    inverse = 1 / jnp.where(squared > 0, squared, 1)
    return factor.at[:, jnp.asarray(falling)].multiply(inverse)


def light_directions(scene, position):
    """Unit vectors toward every light, `(pixels, lights, 3)`, at the points `position`
    `(pixels, 3)`: one stacked computation for all lights (no traced loop over them, so
    compile time does not grow with their number)."""
    point = np.array([isinstance(light, PointLight) for light in scene.lights])
    anchor = jnp.stack([light.position if is_point else light.direction
                        for light, is_point in zip(scene.lights, point)])  # lights, 3
    toward = anchor[None] - position[:, None, :]
    length = jnp.linalg.norm(toward, axis=-1, keepdims=True)
    toward = toward / jnp.where(length > 0, length, 1)
    return jnp.where(jnp.asarray(point)[None, :, None], toward,
                     jnp.broadcast_to(anchor[None], toward.shape))
