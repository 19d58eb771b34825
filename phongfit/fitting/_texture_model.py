"""A texture for any model that names one (`model.texture`, e.g. GGX's base colour): a
per-pixel colour fitted with the global parameters, where per channel the shading is a
polynomial of degree 1 or 2 in that colour (`model.texture_degree`; GGX's base colour enters
c_diff and F0, so its square appears where metallic is neither 0 nor 1).

For given global parameters, at each pixel and channel and over the images i,
`y_i(b) = A_i + b T_i + b^2 Q_i` exactly; A, T and Q come from the model's `shade` at
b = 0, 1/2 and 1. Each pixel's colour minimises `sum_i w (y_i(b) - o_i)^2` over the field's
range (the unit interval, or b >= 0): in closed form for degree 1, and for degree 2 as the
best of the quartic's local minima (each found by bisection where f' rises through 0); the
other, if any, says how well the data tell the two apart. The solver then sees only the
global parameters (variable projection, Golub and Pereyra 1973):

- the gradient is the model's with the colour held at its optimum (the envelope theorem);
- J^T J is Kaufman's (1975): the model's Jacobian with each pixel's colour direction dy/db
  projected out, where the colour is inside its range (at a bound it stays there under small
  changes of the globals, and nothing is projected).

Everything is per pixel, so the normal equations are summed over blocks of pixels
(`sum_blocks`): memory is one block's Jacobian (free globals x images x block).

The Phong family has its own closed-form path (`phongfit.fitting._texture`); this one serves
every other model, and agrees with that path on Phong data (tests/test_texture.py).
"""

from __future__ import annotations

import dataclasses

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._data import ModelData, map_blocks, sum_blocks
from .._solve import Solved, solve_from, solve_normals
from ..models._base import UNIT
from ._fit import _solve as untextured

BISECTIONS = 60  # halvings of a bracket of [0, 1]: below float64's spacing at 1


def textured(model, data: ModelData) -> ModelData:
    """`data` with the texture field fixed (its value is a placeholder: each pixel has its
    own)."""
    where = model.index(model.texture, data.num_lights).ravel()
    free = np.asarray(data.free).copy()
    free[where] = False
    return dataclasses.replace(data, known=data.known.at[where].set(0.5),
                               free=tuple(bool(f) for f in free))


def _with_colour(model, phi, colour, num_lights: int):
    """The parameters of `phi` with the texture field replaced by `colour` `(pixels, 3)`."""
    params = model.from_vector(phi, num_lights)
    return eqx.tree_at(lambda p: getattr(p, model.texture), params, colour)


def _coefficients(model, phi, terms, lights_on):
    """`(A, T, Q)`, each `(images, pixels, 3)`: the shading is A + b T + b^2 Q in each
    pixel's colour b (Q = 0 for degree 1)."""
    pixels = jax.tree_util.tree_leaves(terms)[0].shape[0]

    def at(value):
        colour = jnp.full((pixels, 3), value, phi.dtype)
        return model.shade(_with_colour(model, phi, colour, lights_on.shape[1]), terms,
                           lights_on)

    zero, one = at(0.0), at(1.0)
    if model.texture_degree == 1:
        return zero, one - zero, jnp.zeros_like(zero)
    square = 2 * (one + zero - 2 * at(0.5))
    return zero, one - zero - square, square


def _range(model):
    return (0.0, 1.0) if model.ranges[model.texture] == UNIT else (0.0, np.inf)


