"""Candidate captures and priors for `plan`: directional lights over a hemisphere or on a
ring, point lights at a distance, the axis toward the camera, and a Latin-hypercube prior
across parameter ranges."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from .._errors import InputError
from .._scene import DirectionalLight, PointLight, Scene
from ..models import model_of
from ..models._base import AT_LEAST_ONE, UNIT


def hemisphere(count: int, *, axis=(0.0, 0.0, 1.0), distance: float | None = None,
               centre=(0.0, 0.0, 0.0)) -> list[DirectionalLight] | list[PointLight]:
    """`count` lights spread evenly over the hemisphere about `axis` (a Fibonacci lattice),
    from the pole toward the horizon: directional, or with `distance`, point lights that far
    from `centre` (a near-light rig: an LED dome, a turntable's lamps)."""
    if not isinstance(count, int) or count < 1:
        raise InputError(f"expected a number of candidates >= 1, got {count!r}",
                         field="candidates")
    if distance is not None and not (np.isfinite(distance) and distance > 0):
        raise InputError(f"expected a distance > 0, got {distance!r}", field="candidates")
    k = np.arange(count) + 0.5
    z = 1 - k / count  # uniform in solid angle over the hemisphere
    phi = np.pi * (1 + 5**0.5) * k
    radius = np.sqrt(1 - z**2)
    local = np.stack([radius * np.cos(phi), radius * np.sin(phi), z], -1)
    directions = _rotate_to(local, axis)
    if distance is None:
        return [DirectionalLight(d) for d in directions]
    return [PointLight(np.asarray(centre, float) + distance * d) for d in directions]


def prior_samples(base, ranges: dict, count: int = 8, *, seed: int = 0) -> list:
    """`count` materials across `ranges`, a prior for `plan` (a design good across them).

    `base` is a material of the model (its parameter pytree): the fields not in `ranges`
    keep its values. `ranges` maps a field to `(low, high)` (every channel of an RGB field
    drawn in it, each on its own) or, for an RGB field, one `(low, high)` per channel. The
    samples are a Latin hypercube: along every drawn value, each of `count` equal strata
    holds one sample (log-spaced for exponents, whose range is [1, inf), uniform for the
    rest); `seed` fixes the draw."""
    spec = model_of(base)
    if spec is None:
        raise InputError(f"{type(base).__name__} are not parameters of any model",
                         field="prior")
    if isinstance(count, bool) or not isinstance(count, int) or count < 1:
        raise InputError(f"expected a number of samples >= 1, got {count!r}",
                         field="prior.samples")
    if not isinstance(ranges, dict) or not ranges:
        raise InputError('expected ranges by field, e.g. {"h": [10, 80]}', field="prior.ranges")
    rng = np.random.default_rng(seed)
    values = {field: np.asarray(getattr(base, field), float) for field in spec.fields()}
    drawn = {field: np.repeat(values[field][None], count, axis=0) for field in values}
    material = [f for f in spec.fields() if f not in ("Ia", "IL")]
    for field, given in ranges.items():
        where = f"prior.ranges.{field}"
        if field not in material:
            raise InputError(f"{field!r} is not a material parameter of the {spec.name} "
                             f"model ({', '.join(material)})", field=where)
        shape = values[field].shape
        try:
            bounds = np.broadcast_to(np.asarray(given, float), (*shape, 2))
        except ValueError:
            raise InputError(f"expected [low, high]{' or one per channel' if shape else ''}, "
                             f"got {given!r}", field=where) from None
        low, high = bounds[..., 0], bounds[..., 1]
        kind = spec.ranges[field]
        floor = 1.0 if kind == AT_LEAST_ONE else 0.0
        if not (np.all(np.isfinite(bounds)) and np.all(low <= high) and np.all(low >= floor)
                and (kind != UNIT or np.all(high <= 1))):
            limit = {UNIT: "[0, 1]", AT_LEAST_ONE: "[1, inf)"}.get(kind, "[0, inf)")
            raise InputError(f"expected low <= high inside the model's range {limit}, got "
                             f"{given!r}", field=where)
        strata = np.stack([rng.permutation(count) for _ in range(int(np.prod(shape)))], -1)
        unit = ((strata + rng.uniform(size=strata.shape)) / count).reshape(count, *shape)
        if kind == AT_LEAST_ONE:
            drawn[field] = np.exp(np.log(low) + unit * (np.log(high) - np.log(low)))
        else:
            drawn[field] = low + unit * (high - low)
    return [spec.params_type(**{field: drawn[field][i] for field in drawn})
            for i in range(count)]


def ring(count: int, elevation: float, *, axis=(0.0, 0.0, 1.0)) -> list[DirectionalLight]:
    """`count` directional lights evenly round a ring at `elevation` degrees above the
    plane perpendicular to `axis`."""
    if not isinstance(count, int) or count < 1 or not 0 <= elevation <= 90:
        raise InputError(f"expected a ring of >= 1 lights at 0 to 90 degrees, got {count!r} "
                         f"at {elevation!r}", field="candidates")
    angle = 2 * np.pi * np.arange(count) / count
    up = np.radians(elevation)
    local = np.stack([np.cos(up) * np.cos(angle), np.cos(up) * np.sin(angle),
                      np.full(count, np.sin(up))], -1)
    return [DirectionalLight(d) for d in _rotate_to(local, axis)]


def _rotate_to(local: np.ndarray, axis) -> np.ndarray:
    """Rotate vectors about +z so that +z goes to `axis`."""
    z = np.asarray(axis, float) / np.linalg.norm(axis)
    helper = np.array([1.0, 0, 0]) if abs(z[0]) < 0.9 else np.array([0, 1.0, 0])
    x = np.cross(helper, z)
    x /= np.linalg.norm(x)
    return local @ np.stack([x, np.cross(z, x), z])


def view_axis(scene: Scene) -> np.ndarray:
    """The direction from the object toward the viewer (the hemisphere candidates face)."""
    index = np.flatnonzero(np.asarray(scene.gbuffer.mask))
    position = np.asarray(scene.gbuffer.position).reshape(-1, 3)[index]
    toward = np.asarray(scene.camera.view(jnp.asarray(position), jnp.asarray(index))).mean(0)
    return toward / np.linalg.norm(toward)
