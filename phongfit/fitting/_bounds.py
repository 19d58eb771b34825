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
import jax.numpy as jnp
import numpy as np
import optimistix as optx

from .._data import weighted_energy
from .._lookahead import NEAR_BOUND
from .._solve import Solved, holds, inside_unit, solve_normals
from ..models import ModelData, NormalEquations
from . import _stored
from ._identify import null_tolerance
from ._report import at_bound, bound_notes, covariance

# The structure of what a solve returns, for a solve read from the disk store.
SOLVED = Solved(*[np.zeros(())] * 2, optx.RESULTS.successful, *[np.zeros(())] * 3)


@eqx.filter_jit
def polish(model, phi0, data: ModelData, solver, max_steps: int, normal_fn=None,
           held=None) -> Solved:
    """The solve from `phi0` on `data`, with the model's bounds; the entries `held` (a mask
    over the flat vector, default none) stay at `phi0`. The mask is traced, so that the solve
    with the entries at a bound held and the free solve after it (`held` all False) are one
    compiled program, whichever entries are at a bound."""
    normal_fn = NormalEquations(model) if normal_fn is None else normal_fn
    phi, result, steps, (jtj, _, ssr) = solve_normals(phi0, data, solver, max_steps=max_steps,
                                                      normal_fn=normal_fn,
                                                      bounds=model.bounds(data.num_lights),
                                                      held=held)
    return Solved(phi0, phi, result, steps, jtj, ssr)


@eqx.filter_jit
def inward(model, at_bound_phi, data: ModelData, hit, normal_fn=None):
    """`(start, any)`: from the polish at the bound `at_bound_phi` (the `hit` entries, a
    mask, fixed at their bound), the Gauss-Newton step of every free entry there, taken
    where it takes some `hit` entries back inside their range (`any`; the start of the free
    solve after it), else `at_bound_phi`."""
    normal_fn = NormalEquations(model) if normal_fn is None else normal_fn
    free = np.flatnonzero(np.asarray(data.free))
    jtj, jtr, _ = normal_fn(at_bound_phi, data)
    step = -jnp.linalg.lstsq(jtj[free][:, free], jtr[free])[0]
    full = jnp.zeros_like(at_bound_phi).at[free].set(step)
    back = hit & jnp.where(at_bound_phi < 0.5, full > 0, full < 0)
    moved = inside_unit(jnp.clip(at_bound_phi + full, NEAR_BOUND**3, 1 - NEAR_BOUND**3))
    return jnp.where(back, moved, at_bound_phi), jnp.any(back)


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
    # Both solves are one program (`polish`'s traced mask), on the data with `hit` free,
    # where the solver can hold entries (`holds`); else the first fixes them in its data.
    on, held = (data, jnp.asarray(hit)) if holds(optimiser) else (bounded, None)
    polished = _stored.call(polish, (model, fixed, on, optimiser, max_steps, normal_fn, held),
                            SOLVED)
    start, back_inside = _stored.call(inward, (model, polished.phi, data, jnp.asarray(hit),
                                               normal_fn), (fixed, jnp.zeros((), bool)))
    if bool(back_inside):
        back = _stored.call(polish, (model, start, data, optimiser, max_steps, normal_fn,
                                     jnp.zeros(hit.shape, bool)), SOLVED)
    else:  # no solve: |r|^2 infinite
        back = Solved(start, start, optx.RESULTS.successful, 0, None, np.inf)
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
