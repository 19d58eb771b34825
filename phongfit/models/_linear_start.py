"""A data-driven start for models that are linear, per channel, in
`x = [Ia ra, IL_k colour, ..., IL_k]` once two shape parameters are fixed (Strauss and GGX
are: smoothness or roughness, and metalness; GGX needs `IL_k colour^2` too).

For each value of the second parameter's grid, the first is chosen by the least residual of
the linear fit (a grid, then golden section in its log), and the linear solution is factored
into the parameters, using what is known.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from .._start import golden_section
from .._start import linear_fit as _linear_fit
from ._base import UNIT

GOLDEN_STEPS = 12


def linear_fit(data, u):
    """`(x, ssr)` of the per-channel linear fit with features `u = (u0, u1, ..., uB)`."""
    return _linear_fit(data, u[0], u[1:])


def grid_starts(model, data, features, *, colour: str, shape: tuple, second: tuple):
    """Starting vectors `(starts, params)`, one per value of `second`'s grid.

    `features(terms, shape_value, second_value)` gives `(u0, u1, ..., u2)`: `(pixels, 1)`
    and `(pixels, lights)` blocks, the features of `Ia ra`, `IL_k colour`, any others (such
    as `IL_k colour^2`), and `IL_k` last."""
    num_lights = data.lights_on.shape[1]
    free = model.split(np.asarray(data.free), num_lights)
    known = model.split(data.known, num_lights)
    shape_name, shape_grid = shape
    second_name, second_grid = second
    grid = jnp.asarray(shape_grid, data.observed.dtype)

    def for_second(b):
        cost = lambda log_a: linear_fit(data, features(data.terms, jnp.exp(log_a), b))[1]  # noqa: E731
        if free[shape_name]:
            ssr = jax.lax.map(lambda a: linear_fit(data, features(data.terms, a, b))[1], grid)
            best = jnp.argmin(ssr)
            low = jnp.log(grid[jnp.maximum(best - 1, 0)])
            high = jnp.log(grid[jnp.minimum(best + 1, grid.size - 1)])
            a = jnp.exp(golden_section(cost, low, high, GOLDEN_STEPS)[0])
        else:
            a = known[shape_name]
        x, _ = linear_fit(data, features(data.terms, a, b))
        x = jnp.concatenate([x[:, : 1 + num_lights], x[:, x.shape[1] - num_lights:]], axis=1)
        values = _factor(x, data, free, known, colour)
        values[shape_name], values[second_name] = a, b
        return _vector(model, values, free, known)

    seconds = second_grid if free[second_name] else (known[second_name],)
    return jax.lax.map(for_second, jnp.asarray(seconds, data.observed.dtype))


def lights_and_colour(x, data, free_lights, known_lights):
    """`(IL, colour)` from the linear solution `x` (3, 1 + 2M) = [ambient, IL_k colour,
    IL_k]: the colour from the lights whose IL is known (else from the IL the white part
    gives), then each free IL from both parts, least squares per channel:
    IL_k = (tinted_k colour + white_k) / (colour^2 + 1), or tinted_k / colour where the
    white part is negative. The white part alone is the highlight's, which a light with no
    highlight in view leaves near 0 or negative; the tinted part is its diffuse term, which
    every lit pixel shows."""
    num_lights = data.lights_on.shape[1]
    floor = 1e-3 * jnp.max(jnp.abs(x))
    tinted, white = x[:, 1: 1 + num_lights].T, x[:, 1 + num_lights:].T
    used = jnp.any(data.lights_on > 0, axis=0)[:, None].astype(x.dtype)
    free_lights = jnp.asarray(free_lights)
    reference = used * jnp.where(free_lights, 0.0, 1.0)
    has_known = jnp.sum(reference, axis=0) > 0
    from_white = jnp.where(free_lights, jnp.maximum(white, floor), known_lights)
    guess = jnp.where(has_known, known_lights, from_white)
    weight = jnp.where(has_known, reference, used)
    colour = (jnp.sum(weight * tinted * guess, 0)
              / jnp.maximum(jnp.sum(weight * guess**2, 0), floor**2))
    colour = jnp.clip(colour, 0.02, 1.0)
    combined = jnp.where(white > 0, (tinted * colour + white) / (colour**2 + 1),
                         tinted / colour)
    lights = jnp.where(free_lights, jnp.maximum(combined, floor), known_lights)
    return lights, colour


def _factor(x, data, free, known, colour: str) -> dict:
    """`ra`, `Ia`, the colour and `IL` from the linear solution `x` (3, 1 + 2M)."""
    floor = 1e-3 * jnp.max(jnp.abs(x))
    ambient = x[:, 0]
    lights, hue = lights_and_colour(x, data, free["IL"], known["IL"])
    ia = jnp.where(jnp.asarray(free["Ia"]),
                   jnp.where(jnp.asarray(free["ra"]), 1.0,
                             ambient / jnp.maximum(known["ra"], floor)), known["Ia"])
    ia = jnp.maximum(ia, floor)
    ra = jnp.maximum(ambient / ia, floor)
    return {colour: hue, "ra": ra, "Ia": ia, "IL": lights}


def _vector(model, values: dict, free: dict, known: dict):
    """The flat start: known entries as given, free unit-range values kept inside (0.02,
    0.98) so that the logistic map is not flat there."""
    parts = []
    for field in model.fields():
        value = jnp.broadcast_to(jnp.asarray(values[field], known[field].dtype),
                                 known[field].shape)
        if model.ranges[field] == UNIT:
            value = jnp.clip(value, 0.02, 0.98)
        parts.append(jnp.where(jnp.asarray(free[field]), value, known[field]).reshape(-1))
    return jnp.concatenate(parts)
