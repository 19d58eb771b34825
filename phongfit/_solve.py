"""The least-squares solve, through optimistix, on the compressed residual.

The full residual has one entry per pixel, channel and image; the parameters are a handful.
Gauss-Newton-type solvers use the residual r and Jacobian J only through J^T J, J^T r and
|r|^2, all of which `normal_equations` gets in one pass. So optimistix is handed an
equivalent residual of length p + 1,

    r~ = [ L^-1 J^T r ,  sqrt(|r|^2 - |L^-1 J^T r|^2) ],   J~ = L^T,

with `J^T J = L L^T` (its Cholesky factor; where J^T J is near singular, from its
eigen-decomposition `V S V^T` instead, L = V S^(1/2), without the directions it cannot
resolve), for which J~^T J~ = J^T J, J~^T r~ = J^T r and |r~|^2 = |r|^2: every
Levenberg-Marquardt, Gauss-Newton or dogleg step, and every gradient a minimiser takes, is
the one it would take on the full residual, without ever forming the pixels x params Jacobian.
"""

from __future__ import annotations

import dataclasses
import functools

import equinox as eqx
import jax
import jax.numpy as jnp
import lineax as lx
import numpy as np
import optimistix as optx

from ._data import ModelData, tie_up
from ._errors import InputError
from ._linalg import cholesky, eigh, lower_solve
from ._lookahead import NEAR_BOUND, Heading, LookAheadLM
from ._params import H_INDEX
from ._start import start
from ._stats import normal_equations

SOLVERS = ("lm", "gauss-newton", "dogleg", "bfgs")


@dataclasses.dataclass(frozen=True)
class Bounds:
    """Where each parameter may go, and the smooth map from the solver's unconstrained
    coordinate onto it: (0, 1) through the logistic function where `unit`, else
    [lower, inf) through softplus. Hashable, so it can be a static argument."""

    lower: tuple[float, ...]
    unit: tuple[bool, ...]

    @classmethod
    def phong(cls, size: int) -> Bounds:
        """The Phong family's: coefficients and intensities >= 0, h >= 1."""
        lower = [0.0] * size
        lower[H_INDEX] = 1.0
        return cls(tuple(lower), (False,) * size)

    def arrays(self, free: np.ndarray):
        return np.asarray(self.lower)[free], np.asarray(self.unit)[free]


def _bounds(data, bounds: Bounds | None) -> Bounds:
    return Bounds.phong(len(data.free)) if bounds is None else bounds


def to_physical(theta, data: ModelData, bounds: Bounds | None = None):
    """The physical parameter vector from the free unconstrained one (default bounds: the
    Phong family's, softplus onto [0, inf) for coefficients and intensities, [1, inf) for
    h)."""
    free = np.asarray(data.free)
    lower, unit = _bounds(data, bounds).arrays(free)
    values = jnp.where(unit, jax.nn.sigmoid(theta),
                       jnp.asarray(lower, theta.dtype) + jax.nn.softplus(theta))
    return tie_up(data.known.at[np.flatnonzero(free)].set(values), data)


def _slope(theta, data, bounds: Bounds | None):
    """d phi / d theta on the free entries."""
    _, unit = _bounds(data, bounds).arrays(np.asarray(data.free))
    logistic = jax.nn.sigmoid(theta)
    return jnp.where(unit, logistic * (1 - logistic), logistic)


def inside_unit(value):
    """`value` clipped into the open unit range by the least margin its precision keeps
    below 1: 1e-12, or its epsilon where that is larger (float32, where 1 - 1e-12 rounds to
    1, whose logit is inf)."""
    margin = max(1e-12, float(jnp.finfo(value.dtype).eps))
    return jnp.clip(value, 1e-12, 1 - margin)


def to_unconstrained(phi, data: ModelData, bounds: Bounds | None = None):
    """The inverse of `to_physical` on the free entries; an entry at (or past) a bound of its
    map, which no finite coordinate reaches, from just inside it (`inside_unit`; 1e-12 above
    a softplus map's bound: a light's intensity that the projection's linear solve held at
    0, whose coordinate would be -inf; a float32 colour channel that the logistic map
    rounded to 1)."""
    free = np.asarray(data.free)
    lower, unit = _bounds(data, bounds).arrays(free)
    x = jnp.maximum(phi[free] - jnp.asarray(lower, phi.dtype), 1e-12)
    inside = inside_unit(phi[free])
    return jnp.where(unit, jnp.log(inside) - jnp.log1p(-inside),
                     x + jnp.log(-jnp.expm1(-x)))