def best_colour(model, a, t, q, observed, weight):
    """Each pixel's colour `(pixels, 3)` that minimises `f(b) = sum_i w (a + b t + b^2 q -
    o)^2` over the texture field's range (0 where no image constrains it), and the `rival`:
    how much more the other local minimum of f leaves, where there is one (degree 2: the
    diffuse term (1 - F) c_diff of a metal peaks inside [0, 1], so two colours can fit
    nearly alike; 0 where they tie to rounding); inf where there is none."""
    low, high = _range(model)
    d = a - observed
    moment = lambda x, y: jnp.sum(weight * x * y, axis=0)  # noqa: E731
    s_dt, s_tt = moment(d, t), moment(t, t)
    if model.texture_degree == 1:
        colour = jnp.where(s_tt > 0, -s_dt / jnp.where(s_tt > 0, s_tt, 1), 0)
        return jnp.clip(colour, low, high), jnp.full_like(colour, jnp.inf)
    if high != 1.0:
        raise ValueError("a colour of degree 2 must have the unit range")
    # f(b) = c0 + c1 b + c2 b^2 + c3 b^3 + c4 b^4. f'' is a quadratic: its roots cut [0, 1]
    # into three intervals on each of which f' is monotone, so each holds at most one
    # minimum of f, where f' rises through 0 (found by bisection). With the ends of the
    # range where f' points outward, these are every local minimum of f on [0, 1].
    c1, c2 = 2 * s_dt, s_tt + 2 * moment(d, q)
    c3, c4 = 2 * moment(t, q), moment(q, q)
    slope = lambda b: c1 + b * (2 * c2 + b * (3 * c3 + b * 4 * c4))  # noqa: E731
    inflections = _quadratic_roots(12 * c4, 6 * c3, 2 * c2)
    cuts = jnp.sort(jnp.stack([jnp.zeros_like(c1), *inflections, jnp.ones_like(c1)]), axis=0)
    candidates, minima = [jnp.zeros_like(c1), jnp.ones_like(c1)], [slope(0.0) > 0,
                                                                    slope(1.0) < 0]
    for lower, upper in zip(cuts[:-1], cuts[1:]):
        rises = (slope(lower) < 0) & (slope(upper) >= 0)

        def halve(bracket, _):
            lo, hi = bracket
            mid = (lo + hi) / 2
            up = slope(mid) >= 0
            return (jnp.where(up, lo, mid), jnp.where(up, mid, hi)), None

        lo, hi = jax.lax.scan(halve, (lower, upper), None, length=BISECTIONS)[0]
        candidates.append((lo + hi) / 2)
        minima.append(rises)
    candidates, minima = jnp.stack(candidates), jnp.stack(minima)
    # f at each, summed anew from the residuals (the moments lose digits to cancellation)
    values = jax.vmap(lambda b: jnp.sum(weight * (d + b * (t + b * q)) ** 2, axis=0))(
        candidates)
    values = jnp.where(minima, values, jnp.inf)
    order = jnp.argsort(values, axis=0)
    best = jnp.take_along_axis(values, order[:1], 0)[0]
    rival = jnp.take_along_axis(values, order[1:2], 0)[0] - best
    colour = jnp.take_along_axis(candidates, order[:1], 0)[0]
    colour = jnp.where(jnp.isfinite(best), colour, 0)  # f constant: nothing tells b
    # A gap within rounding is an exact tie (two colours whose predictions agree to
    # eps^(3/4) of the values: eps^(3/2) of their energy), as where one light alone reaches
    # a pixel.
    floor = jnp.finfo(a.dtype).eps ** 1.5 * jnp.sum(weight * observed**2, axis=0)
    rival = jnp.where(rival <= floor, 0, rival)
    return colour, jnp.where(jnp.isfinite(rival), rival, jnp.inf)


def _quadratic_roots(a, b, c):
    """The two roots of `a x^2 + b x + c` (each clipped to [0, 1]; 0 where there is none),
    a linear or constant one included."""
    disc = b * b - 4 * a * c
    real = disc >= 0
    root = jnp.sqrt(jnp.where(real, disc, 0))
    # the stable pair: q = -(b + sign(b) root) / 2, roots q / a and c / q
    half = -(b + jnp.where(b >= 0, root, -root)) / 2
    first = jnp.where(a != 0, half / jnp.where(a != 0, a, 1), jnp.where(
        b != 0, -c / jnp.where(b != 0, b, 1), 0))
    second = jnp.where(half != 0, c / jnp.where(half != 0, half, 1), first)
    first, second = (jnp.clip(jnp.where(real, r, 0), 0, 1) for r in (first, second))
    return first, second


class _AtColour(eqx.Module):
    """The pieces of the eliminated problem on a block of pixels (see the module
    docstring), with `cross[n, p, c] = sum_i w (dy/db) J_n` and `den = sum_i w (dy/db)^2`
    (0 where the colour sits at a bound of its range)."""

    colour: jax.Array  # pixels, 3
    jac: jax.Array  # free, images, pixels, 3
    residual: jax.Array  # images, pixels, 3
    cross: jax.Array  # free, pixels, 3
    den: jax.Array  # pixels, 3
    lit: jax.Array  # pixels, 3: sum_i w (dy/db)^2, bound or not
    rival: jax.Array  # pixels, 3: what the other local minimum leaves more (`best_colour`)


