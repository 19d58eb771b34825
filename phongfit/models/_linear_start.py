"""A data-driven start for models that are linear, per channel, in
`x = [Ia ra, IL_k colour, ..., IL_k]` once two shape parameters are fixed (Strauss and GGX
are: smoothness or roughness, and metalness; GGX needs `IL_k colour^2` too).

For each value of the second parameter's grid, the first is chosen by the least residual of
the linear fit (a grid, then golden section in its log), and the linear solution is factored
into the parameters, using what is known.

Where every intensity is known, the linear fit with one column per light is the wrong
relaxation: on a flat sample lit by directional lights each light's columns are nearly
constant over the pixels, so the ambient column is their combination and the solution splits
it among them arbitrarily (starts with residuals 10^3-10^5 times the optimum's). With the
intensities known, the features are summed over the lights with their intensities, and the
per-channel model `y = Ia ra + colour T + colour^2 Q + W` has two unknowns: `Ia ra`, in closed
form for each colour, and the colour, searched in [0, 1] (`known_lights_fit`).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from .._start import golden_section, psd_pinv
from .._start import linear_fit as _linear_fit
from ._base import UNIT

GOLDEN_STEPS = 12
# The colour search of `known_lights_fit`: a grid over [0, 1], then golden section between
# the neighbours of its best value.
COLOUR_GRID = 33


def linear_fit(data, u):
    """`(x, ssr)` of the per-channel linear fit with features `u = (u0, u1, ..., uB)`."""
    return _linear_fit(data, u[0], u[1:])


def grid_starts(model, data, features, *, colour: str, shape: tuple, second: tuple,
                search=None):
    """The starting vectors, an array `(starts, params)`: per value of `second`'s grid one,
    or two where some intensities are known and some free (`_alternated`); the shape value
    searched on `search` (a thinner sample of `data`; default `data`).

    `features(terms, shape_value, second_value)` gives `(u0, u1, ..., u2)`: `(pixels, 1)`
    and `(pixels, lights)` blocks, the features of `Ia ra`, `IL_k colour`, any others (such
    as `IL_k colour^2`), and `IL_k` last."""
    num_lights = data.lights_on.shape[1]
    free = model.split(np.asarray(data.free), num_lights)
    known = model.split(data.known, num_lights)
    shape_name, shape_grid = shape
    second_name, second_grid = second
    grid = jnp.asarray(shape_grid, data.observed.dtype)
    lights_known = not np.any(free["IL"])
    some_known = not lights_known and not np.all(free["IL"])
    search = data if search is None else search
    if lights_known:
        fit = lambda u, on=data: known_lights_fit(on, u, known["IL"])  # noqa: E731
    else:
        fit = lambda u, on=data: linear_fit(on, u)  # noqa: E731

    def for_second(b):
        if free[shape_name]:
            a = shape_search(lambda a: fit(features(search.terms, a, b), search)[1], grid)
        else:
            a = known[shape_name]
        u = features(data.terms, a, b)
        x, _ = fit(u)
        if lights_known:
            candidates = [_with_lights(x, known["IL"], data, free, known, colour)]
        else:
            x = jnp.concatenate([x[:, : 1 + num_lights], x[:, x.shape[1] - num_lights:]],
                                axis=1)
            candidates = [_factor(x, data, free, known, colour)]
            if some_known:
                candidates.append(_alternated(data, u, candidates[0]["IL"], free, known,
                                              colour))
        for values in candidates:
            values[shape_name], values[second_name] = a, b
        return jnp.stack([_vector(model, values, free, known) for values in candidates])

    seconds = second_grid if free[second_name] else (known[second_name],)
    starts = jax.lax.map(for_second, jnp.asarray(seconds, data.observed.dtype))
    return starts.reshape(-1, starts.shape[-1])


def shape_search(cost, grid):
    """The shape value of least `cost(value)`: the best of `grid` (ascending, > 0), then
    golden section in its log between that value's neighbours."""
    best = jnp.argmin(jax.lax.map(cost, grid))
    low = jnp.log(grid[jnp.maximum(best - 1, 0)])
    high = jnp.log(grid[jnp.minimum(best + 1, grid.size - 1)])
    return jnp.exp(golden_section(lambda log_a: cost(jnp.exp(log_a)), low, high,
                                  GOLDEN_STEPS)[0])


def _with_lights(solution, lights, data, free, known, colour: str) -> dict:
    """The values from `known_lights_fit`'s `(ambient, colour)` and the intensities."""
    ambient, hue = solution
    values = _factor_ambient(ambient, data, free, known)
    values[colour], values["IL"] = hue, lights
    return values


# Where some intensities are known and some free, the factored linear solution is one start;
# the second alternates from its intensities: the colour and Ia ra given them
# (`known_lights_fit`), then the free intensities given those (least squares per channel),
# ALTERNATIONS times. Neither start is better on every problem (on experiment 10's random
# GGX problems each reaches the optimum where the other fails), so both are refined.
ALTERNATIONS = 3


