"""Settling parameters at a bound of their range: where the fit ends with a unit-range one
within `NEAR_BOUND` of 0 or 1 (a dielectric's metallic = 0, a colour channel at 1), it is
fixed there and the rest solved again, which is kept where it fits at least as well. So is
one on a softplus map within `NEAR_BOUND**3` of its lower bound, where the map's slope holds
it however the data pull: a light's intensity in a channel that the start's linear solve
held at 0 (experiment 10's GGX seed 599: two blue intensities of 0.18 and 0.15 at 1e-12,
the blue base colour and ambient making up for them, 1.9e-4 of the data's RMS left).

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
from .._solve import Solved, holds, inside_unit, solve_normals
from ..models import ModelData, NormalEquations
from . import _stored
from ._identify import null_tolerance
from ._report import at_bound, bound_notes, bound_of, covariance

# The check's step is taken as far as lowers the sum of squares most, of 1, 1/2, ... 1/64 of
# it (one pass over every pixel each): a full step can land where the solve after it crawls
# back toward the bound. Strauss on experiment 16's 48 images of 512² (by hand): the full
# step of c.r and c.g from 1 to 0.54 and 0.04 started a solve of 170 steps, 1/64 of the
# step of every free entry one of 44.
HALVINGS = 6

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
    """`(start, back)`: from the polish at the bound `at_bound_phi` (the `hit` entries, a
    mask, fixed at their bound), the Gauss-Newton step of every free entry there, with the
    `hit` entries it does not take back inside their range (`back`, a mask) left at their
    bound: the start of the solve after it, as far along the step as `HALVINGS` says."""
    normal_fn = NormalEquations(model) if normal_fn is None else normal_fn
    free = np.flatnonzero(np.asarray(data.free))
    bounds = model.bounds(data.num_lights)
    unit = np.asarray(bounds.unit)
    jtj, jtr, _ = normal_fn(at_bound_phi, data)
    step = -jnp.linalg.lstsq(jtj[free][:, free], jtr[free])[0]
    full = jnp.zeros_like(at_bound_phi).at[free].set(step)
    back = hit & jnp.where(unit & (at_bound_phi > 0.5), full < 0, full > 0)
    lower = jnp.asarray(bounds.lower, at_bound_phi.dtype)

    def along(t):  # inside every range, a released entry at least just inside its bound;
        moved = at_bound_phi + t * full  # those held stay at it
        inside = jnp.where(back, jnp.clip(moved, NEAR_BOUND**3, 1 - NEAR_BOUND**3), moved)
        return jnp.where(~np.asarray(data.free) | (hit & ~back), at_bound_phi, jnp.where(
            unit, inside_unit(inside),
            jnp.maximum(moved, lower + jnp.where(back, NEAR_BOUND**3, 0))))

    fractions = 0.5 ** jnp.arange(HALVINGS + 1, dtype=at_bound_phi.dtype)
    losses = jax.lax.map(lambda t: normal_fn(along(t), data)[2], fractions)
    return along(fractions[jnp.argmin(losses)]), back


def settle_bounds(model, solved, data, optimiser, rtol, max_steps, normal_fn=None,
                  again=True):
    """Free parameters at a bound of their map (c = 1, metallic = 0, an intensity at 0) are
    fixed there and the rest solved again; that is kept if it fits as well, and said (module
    docstring). `(solved, data, gauge sentences, warnings)`. `normal_fn`: the solve's
    (default the model's).

    The check at the bound releases only the entries whose step goes back inside; the
    others stay held in the solve after it (an active set), and where its end has more to
    release, the solve after that frees them all. Of the ends (the fit's own among them),
    the one with the most entries held that fits within rounding of the best is kept. Where
    that is a free end with entries at a bound that were not (an entry undetermined at the
    fit's end, which the check leaves, can be determined where the release leads: experiment
    10's Phong seed 93, a green intensity at 0 with ra.g and rs.g), it is settled once more
    (`again`)."""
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
    fixed = jnp.asarray(np.where(hit, bound_of(model, phi, data.num_lights), phi),
                        data.known.dtype)
    # From the disk store, as the solve is: a warm process neither traces nor lowers them.
    # The solves are one program (`polish`'s traced mask), on the data with `hit` free,
    # where the solver can hold entries (`holds`); else the first fixes them in its data
    # and the one after it frees them all.
    on, mask = (data, jnp.asarray(hit)) if holds(optimiser) else (_fixing(data, hit, fixed),
                                                                  None)
    at = _stored.call(polish, (model, fixed, on, optimiser, max_steps, normal_fn, mask),
                      SOLVED)
    ends, held = [(solved, np.zeros_like(hit)), (at, hit)], hit
    for last in (not holds(optimiser), True):
        if not held.any():
            break
        start, back = _stored.call(inward, (model, at.phi, data, jnp.asarray(held),
                                            normal_fn), (fixed, jnp.zeros(hit.shape, bool)))
        back = np.asarray(back)
        if not back.any():
            break
        held = held & ~back if not last else np.zeros_like(hit)
        at = _stored.call(polish, (model, start, data, optimiser, max_steps, normal_fn,
                                   jnp.asarray(held)), SOLVED)
        ends.append((at, held))
    steps = int(solved.steps) + sum(int(end.steps) for end, _ in ends[1:])
    floor = rtol**2 * float(weighted_energy(data)[0])
    best = min(float(end.ssr) for end, _ in ends)
    fits = [(int(h.sum()), -float(end.ssr), k) for k, (end, h) in enumerate(ends)
            if float(end.ssr) <= best * (1 + 1e-6) + floor]
    end, held = ends[max(fits)[2]]
    if end is solved:
        return solved, data, (), []
    kept = Solved(solved.start, end.phi, end.result, steps, end.jtj, end.ssr)
    if not held.any():
        if again and (at_bound(model, np.asarray(end.phi, dtype=float), free,
                               data.num_lights) & ~hit).any():
            return settle_bounds(model, kept, data, optimiser, rtol, max_steps, normal_fn,
                                 again=False)
        return kept, data, (), []
    names = np.asarray(model.names(data.num_lights))[held]
    sentences = tuple(f"{n} = {v:g} (at the bound of its range, where the fit with it free "
                      "was heading)" for n, v in zip(names, np.asarray(fixed)[held]))
    known = jnp.where(jnp.asarray(held), fixed, end.phi)
    return kept, _fixing(data, held, known), sentences, bound_notes(
        model, np.asarray(fixed), held, data.num_lights)


def _fixing(data, held, known):
    """`data` with the `held` entries known, at `known`'s values."""
    return dataclasses.replace(data, known=known,
                               free=tuple(bool(f) for f in np.asarray(data.free) & ~held))