def _compress(theta, data: ModelData, normal_fn, bounds, first=None):
    """`(r~, J~, J^T J, J^T r, |r|^2)` at `theta` (J^T J and J^T r over the physical
    parameters); where `theta` is `first`'s point, `first`'s (`First`)."""
    if first is not None:
        return jax.lax.cond(jnp.all(theta == first.theta),
                            lambda: (first.reduced, first.jac, first.jtj, first.jtr,
                                     first.ssr),
                            lambda: _compress(theta, data, normal_fn, bounds))
    return _compress_from(theta, normal_fn(to_physical(theta, data, bounds), data), data,
                          bounds)


def _compress_from(theta, normals, data: ModelData, bounds):
    """`(r~, J~, J^T J, J^T r, |r|^2)` at `theta` from the full residual's `normals`
    there, `(J^T J, J^T r, |r|^2)` over the physical parameters (and returned so)."""
    physical, gradient, ssr = normals
    free = np.flatnonzero(np.asarray(data.free))
    slope = _slope(theta, data, bounds)
    jtj = physical[free][:, free] * slope[:, None] * slope[None, :]
    jtr = gradient[free] * slope
    # Jacobi scaling D before the factorisation keeps directions that few pixels constrain
    # (a small highlight) above the cut-off, in float32 too.
    diag = jnp.diagonal(jtj)
    diag = jnp.maximum(diag, 1e-10 * jnp.max(diag))
    norm = jnp.sqrt(jnp.where(diag > 0, diag, 1))
    reduced, jac = _factor(jtj / norm[:, None] / norm[None, :], jtr, ssr, norm)
    rest = ssr - jnp.sum(reduced**2)
    positive = rest > 0
    rest = jnp.where(positive, jnp.sqrt(jnp.where(positive, rest, 1)), 0)
    return jnp.concatenate([reduced, rest[None]]), jac, physical, gradient, ssr


class First(eqx.Module):
    """The compressed residual's `(r~, J~)`, with the full residual's normal equations, at the
    point `theta` a solve starts from, made from the pass over the pixels that the solve's
    scaling reads (`solve_normals`), so that its first evaluation, at that point, is not a
    second pass."""

    theta: jax.Array
    reduced: jax.Array
    jac: jax.Array
    jtj: jax.Array
    jtr: jax.Array
    ssr: jax.Array


def _factor(scaled, jtr, ssr, norm):
    """`(r~ without its last entry, J~)` from `scaled = D^-1 J^T J D^-1 = C` (`norm` = D).

    Where C is well conditioned, its Cholesky factor C = L L^T gives J~ = L^T D and
    r~ = L^-1 D^-1 J^T r, at a fraction of an eigen-decomposition's cost with hundreds of
    parameters (experiment 23, GGX, 128 images, p = 389: a whole evaluation of the
    compressed residual in 4.36 ms against 8.48 ms, the fit in 29.11 s against 48.51 s).
    Where it is not, the eigen-decomposition cuts the directions the data cannot resolve
    (`_by_eigh`); in that fit 95.7% of the evaluations kept the Cholesky factor."""
    lower, reduced, live, well = _cholesky(scaled, jtr / norm, ssr)
    return jax.lax.cond(
        well, lambda: (reduced, jnp.where(live[:, None], lower.T, 0) * norm[None, :]),
        lambda: _by_eigh(scaled, jtr, ssr, norm))