def _alternated(data, u, lights, free, known, colour: str) -> dict:
    for _ in range(ALTERNATIONS):
        (ambient, hue), _ = known_lights_fit(data, u, lights)
        lights = _lights_given_colour(data, u, hue, ambient, free["IL"], known["IL"])
    return _with_lights(known_lights_fit(data, u, lights)[0], lights, data, free, known,
                        colour)


def known_lights_fit(data, u, lights):
    """`((ambient, colour), ssr)`: per channel, the least-squares `Ia ra` and colour in [0, 1]
    of `y = Ia ra + colour T + colour^2 Q + W`, where T, Q and W are the blocks of
    `u = (u0, tinted, [squared,] white)` summed over each image's lights with their known
    intensities `lights` `(M, 3)` (no `squared` block: Q = 0)."""
    slots, on = data.slots, data.slot_weight
    intensity = on[..., None] * lights[slots]  # images, slots, 3
    tinted, squared, white = (jnp.einsum("ipl,ilc->ipc", jnp.moveaxis(block[:, slots], 1, 0),
                                         intensity) for block in _blocks(u))
    z = jnp.stack([jnp.ones_like(tinted), tinted, squared, data.observed - white], axis=-1)
    weight = jnp.broadcast_to(data.weight, data.observed.shape)
    moments = jnp.einsum("ipc,ipca,ipcb->cab", weight, z, z)  # 3, 4, 4

    def ssr(colour):
        """Per channel, the residual at `colour` (3,) with `Ia ra` eliminated."""
        c = jnp.stack([jnp.zeros_like(colour), -colour, -colour**2, jnp.ones_like(colour)], 1)
        total = jnp.einsum("ca,cab,cb->c", c, moments, c)
        mean = jnp.einsum("ca,ca->c", moments[:, 0], c)
        count = moments[:, 0, 0]
        return total - mean**2 / jnp.where(count > 0, count, 1), mean / jnp.maximum(count, 1e-30)

    grid = jnp.linspace(0.0, 1.0, COLOUR_GRID, dtype=data.observed.dtype)
    on_grid = jax.vmap(lambda g: ssr(jnp.full(3, g, grid.dtype))[0])(grid)  # grid, 3
    best = jnp.argmin(on_grid, axis=0)
    step = grid[1] - grid[0]
    low = jnp.maximum(grid[best] - step, 0.0)
    high = jnp.minimum(grid[best] + step, 1.0)
    colour, residual = golden_section(lambda x: ssr(x)[0], low, high, GOLDEN_STEPS)
    # golden_section compares the channels' costs elementwise, so each channel is searched
    # on its own.
    _, ambient = ssr(colour)
    return (ambient, colour), jnp.sum(residual)


def _blocks(u):
    """`(tinted, squared, white)` `(pixels, M)` of `u = (u0, tinted, [squared,] white)`."""
    squared = u[2] if len(u) == 4 else jnp.zeros_like(u[1])
    return u[1], squared, u[-1]


def _lights_given_colour(data, u, colour, ambient, free_lights, known_lights):
    """Each free light's intensity per channel by least squares, given the colour and
    `Ia ra`: `y - Ia ra = sum_k IL_k (colour T_k + colour^2 Q_k + W_k)`."""
    tinted, squared, white = _blocks(u)
    per_light = (tinted[..., None] * colour + squared[..., None] * colour**2
                 + white[..., None])  # pixels, M, 3
    slots, on = data.slots, data.slot_weight
    local = jnp.moveaxis(per_light[:, slots], 1, 0) * on[:, None, :, None]  # i, p, L, 3
    weight = jnp.broadcast_to(data.weight, data.observed.shape)
    gram = jnp.einsum("ipc,ipac,ipbc->icab", weight, local, local)
    rhs = jnp.einsum("ipc,ipac->ica", weight * (data.observed - ambient), local)
    num_lights = data.num_lights
    total = jnp.zeros((3, num_lights, num_lights), gram.dtype).at[
        :, slots[:, :, None], slots[:, None, :]].add(jnp.moveaxis(gram, 1, 0))
    total_rhs = jnp.zeros((3, num_lights), rhs.dtype).at[:, slots].add(jnp.moveaxis(rhs, 1, 0))
    free_lights = jnp.asarray(free_lights).T  # 3, M
    fixed = jnp.where(free_lights, 0.0, known_lights.T)
    both = free_lights[:, :, None] & free_lights[:, None, :]
    reduced = jnp.where(both, total, 0)
    target = jnp.where(free_lights, total_rhs - jnp.einsum("cab,cb->ca", total, fixed), 0)
    solved = jnp.einsum("cab,cb->ca", psd_pinv(reduced), target)
    floor = 1e-3 * jnp.max(jnp.abs(data.observed))
    return jnp.where(free_lights, jnp.maximum(solved, floor), fixed).T


