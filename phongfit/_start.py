"""The default start, from the data alone.

For a fixed h the model is linear in `x_c = [Ia ra, IL_k rd, IL_k rs]` per channel, so a
linear least-squares solve per trial h gives the best fit at that h. A coarse grid in log h
brackets the best h, golden-section steps narrow it, and the linear solution is factored
into the physical parameters (using whatever is known; where nothing fixes a scale, the
start takes Ia = 1 or IL = 1 for one light, which the fit is free to leave).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from ._data import ModelData
from ._linalg import cholesky, eigh, lower_solve
from ._params import H_INDEX
from ._stats import channel_grams, local_features

GRID = tuple(float(h) for h in np.geomspace(1.0, 1024.0, 11))
GOLDEN_STEPS = 8
_INV_PHI = (np.sqrt(5.0) - 1) / 2


def linear_fit(data: ModelData, u0, blocks, *, with_gram: bool = False):
    """`(x, ssr)` (`with_gram`: `(x, ssr, G)`, G the features' `(3, 1 + BM, 1 + BM)` Gram
    matrices per channel): the least-squares solution per channel of a model linear in the
    features
    `[u0, block_1k, ..., block_Bk]` per pixel (`u0` `(pixels, 1)`, each block `(pixels, M)`),
    where image i sees only the lights of its slots; and its residual, from the normal
    equations (accurate enough to compare trial values of a shape parameter). The Gram
    matrices are formed per image over its slots and added into the global `(1 + BM)^2`
    ones, so the pass over the pixels costs (1 + BL)^2 per pixel and image, not (1 + BM)^2."""
    num_lights, count = data.num_lights, len(blocks)
    u = local_features(jnp.concatenate([u0, *blocks], axis=1), data)
    weighted = data.weight * data.observed
    gram = channel_grams(data.weight, u)
    rhs = jnp.einsum("ipc,ipa->ica", weighted, u)
    slots, on = data.slots, data.slot_weight
    columns = jnp.concatenate([jnp.zeros_like(slots[:, :1])]
                              + [1 + b * num_lights + slots for b in range(count)], axis=1)
    select = jnp.concatenate([jnp.ones_like(on[:, :1])] + [on] * count, axis=1)
    size = 1 + count * num_lights
    local = select[:, None, :, None] * gram * select[:, None, None, :]
    total = jnp.zeros((3, size, size), gram.dtype).at[
        :, columns[:, :, None], columns[:, None, :]].add(jnp.moveaxis(local, 1, 0))
    total_rhs = jnp.zeros((3, size), rhs.dtype).at[:, columns].add(
        jnp.moveaxis(select[:, None, :] * rhs, 1, 0))
    x = jnp.einsum("cab,cb->ca", psd_pinv(total), total_rhs)
    ssr = jnp.sum(weighted * data.observed) - jnp.sum(x * total_rhs)
    return (x, ssr, total) if with_gram else (x, ssr)


def _linear_solve(data: ModelData, h):
    """`(x, ssr)` at `h`: x[c] = [Ia ra, IL_k rd, IL_k rs] for channel c."""
    geometry = data.geometry
    diffuse = geometry.diffuse
    return linear_fit(data, jnp.ones_like(diffuse[:, :1]), [diffuse, geometry.specular(h)])


def psd_pinv(gram):
    """Pseudo-inverse of symmetric PSD Gram matrices `(channels, K, K)`, Jacobi-scaled first
    so that a feature seen by few pixels (a small highlight) is not cut off as noise."""
    diag = jnp.diagonal(gram, axis1=-2, axis2=-1)
    # A feature with almost no energy (a highlight at grazing angles) is not amplified past
    # 1e3: its direction is then cut off below rather than given a huge coefficient.
    diag = jnp.maximum(diag, 1e-6 * jnp.max(diag, axis=-1, keepdims=True))
    inv_root = jnp.where(diag > 0, 1 / jnp.sqrt(jnp.where(diag > 0, diag, 1)), 0)
    scaled = gram * inv_root[:, :, None] * inv_root[:, None, :]
    pinv = jax.lax.map(_scaled_pinv, scaled)
    return pinv * inv_root[:, :, None] * inv_root[:, None, :]


def _scaled_pinv(scaled):
    """The pseudo-inverse of one Jacobi-scaled Gram matrix: without its directions of
    eigenvalue at most `_cut` of the largest (1e3 rounding units). By the Cholesky factor
    where that provably cuts nothing, more cheaply than by the eigen-decomposition (with 128
    lights, K = 257, the Phong start's 32 linear solves took most of a fit's time;
    experiment 27); by the eigen-decomposition where it may.

    The factor's test is `1 / |L^-1|_F^2 >= cut trace`: the least eigenvalue is
    `1 / |L^-1|_2^2`, no less than the left side, and the trace is no less than the largest
    eigenvalue, so where it holds every eigenvalue is above the cut and the pseudo-inverse is
    the inverse. A feature no pixel sees (a zero row) is left out of the factor and gets 0,
    as the eigen-decomposition gives it."""
    if _cut(scaled.dtype) > _FACTOR_CUT:  # float32: the test fails where the factor would do
        return _eigh_pinv(scaled)
    inverse, well = _by_factor(scaled)
    return jax.lax.cond(well, lambda: inverse, lambda: _eigh_pinv(scaled))


def _by_factor(scaled):
    """`(inverse, holds)`: the inverse by the Cholesky factor (0 on the rows no pixel sees),
    and whether it is the pseudo-inverse (`_scaled_pinv`'s test)."""
    live = jnp.diagonal(scaled) > 0
    both = live[:, None] & live[None, :]
    eye = jnp.eye(scaled.shape[0], dtype=scaled.dtype)
    lower = cholesky(jnp.where(both, scaled, eye))
    inverse_lower = jnp.where(both, lower_solve(lower, eye), 0)
    bound = 1 / jnp.sum(inverse_lower**2)
    cut = _cut(scaled.dtype) * jnp.trace(scaled)
    holds = jnp.all(jnp.isfinite(inverse_lower)) & (bound >= cut)
    return inverse_lower.T @ inverse_lower, holds


# The factor is tried only where the cut-off is at most this (float64's: 2.2e-13). Its test
# bounds the least eigenvalue from below by up to K times too little: on experiment 27's
# 128-light Phong start, 0.0034 for a least eigenvalue of 0.12, where float32's cut-off times
# the trace is 0.031, so in float32 the test failed and both decompositions ran.
_FACTOR_CUT = 1e-10


def _cut(dtype):
    return 1e3 * jnp.finfo(dtype).eps


def _eigh_pinv(scaled):
    values, vectors = eigh(scaled)
    keep = values > values[-1] * _cut(scaled.dtype)
    inverse = jnp.where(keep, 1 / jnp.where(keep, values, 1), 0)
    return (vectors * inverse[None, :]) @ vectors.T


def best_h(data: ModelData):
    """The h of least linear-fit residual: grid, then golden section in log h."""
    grid = jnp.asarray(GRID, dtype=data.observed.dtype)
    ssr = jax.lax.map(lambda h: _linear_solve(data, h)[1], grid)
    # Refine the two best local minima of the grid: with many lights a wrong basin can
    # come close to the right one on a coarse grid.
    interior = jnp.concatenate([jnp.array([True]), ssr[1:] <= ssr[:-1]]) & jnp.concatenate(
        [ssr[:-1] <= ssr[1:], jnp.array([True])])
    ranked = jnp.argsort(jnp.where(interior, ssr, jnp.inf))
    cost = lambda t: _linear_solve(data, jnp.exp(t))[1]  # noqa: E731

    def refine(best):
        low = jnp.log(grid[jnp.maximum(best - 1, 0)])
        high = jnp.log(grid[jnp.minimum(best + 1, grid.size - 1)])
        return golden_section(cost, low, high)

    candidates, costs = jax.lax.map(refine, ranked[:2])
    return jnp.exp(candidates[jnp.argmin(costs)])


def golden_section(cost, low, high, steps: int = GOLDEN_STEPS):
    """`(x, cost(x))`: the least of `cost` found in [low, high] by golden-section steps (one
    new evaluation per step: the surviving interior point keeps its value).

    Every evaluation, the first two interior points' as well, is the one call of `cost` in
    the body of one loop (rounds 0 and 1 evaluate those points, then the steps follow), so
    that the compiled program holds `cost` once rather than three times: a linear fit over
    the subsample with its pseudo-inverse, for each golden section of every model's starts
    (experiment 37)."""
    left = high - _INV_PHI * (high - low)
    right = low + _INV_PHI * (high - low)

    def round_(i, state):
        low, high, left, right, f_left, f_right = state
        keep_left = f_left < f_right
        new_low, new_high = jnp.where(keep_left, low, left), jnp.where(keep_left, right, high)
        probe = jnp.where(keep_left, new_high - _INV_PHI * (new_high - new_low),
                          new_low + _INV_PHI * (new_high - new_low))
        value = cost(jnp.where(i == 0, left, jnp.where(i == 1, right, probe)))
        stepped = (new_low, new_high,
                   jnp.where(keep_left, probe, right), jnp.where(keep_left, left, probe),
                   jnp.where(keep_left, value, f_right), jnp.where(keep_left, f_left, value))
        return jax.tree_util.tree_map(
            lambda first, second, later: jnp.where(i == 0, first, jnp.where(i == 1, second,
                                                                            later)),
            (*state[:4], value, f_right), (*state[:4], f_left, value), stepped)

    shape = jax.eval_shape(cost, left)
    unknown = jnp.zeros(shape.shape, shape.dtype)  # the costs until rounds 0 and 1 give them
    state = (low, high, left, right, unknown, unknown)
    _, _, left, right, f_left, f_right = jax.lax.fori_loop(0, steps + 2, round_, state)
    return jnp.where(f_left < f_right, left, right), jnp.minimum(f_left, f_right)


def start(data: ModelData, search: ModelData | None = None) -> jax.Array:
    """The default starting parameter vector (physical values, known entries as given); h
    searched on `search` (a thinner sample of `data`; default `data`)."""
    free = np.asarray(data.free)
    known = data.known
    h = best_h(data if search is None else search) if free[H_INDEX] else known[H_INDEX]
    x, _ = _linear_solve(data, h)
    phi = _factor(x, data, h)
    phi = jnp.where(jnp.asarray(free), phi, known)
    return phi


def _factor(x, data: ModelData, h):
    """Physical parameters from the per-channel linear solution `x` (3, 1 + 2M)."""
    free = np.asarray(data.free)
    num_lights = data.num_lights
    known = data.known
    # A start at (nearly) zero would sit where the softplus map is flat; a floor keeps every
    # free value where the solver can move it.
    weight = jnp.broadcast_to(data.weight, data.observed.shape)
    tiny = 1e-3 * jnp.sum(weight * jnp.abs(data.observed)) / jnp.maximum(jnp.sum(weight), 1)
    positive = lambda v: jnp.maximum(v, tiny)  # noqa: E731
    ambient = x[:, 0]
    diffuse = x[:, 1 : 1 + num_lights].T
    specular = x[:, 1 + num_lights :].T
    ra_free, rd_free, rs_free, ia_free = free[0], free[3], free[6], free[10]
    light_free = free[13::3]
    if not ia_free:
        ia = known[10:13]
        ra = ambient / ia if ra_free else known[0:3]
    elif not ra_free:
        ra = known[0:3]
        ia = ambient / positive(ra)
    else:
        ia, ra = jnp.ones(3, x.dtype), ambient
    ra, ia = positive(ra), positive(ia)

    used = jnp.any(data.lights_on > 0, axis=0)
    known_il = jnp.where(jnp.asarray(light_free)[:, None], 0.0, known[13:].reshape(-1, 3))
    fixed = jnp.asarray(~light_free) & used
    if not rd_free:
        fallback = used, diffuse / positive(known[3:6])
    elif not rs_free:
        fallback = used, specular / positive(known[6:9])
    else:
        first_used = jnp.arange(num_lights) == jnp.argmax(used)
        fallback = first_used, jnp.ones_like(diffuse)
    has_known = jnp.any(fixed)
    reference = jnp.where(has_known, fixed, fallback[0])
    guess = jnp.where(has_known, known_il, fallback[1])
    mask = reference.astype(x.dtype)[:, None]

    def scale(values):
        return jnp.sum(mask * values * guess, 0) / positive(jnp.sum(mask * guess**2, 0))

    rd = scale(diffuse) if rd_free else known[3:6]
    rs = scale(specular) if rs_free else known[6:9]
    rd, rs = positive(rd), positive(rs)
    il = (diffuse * rd + specular * rs) / (rd**2 + rs**2)
    il = jnp.maximum(il, 0.05 * jnp.max(il, axis=0, keepdims=True))
    il = jnp.where(jnp.asarray(light_free)[:, None], il, known[13:].reshape(-1, 3))
    h = jnp.maximum(h, 1 + 1e-6)
    return jnp.concatenate([ra, rd, rs, h[None], ia, il.reshape(-1)])