def _cholesky(scaled, rhs, ssr):
    """`(L, L^-1 rhs, live, well)`: the Cholesky factor of the scaled J^T J without the
    parameters whose column is below the cut-off even after the Jacobi scaling (not `live`:
    a light's intensity that a start put at its bound, where the softplus is flat, as the
    eigen-decomposition would leave its direction out), and whether it holds: finite, every
    pivot above the cut-off, and |L^-1 rhs|^2 at most the residual's |r|^2."""
    cut = _cut(jnp.trace(scaled))  # at least eigh's, as the trace bounds the largest value
    live = jnp.diagonal(scaled) >= cut
    both = live[:, None] & live[None, :]
    lower = cholesky(jnp.where(both, scaled, jnp.eye(len(live), dtype=scaled.dtype)))
    reduced = jnp.where(live, lower_solve(lower, jnp.where(live, rhs, 0)), 0)
    pivot = jnp.where(live, jnp.diagonal(lower), 1)
    well = (jnp.all(jnp.isfinite(lower)) & jnp.all(jnp.isfinite(reduced))
            & (jnp.min(pivot) ** 2 >= cut) & (jnp.sum(reduced**2) <= ssr))
    return lower, reduced, live, well


def _cut(largest):
    """The least eigenvalue (or squared Cholesky pivot) of the scaled J^T J kept, for
    `largest` its largest (or a bound on it)."""
    return largest * 100 * jnp.finfo(largest.dtype).eps


def _by_eigh(scaled, jtr, ssr, norm):
    """`(r~, J~)` from `scaled = D^-1 J^T J D^-1 = V S V^T`: J~ = S^(1/2) V^T D and
    r~ = S^(-1/2) V^T D^-1 J^T r, without the directions of least S that rounding leaves
    unresolved."""
    values, vectors = eigh(scaled)
    keep = values > _cut(values[-1])
    root = jnp.sqrt(jnp.where(keep, values, 1))
    reduced = jnp.where(keep, (vectors.T @ (jtr / norm)) / root, 0)
    # |r~|^2 must equal |r|^2, which the solver uses to accept steps. In exact arithmetic
    # |reduced|^2 <= |r|^2; where rounding in a near-null direction breaks that, shrink it.
    explained = jnp.sum(reduced**2)
    over = explained > ssr
    reduced = reduced * jnp.where(over, jnp.sqrt(ssr / jnp.where(over, explained, 1)), 1)
    return reduced, jnp.where(keep, root, 0)[:, None] * vectors.T * norm[None, :]


def compressed_residual(theta, data: ModelData, normal_fn=normal_equations, bounds=None,
                        first: First | None = None):
    """The length p + 1 residual equivalent to the full one (see the module docstring);
    `normal_fn(phi, data)` gives the full residual's `(J^T J, J^T r, |r|^2)` over the
    physical parameters `phi = to_physical(theta, data, bounds)`. `first`: its value at one
    point, given (`First`)."""
    return _compressed(theta, data, normal_fn, bounds, first)[0]


@functools.partial(jax.custom_jvp, nondiff_argnums=(2, 3))
def _compressed(theta, data: ModelData, normal_fn, bounds, first):
    """`(r~, J^T J, J^T r, |r|^2)`: the compressed residual, differentiable in `theta`, with
    the full residual's normal equations over the physical parameters from the same pass
    (what a solve's last point reports, `solve_normals`)."""
    out, _, jtj, jtr, ssr = _compress(theta, data, normal_fn, bounds, first)
    return out, jtj, jtr, ssr


@_compressed.defjvp
def _compressed_jvp(normal_fn, bounds, primals, tangents):
    # Only the parameters are differentiated; the data's (and `first`'s) tangents are
    # ignored, and the normal equations are carried along, not differentiated.
    theta, data, first = primals
    theta_dot = tangents[0]
    out, jac, *normals = _compress(theta, data, normal_fn, bounds, first)
    return (out, *normals), (jnp.concatenate([jac @ theta_dot, jnp.zeros_like(theta_dot[:1])]),
                             *(jnp.zeros_like(n) for n in normals))