def lights_and_colour(x, data, free_lights, known_lights, gram=None):
    """`(IL, colour)` from the linear solution `x` (3, 1 + 2M) = [ambient, IL_k colour,
    IL_k]: the colour from the lights whose IL is known (else from the IL the white part
    gives), then each free IL from both parts, least squares per channel:
    IL_k = (tinted_k colour + white_k) / (colour^2 + 1), or tinted_k / colour where the
    white part is negative. The white part alone is the highlight's, which a light with no
    highlight in view leaves near 0 or negative; the tinted part is its diffuse term, which
    every lit pixel shows.

    With `gram`, the features' Gram matrices (`linear_fit`'s), each part is read through
    what it predicts rather than through its coefficient: where a light's two features are
    nearly proportional (a metal's lobe is in both), noise splits the prediction between
    them arbitrarily (on a noisy 16-image metal the colour fell to its floor and IL rose
    ten-fold), but the prediction itself is well determined. The colour is then the least
    squares fit of `IL_k (colour tinted_feature + white_feature)` to light k's prediction
    over the reference lights, and each free IL the least squares fit to its own."""
    if gram is not None:
        return _lights_and_colour_by_prediction(x, data, free_lights, known_lights, gram)
    tinted, white, floor, free_lights, guess, weight = _parts(x, data, free_lights,
                                                              known_lights)
    colour = (jnp.sum(weight * tinted * guess, 0)
              / jnp.maximum(jnp.sum(weight * guess**2, 0), floor**2))
    colour = jnp.clip(colour, 0.02, 1.0)
    combined = jnp.where(white > 0, (tinted * colour + white) / (colour**2 + 1),
                         tinted / colour)
    lights = jnp.where(free_lights, jnp.maximum(combined, floor), known_lights)
    return lights, colour


def _parts(x, data, free_lights, known_lights):
    """`(tinted, white, floor, free_lights, guess, weight)` of `lights_and_colour`: each
    light's two coefficients `(lights, 3)`, the floor on a coefficient, the lights whose IL
    the colour is read against and their IL (the known ones where any is known, else the
    white part), and their weights."""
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
    return tinted, white, floor, free_lights, guess, weight


def _lights_and_colour_by_prediction(x, data, free_lights, known_lights, gram):
    """`lights_and_colour` from the predictions of each light's two features (see there)."""
    num_lights = data.lights_on.shape[1]
    tinted, white, _, free_lights, guess, weight = _parts(x, data, free_lights, known_lights)
    k = np.arange(num_lights)
    tt, ww = gram[:, 1 + k, 1 + k].T, gram[:, 1 + num_lights + k, 1 + num_lights + k].T
    tw = gram[:, 1 + k, 1 + num_lights + k].T  # each (lights, 3)
    # <tinted feature, prediction> and <white feature, prediction> per light and channel
    on_tinted, on_white = tinted * tt + white * tw, tinted * tw + white * ww
    colour = (jnp.sum(weight * guess * (on_tinted - guess * tw), 0)
              / jnp.maximum(jnp.sum(weight * guess**2 * tt, 0), jnp.finfo(x.dtype).tiny))
    colour = jnp.clip(colour, 0.02, 1.0)
    norm = colour**2 * tt + 2 * colour * tw + ww
    fitted = jnp.where(norm > 0, (colour * on_tinted + on_white) / jnp.where(norm > 0, norm, 1),
                       0)
    # a floor from the lights themselves: noise that splits a prediction between two nearly
    # proportional features makes the coefficients, and so `floor`, large
    least = 1e-3 * jnp.maximum(jnp.max(jnp.where(free_lights, fitted, known_lights)),
                               jnp.finfo(x.dtype).tiny)
    lights = jnp.where(free_lights, jnp.maximum(fitted, least), known_lights)
    return lights, colour


def _factor(x, data, free, known, colour: str) -> dict:
    """`ra`, `Ia`, the colour and `IL` from the linear solution `x` (3, 1 + 2M)."""
    lights, hue = lights_and_colour(x, data, free["IL"], known["IL"])
    values = _factor_ambient(x[:, 0], data, free, known, 1e-3 * jnp.max(jnp.abs(x)))
    values[colour], values["IL"] = hue, lights
    return values


def _factor_ambient(ambient, data, free, known, floor=None) -> dict:
    """`ra` and `Ia` from `Ia ra` per channel, using what is known."""
    if floor is None:
        floor = 1e-3 * jnp.maximum(jnp.max(jnp.abs(ambient)), jnp.max(jnp.abs(data.observed)))
    ia = jnp.where(jnp.asarray(free["Ia"]),
                   jnp.where(jnp.asarray(free["ra"]), 1.0,
                             ambient / jnp.maximum(known["ra"], floor)), known["Ia"])
    ia = jnp.maximum(ia, floor)
    ra = jnp.maximum(ambient / ia, floor)
    return {"ra": ra, "Ia": ia}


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
