"""Refining several starts without paying for the ones that cannot win.

A model with several starts (Strauss, GGX) refines each on the subsample and keeps the one of
least residual. Most of that time went to starts in a poor basin: on 8 GGX images, 3 of 8
starts reached the optimum in 8-97 steps while the others crawled 257-540 steps to two poor
local optima. So the starts take turns of `WINDOW` steps each, every one keeping its own
solver state from turn to turn (its iterates are those of one uninterrupted solve). After
each turn, a start is stopped whose loss is more than `RATIO` times the least loss another
start has reached and, falling at its pace of that turn, could not come under it by its step
limit even at `MARGIN` times that pace. A start is never stopped after its first turn, nor
while it is the best.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import optimistix as optx

from ._data import ModelData
from ._solve import _scaling, _with_loss, solve_from, to_physical, to_unconstrained

WINDOW = 16
MARGIN = 4.0
# A start's loss can sit still for hundreds of steps and then fall to the optimum: on one of
# experiment 10's GGX problems (seed 330) the winning start sat at 0.664 for 176 steps while
# another had converged at 0.117, so no pace foretells it. Only a start more than RATIO times
# above another's loss is stopped, as one in a poor basin, not on a plateau near the best.
RATIO = 10.0


def refine_starts(starts, data: ModelData, solver, *, max_steps: int, normal_fn, bounds):
    """The refined `starts` `(S, p)` (physical vectors) on `data`, each by `solver` with
    `max_steps` steps at most; raced (see the module docstring) where the solver is of
    the Gauss-Newton type, else one after another to their ends."""
    if not isinstance(solver, optx.AbstractGaussNewton):
        return jax.lax.map(lambda s: solve_from(s, data, solver, max_steps=max_steps,
                                                normal_fn=normal_fn, bounds=bounds)[0],
                           starts)
    thetas = jax.vmap(lambda s: to_unconstrained(s, data, bounds))(starts)
    scalings = jax.lax.map(lambda t: _scaling(t, data, normal_fn, bounds), thetas)

    def fn(xi, scaling):
        return _with_loss(xi, (data, scaling, None, normal_fn, bounds))

    xis, _ = race(fn, solver, thetas * scalings.column, scalings, limit=max_steps)
    return jax.vmap(lambda xi, s: to_physical(xi / s.column, data, bounds))(xis, scalings)


def _take(tree, index):
    return jax.tree_util.tree_map(lambda x: x[index], tree)


def _put(tree, index, values):
    return jax.tree_util.tree_map(lambda x, v: x.at[index].set(v), tree, values)


def race(fn, solver: optx.AbstractGaussNewton, y0s, per_start, *, limit: int):
    """`(ys, steps)`: the rows of `y0s` `(S, n)` refined by `solver` on `fn(y, per_start[s])`,
    which returns `(residual, loss)` (the loss its sum of squares), in turns of `WINDOW`
    steps, each start stopped at its own termination, at `limit` steps, or where it cannot
    win; and the steps each took."""
    count = y0s.shape[0]
    options, tags = {}, frozenset()
    f_struct, aux_struct = jax.eval_shape(fn, y0s[0], _take(per_start, 0))

    states, static = eqx.partition(eqx.filter_vmap(
        lambda y, a: solver.init(fn, y, a, options, f_struct, aux_struct, tags))(
            y0s, per_start), eqx.is_array)
    inf = jnp.full(count, jnp.inf, aux_struct.dtype)

    def one_turn(carry):
        ys, states, steps, loss, active, last = carry
        # The next start still running after the last one, in turn.
        order = (last + 1 + index) % count
        s = order[jnp.argmax(active[order])]
        y, state, taken, now, done = _turn(fn, solver, static, ys[s], _take(states, s),
                                           _take(per_start, s), steps[s], loss[s], limit)
        turn = jnp.maximum(taken - steps[s], 1).astype(now.dtype)
        pace = jnp.maximum(loss[s] - now, 0) / turn
        others = jnp.min(jnp.where(index == s, jnp.inf, loss))
        hopeless = ((now > RATIO * others)
                    & (now - MARGIN * pace * (limit - taken).astype(now.dtype) > others))
        active = active.at[s].set(~(done | hopeless | (taken >= limit)))
        return (ys.at[s].set(y), _put(states, s, state), steps.at[s].set(taken),
                loss.at[s].set(now), active, s)

    index = jnp.arange(count)
    carry = (y0s, states, jnp.zeros_like(index), inf, jnp.ones(count, bool), index[-1])
    ys, _, steps, *_ = jax.lax.while_loop(lambda c: jnp.any(c[4]), one_turn, carry)
    return ys, steps


def _turn(fn, solver, static, y, state, args, steps, loss, limit: int):
    """Up to `WINDOW` steps of one start from its solver state: `(y, state, steps, loss,
    done)`, the loss that of an accepted point (at most one step back)."""
    options, tags = {}, frozenset()

    def running(carry):
        _, _, taken, _, done = carry
        return ~done & (taken < jnp.minimum(steps + WINDOW, limit))

    def step(carry):
        y, state, taken, _, _ = carry
        full = eqx.combine(static, state)
        y, full, loss = solver.step(fn, y, args, options, full, tags)
        done, result = solver.terminate(fn, y, args, options, full, tags)
        finite = jnp.all(jnp.isfinite(y)) & jnp.isfinite(loss)
        done = done | (result != optx.RESULTS.successful) | ~finite
        return (y, eqx.partition(full, eqx.is_array)[0], taken + 1,
                jnp.where(finite, loss, jnp.inf), done)

    y, state, taken, loss, done = jax.lax.while_loop(
        running, step, (y, state, steps, loss, jnp.array(False)))
    return y, state, taken, loss, done
