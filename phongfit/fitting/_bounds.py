"""Settling unit-range parameters at a bound of their range: where the fit ends with one
within `NEAR_BOUND` of 0 or 1 (a dielectric's metallic = 0, a colour channel at 1), it is
fixed there and the rest solved again, which is kept where it fits at least as well.

The fit's solve stops near such a bound, or crawls toward it with solvers other than `lm`
(`phongfit._lookahead`, the bound stop), so its point is not itself the answer: the polish at
the bound is. Whether the bound is the optimum is then judged there, from one pass over every
pixel with the fixed parameters free again (the Karush-Kuhn-Tucker condition of the bound):
where the Gauss-Newton step of every free parameter takes some of them back inside their
range, the optimum is inside it (a true metallic of 1e-5, or 0.99 where the solve stalled at
0.9995), and the free solve goes on from that step, whose end is kept if it fits better."""

from __future__ import annotations

import dataclasses

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx

from .._data import weighted_energy
from .._lookahead import NEAR_BOUND
from .._solve import Solved, inside_unit, solve_normals
from ..models import ModelData, NormalEquations
from . import _stored
from ._identify import null_tolerance
from ._report import at_bound, bound_notes, covariance

# The structure of what a solve returns, for a solve read from the disk store.
SOLVED = Solved(*[np.zeros(())] * 2, optx.RESULTS.successful, *[np.zeros(())] * 3)

# The most steps of the free solve from the bound back inside the range: from the Gauss-Newton
# step there, near its optimum, it converges in a few.
ONWARD_STEPS = 64


@eqx.filter_jit
def polish(model, phi0, data: ModelData, solver, max_steps: int, normal_fn=None) -> Solved:
    """The solve from `phi0` on `data`, with the model's bounds."""
    normal_fn = NormalEquations(model) if normal_fn is None else normal_fn
    phi, result, steps, (jtj, ssr) = solve_normals(phi0, data, solver, max_steps=max_steps,
                                                   normal_fn=normal_fn,
                                                   bounds=model.bounds(data.num_lights))
    return Solved(phi0, phi, result, steps, jtj, ssr)


@eqx.filter_jit
def onward(model, at_bound_phi, data: ModelData, hit: tuple[bool, ...], solver,
           max_steps: int, normal_fn=None) -> Solved:
    """From the polish at the bound `at_bound_phi` (the `hit` entries fixed at their bound),
    the free solve on `data` from the Gauss-Newton step of every free entry there, where it
    takes some `hit` entries back inside their range; else no solve (|r|^2 infinite)."""
    normal_fn = NormalEquations(model) if normal_fn is None else normal_fn
    free = np.flatnonzero(np.asarray(data.free))
    jtj, jtr, _ = normal_fn(at_bound_phi, data)
    step = -jnp.linalg.lstsq(jtj[free][:, free], jtr[free])[0]
    full = jnp.zeros_like(at_bound_phi).at[free].set(step)
    hit = np.asarray(hit)
    at_zero = at_bound_phi < 0.5
    inward = jnp.asarray(hit) & jnp.where(at_zero, full > 0, full < 0)
    moved = inside_unit(jnp.clip(at_bound_phi + full, NEAR_BOUND**3, 1 - NEAR_BOUND**3))
    start = jnp.where(inward, moved, at_bound_phi)

    def solve():
        return polish(model, start, data, solver, max_steps, normal_fn)

    def none():
        inf = jnp.asarray(jnp.inf, jtj.dtype)
        return Solved(start, start, optx.RESULTS.successful, jnp.asarray(0),
                      jnp.zeros_like(jtj), inf)

    return jax.lax.cond(jnp.any(inward), solve, none)


def settle_bounds(model, solved, data, optimiser, rtol, max_steps, normal_fn=None):
    """Free unit-range parameters at a bound of their map (c = 1, metallic = 0) are fixed
    there and the rest solved again; that is kept if it fits as well, and said (module
    docstring). `(solved, data, gauge sentences, warnings)`. `normal_fn`: the solve's
    (default the model's)."""
    phi, jtj = np.asarray(solved.phi, dtype=float), np.asarray(solved.jtj, dtype=float)
    free = np.asarray(data.free)
    if not (np.all(np.isfinite(phi)) and np.all(np.isfinite(jtj))):
        return solved, data, (), []
    hit = at_bound(model, phi, free, data.num_lights)
    if hit.any():  # a parameter the data leaves undetermined is reported so, not fixed
        variance = np.full(free.size, np.inf)
        variance[free] = np.diag(covariance(jtj, 1.0, free.sum() + 1, phi, free,
                                            null_tolerance(data.observed.dtype))[0])
        hit &= np.isfinite(variance)
    if not hit.any():
        return solved, data, (), []
    fixed = jnp.asarray(np.where(hit, np.round(phi), phi), data.known.dtype)
    bounded = dataclasses.replace(data, known=fixed, free=tuple(bool(f) for f in free & ~hit))
    # From the disk store, as the solve is: a warm process neither traces nor lowers them.
    polished = _stored.call(polish, (model, fixed, bounded, optimiser, max_steps, normal_fn),
                            SOLVED)
    back = _stored.call(onward, (model, polished.phi, data, tuple(bool(h) for h in hit),
                                 optimiser, min(max_steps, ONWARD_STEPS), normal_fn), SOLVED)
    floor = rtol**2 * float(weighted_energy(data)[0])
    best_free = min(float(solved.ssr), float(back.ssr))
    if not float(polished.ssr) <= best_free * (1 + 1e-6) + floor:
        if float(back.ssr) < float(solved.ssr):
            solved = Solved(solved.start, back.phi, back.result,
                            solved.steps + polished.steps + back.steps, back.jtj, back.ssr)
        return solved, data, (), []
    names = np.asarray(model.names(data.num_lights))[hit]
    sentences = tuple(f"{n} = {v:g} (at the bound of its range, where the fit with it free "
                      "was heading)" for n, v in zip(names, np.round(phi[hit])))
    polished = Solved(solved.start, polished.phi, polished.result,
                      solved.steps + polished.steps, polished.jtj, polished.ssr)
    return polished, bounded, sentences, bound_notes(model, np.round(phi), hit,
                                                     data.num_lights)