def _at_colour(model, phi, free, terms, observed, weight, lights_on) -> _AtColour:
    a, t, q = _coefficients(model, phi, terms, lights_on)
    colour, rival = best_colour(model, a, t, q, observed, weight)
    low, high = _range(model)
    along = t + 2 * colour * q  # dy/db
    residual = a + colour * (t + colour * q) - observed

    def shade(v):
        return model.shade(_with_colour(model, v, colour, lights_on.shape[1]), terms,
                           lights_on)

    seeds = jnp.eye(phi.size, dtype=phi.dtype)[np.flatnonzero(free)]
    _, linear = jax.linearize(shade, phi)
    jac = jax.vmap(linear)(seeds)
    cross = jnp.einsum("ipc,nipc->npc", weight * along, jac)
    den = jnp.sum(weight * along**2, axis=0)
    inside = (colour > low) & (colour < high) & (den > 0)
    return _AtColour(colour, jac, residual, cross, jnp.where(inside, den, 0), den, rival)


def _inverse(den):
    return jnp.where(den > 0, 1 / jnp.where(den > 0, den, 1), 0)


class TexturedNormalEquations(eqx.Module):
    """`(J^T J, J^T r, |r|^2)` of the eliminated problem over the physical parameters (rows
    and columns of fixed entries 0), summed over blocks of pixels."""

    model: eqx.Module

    def __call__(self, phi, data: ModelData):
        free = np.asarray(data.free)
        where = np.flatnonzero(free)

        def block(terms, observed, weight):
            piece = _at_colour(self.model, phi, free, terms, observed, weight,
                               data.lights_on)
            weighted = weight * piece.jac
            gram = (jnp.einsum("nipc,mipc->nm", weighted, piece.jac)
                    - jnp.einsum("npc,mpc->nm", piece.cross * _inverse(piece.den),
                                 piece.cross))
            return (gram, jnp.einsum("nipc,ipc->n", weighted, piece.residual),
                    jnp.sum(weight * piece.residual**2))

        gram, grad, ssr = sum_blocks(block, data.observed.shape[1], (data.terms, 0),
                                     (data.observed, 1), (data.weight, 1))
        size = phi.size
        jtj = jnp.zeros((size, size), phi.dtype).at[np.ix_(where, where)].set(gram)
        return jtj, jnp.zeros(size, phi.dtype).at[where].set(grad), ssr


@eqx.filter_jit
def solve(model, data: ModelData, start_data: ModelData, solver, loose_solver,
          max_steps: int):
    """The untextured fit on the start subsample (`start_data`, the texture field free),
    the textured fit there (to the looser tolerances of `loose_solver`: it only has to
    reach the basin), then on every pixel of `data`: `(Solved, the textured data)`, the
    start in `Solved` the untextured fit's."""
    first = untextured(model, start_data, start_data, loose_solver, loose_solver,
                       max_steps).phi
    normal_fn = TexturedNormalEquations(model)
    bounds = model.bounds(data.num_lights)
    phi0, _, _ = solve_from(first, textured(model, start_data), loose_solver,
                            max_steps=max_steps, normal_fn=normal_fn, bounds=bounds)
    full = textured(model, data)
    phi, result, steps, (jtj, _, ssr) = solve_normals(phi0, full, solver, max_steps=max_steps,
                                                      normal_fn=normal_fn, bounds=bounds)
    return Solved(first, phi, result, steps, jtj, ssr), full


@eqx.filter_jit
def at(model, phi, data: ModelData):
    """`(J^T J, |r|^2, albedo, den, d albedo / d phi, rival)` at `phi`, the last four pixels
    first: `(pixels, 3)`, `(pixels, 3)`, `(pixels, 3, params)` and `(pixels, 3)` (see
    `best_colour`), computed block by block (`map_blocks`): what is held at once is one
    block's Jacobian of the shading, as in the normal equations."""
    jtj, _, ssr = TexturedNormalEquations(model)(phi, data)
    free = np.asarray(data.free)
    where = np.flatnonzero(free)

    def block(terms, observed, weight):
        piece = _at_colour(model, phi, free, terms, observed, weight, data.lights_on)
        # From the colour's normal equation at an inside optimum: d b / d phi = -cross / den.
        jac = jnp.zeros((*piece.colour.shape, phi.size), phi.dtype).at[..., where].set(
            -jnp.moveaxis(piece.cross * _inverse(piece.den), 0, -1))
        return piece.colour, piece.lit, jac, piece.rival

    colour, lit, jac, rival = map_blocks(block, data.observed.shape[1], (data.terms, 0),
                                         (data.observed, 1), (data.weight, 1))
    return jtj, ssr, colour, lit, jac, rival