# `lm` keeps optimistix's trust region, which grows only after a step that achieves 0.99 of
# its predicted reduction. Toward a bound of the logistic map that holds the steps at ~0.035
# in theta, so a start heading for metallic = 0 crawls for hundreds of steps; growing at 3/4
# (Moré's value) cut GGX's refinement steps 3-8x, but the crawl also lets the other
# parameters turn a path back into the range, and without it experiment 10 lost optima:
# Strauss seeds 276 and 473 (m 0.14 and 0.08 fitted as 0) and GGX seed 481.
def make_solver(name: str, rtol: float, atol: float, *, polish: bool = False):
    """An optimistix solver by name: `lm` (Levenberg-Marquardt), `gauss-newton`, `dogleg`
    or `bfgs`. `polish`: for the solves whose every evaluation is a pass over every pixel
    (the fit there, and its polishes at and off a bound), where `lm` also stops one
    evaluation earlier (`LookAheadLM`) and where the only parameters left to move head past
    a bound of their range (its bound stop: `phongfit._lookahead`); the race's and the
    refinement's, on a subsample, are optimistix's own (the race adds the bound stop and the
    rounding stop to it, `bound_stopping`)."""
    if name == "lm":
        solver = LookAheadLM if polish else optx.LevenbergMarquardt
        return solver(rtol=rtol, atol=atol, linear_solver=lx.QR())
    if name == "gauss-newton":
        return optx.GaussNewton(rtol=rtol, atol=atol)
    if name == "dogleg":
        return optx.Dogleg(rtol=rtol, atol=atol)
    if name == "bfgs":
        return optx.BFGS(rtol=rtol, atol=atol)
    raise InputError(f"unknown solver {name!r}; choose one of {', '.join(SOLVERS)}",
                     field="solver")


def holds(solver) -> bool:
    """Whether `solver` can solve with entries held (`solve_from`'s `held`: their columns of
    the Jacobian 0). Levenberg-Marquardt's damping and BFGS's gradient leave them where they
    are; the QR solve of Gauss-Newton's and dogleg's steps is singular there (optimistix's
    result says so)."""
    return isinstance(solver, (optx.LevenbergMarquardt, optx.BFGS))


def default_tolerances(dtype) -> tuple[float, float]:
    if jnp.dtype(dtype) == jnp.float64:
        return 1e-10, 1e-12
    return 1e-5, 1e-6


class Solved(eqx.Module):
    """What the jitted solve returns; interpreted on the host by `fit`."""

    start: jax.Array
    phi: jax.Array
    result: optx.RESULTS
    steps: jax.Array
    jtj: jax.Array
    ssr: jax.Array


class Scaling(eqx.Module):
    """Solver coordinates `xi` and residual factor `residual`: `theta = origin + (xi - at) /
    column`, with `at = column * origin` the start, so that `theta` is the start's own
    `origin` at it exactly (`First`); the residual is relative to the norm of the data, and
    each column of its Jacobian has norm 100 at the start, so that optimistix's damping
    `lambda * I` acts like Marquardt's scale-invariant `lambda * diag(J^T J)`, and its
    tolerances are relative. The `held` entries stay at `origin` (their Jacobian columns are
    0, so that no step moves them)."""

    column: jax.Array
    residual: jax.Array
    origin: jax.Array
    at: jax.Array
    held: jax.Array

    def theta(self, xi):
        return jnp.where(self.held, self.origin, self.origin + (xi - self.at) / self.column)


def _scaling(theta0, data: ModelData, jtj, bounds, held=None) -> Scaling:
    """From `jtj`, the full residual's J^T J at `theta0` over the physical parameters; the
    free entries `held` (default none) kept where they are."""
    free = np.flatnonzero(np.asarray(data.free))
    norm2 = jnp.sum(data.weight * data.observed**2)
    residual = 1 / jnp.sqrt(jnp.where(norm2 > 0, norm2, 1))
    diag = jnp.diag(jtj)[free] * _slope(theta0, data, bounds) ** 2 * residual**2
    diag = jnp.maximum(diag, 1e-12 * jnp.max(diag) + jnp.finfo(diag.dtype).tiny)
    column = jnp.sqrt(diag) / 100
    held = jnp.zeros(theta0.shape, bool) if held is None else held[np.asarray(data.free)]
    return Scaling(column, residual, theta0, theta0 * column, held)


def _scaled_residual(xi, args):
    """The scaled compressed residual at `xi`, with the full residual's normal equations
    `(J^T J, J^T r, |r|^2)` there as its aux."""
    data, scaling, callback, normal_fn, bounds, first = args
    out, *normals = _compressed(scaling.theta(xi), data, normal_fn, bounds, first)
    out = scaling.residual * out
    if callback is not None:
        jax.debug.callback(callback, jnp.sum(out**2) / scaling.residual**2)
    return out, tuple(normals)


