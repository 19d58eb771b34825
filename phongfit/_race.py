"""Refining several starts without paying for the ones that cannot win.

A model with several starts (Strauss, GGX) refines each on the subsample and keeps the one of
least residual. Most of that time goes to starts in a poor basin: on 8 GGX images, 3 of 8
starts reached the optimum in 8-97 steps while the others crawled 257-540 steps to two poor
local optima. `refine` takes the starts one after another, in order of their residual at the
start, and carries the least residual reached so far. A start whose residual, falling at its
pace over the last `WINDOW` steps, could not come within it by the step limit even at
`MARGIN` times that pace, is stopped there (`Racing`, a wrapper of the least-squares solver
that adds that test to its own termination). A start is never stopped before it has taken
`WINDOW` steps, and the first start always runs to its own end.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
import optimistix as optx

WINDOW = 16
MARGIN = 4.0


class _RacingState(eqx.Module):
    inner: Any
    steps: jax.Array
    mark: jax.Array
    stop: jax.Array


class Racing(optx.AbstractLeastSquaresSolver):
    """A Gauss-Newton-type solver that also stops where its loss cannot, at its recent pace,
    come within `options["best"]` by `limit` steps. The residual function must return its
    loss (`sum(residual**2)`) as its aux."""

    inner: optx.AbstractGaussNewton
    limit: int = eqx.field(static=True)

    @property
    def rtol(self) -> float:
        return self.inner.rtol

    @property
    def atol(self) -> float:
        return self.inner.atol

    @property
    def norm(self) -> Callable:
        return self.inner.norm

    def init(self, fn, y, args, options, f_struct, aux_struct, tags):
        inner = self.inner.init(fn, y, args, options, f_struct, aux_struct, tags)
        dtype = jax.tree_util.tree_leaves(f_struct)[0].dtype
        return _RacingState(inner, jnp.array(0), jnp.array(jnp.inf, dtype), jnp.array(False))

    def step(self, fn, y, args, options, state: _RacingState, tags):
        y, inner, loss = self.inner.step(fn, y, args, options, state.inner, tags)
        steps = state.steps + 1
        at_mark = steps % WINDOW == 0
        # The loss of a Gauss-Newton-type step's aux is that of an accepted point at most one
        # step back; its fall over the window bounds the pace.
        pace = jnp.maximum(state.mark - loss, 0) / WINDOW
        reach = loss - MARGIN * pace * (self.limit - steps)
        stop = at_mark & (reach > options["best"])
        return y, _RacingState(inner, steps, jnp.where(at_mark, loss, state.mark), stop), loss

    def terminate(self, fn, y, args, options, state: _RacingState, tags):
        done, result = self.inner.terminate(fn, y, args, options, state.inner, tags)
        return done | state.stop, result

    def postprocess(self, fn, y, aux, args, options, state: _RacingState, tags, result):
        return self.inner.postprocess(fn, y, aux, args, options, state.inner, tags, result)


def refine(starts, loss_fn, solve_fn):
    """`(phi, loss)` of the best start: `starts` `(S, p)` refined one after another by
    `solve_fn(start, best)` (best: the least loss so far, `inf` before the first), in order of
    `loss_fn(start)`; `solve_fn` returns the refined vector, and `loss_fn` gives the loss the
    starts are ranked on."""
    initial = jax.lax.map(loss_fn, starts)
    order = jnp.argsort(jnp.where(jnp.isfinite(initial), initial, jnp.inf))

    def one(carry, index):
        best, best_phi = carry
        phi = solve_fn(starts[index], best)
        loss = loss_fn(phi)
        better = jnp.isfinite(loss) & (loss < best)
        return (jnp.where(better, loss, best), jnp.where(better, phi, best_phi)), None

    first = jnp.array(jnp.inf, initial.dtype)
    (best, phi), _ = jax.lax.scan(one, (first, starts[order[0]]), order)
    return phi, best