# A coordinate whose map is at its bound exactly: the logistic function and softplus of -1e3
# round to 0, and the logistic function of 1e3 to 1, in float32 as in float64 (their slopes
# there are 0, so that the direction drops out of the factorisation, `_cholesky`).
ON_BOUND = 1e3


def _on_bound(theta0, phi0, held, data: ModelData, bounds):
    """`theta0` with the `held` entries of `phi0` that lie on a bound of their map exactly
    at `ON_BOUND`'s coordinate for it, not `to_unconstrained`'s just inside it (1e-12 from
    it): a solve with a parameter held at its bound fits at it, as a fit of noise-free data
    must to its last digits (a noise-free GGX dielectric: RMSE 1e-16, against 1e-13 with
    metallic held at 1e-12)."""
    free = np.asarray(data.free)
    lower, unit = _bounds(data, bounds).arrays(free)
    value, held = phi0[free], held[free]
    low = held & (value == jnp.asarray(lower, value.dtype))
    high = held & jnp.asarray(unit) & (value == 1)
    return jnp.where(low, -ON_BOUND, jnp.where(high, ON_BOUND, theta0))


def solve_from(phi0, data: ModelData, solver, *, max_steps: int, callback=None,
               normal_fn=normal_equations, bounds: Bounds | None = None, held=None,
               zone=NEAR_BOUND):
    """Solve from the physical start `phi0`: `(phi, result, steps)`. `normal_fn` and
    `bounds` default to the Phong family's. `held`: a traced mask over the flat vector of
    free entries kept at their start (a parameter fixed where the solve runs, which the
    static `data.free` cannot say; with a solver that `holds`). `zone`: how near a bound a
    bound stop looks (may be traced; `phongfit._lookahead.Heading`)."""
    return solve_normals(phi0, data, solver, max_steps=max_steps, callback=callback,
                         normal_fn=normal_fn, bounds=bounds, held=held, zone=zone)[:3]


def solve_normals(phi0, data: ModelData, solver, *, max_steps: int, callback=None,
                  normal_fn=normal_equations, bounds: Bounds | None = None, held=None,
                  zone=NEAR_BOUND):
    """`solve_from`'s `(phi, result, steps)` and the full residual's normal equations
    `(J^T J, J^T r, |r|^2)` at `phi`. Each point the solver evaluates costs one pass over
    the pixels, and no other does: the pass at the start serves both the solver's scaling
    and its first evaluation (`First`), and the normal equations are those of the last
    point accepted, which the solver keeps (its state's aux), not a pass after it."""
    theta0 = to_unconstrained(phi0, data, bounds)
    if held is not None:
        theta0 = _on_bound(theta0, phi0, held, data, bounds)
    normals = normal_fn(to_physical(theta0, data, bounds), data)
    scaling = _scaling(theta0, data, normals[0], bounds, held)
    first = First(theta0, *_compress_from(theta0, normals, data, bounds))
    unit = jnp.asarray(_bounds(data, bounds).arrays(np.asarray(data.free))[1])
    solution = optx.least_squares(_scaled_residual, solver, scaling.at,
                                  args=(data, scaling, callback, normal_fn, bounds, first),
                                  options=dict(heading=Heading(unit, scaling, zone)),
                                  has_aux=True, max_steps=max_steps, throw=False)
    phi = to_physical(scaling.theta(solution.value), data, bounds)
    steps = solution.stats["num_steps"]
    # before a first step the solver's aux is its zeros; phi is then the start, `first`'s
    normals = jax.tree_util.tree_map(lambda at, start: jnp.where(steps > 0, at, start),
                                     solution.state.aux, (first.jtj, first.jtr, first.ssr))
    return phi, solution.result, steps, normals


@eqx.filter_jit
def solve(data: ModelData, start_data: ModelData, solver, *, max_steps: int,
          callback=None) -> Solved:
    """Start from the data (`start_data`: the pixels the start searches h on), solve on
    `data`, and return the normal equations at the solution.

    `callback(ssr)`, if given, is called from inside the solve at each evaluation.
    """
    phi0 = start(start_data)
    phi, result, steps, (jtj, _, ssr) = solve_normals(phi0, data, solver,
                                                      max_steps=max_steps, callback=callback)
    return Solved(phi0, phi, result, steps, jtj, ssr)
