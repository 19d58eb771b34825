"""Racing the starts: a start that cannot reach the best loss so far is stopped, one that can is
not, and `refine` keeps the best of them."""

import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx
import pytest

from phongfit import _race as race

jax.config.update("jax_enable_x64", True)

LIMIT = 200


def _residual(y, args):
    # Gauss-Newton shrinks y by about 0.8 a step (the residual y^5), so the loss 1 + y^10
    # creeps down toward 1 and the solve runs to its step limit: a start that ends above any
    # best under 1.
    out = jnp.stack([y[0] ** 5, jnp.ones_like(y[0])])
    return out, jnp.sum(out**2)


def _solve(best):
    solver = optx.LevenbergMarquardt(rtol=1e-6, atol=1e-8)
    if best is not None:
        solver = race.Racing(solver, LIMIT)
    options = None if best is None else {"best": jnp.asarray(best)}
    solution = optx.least_squares(_residual, solver, jnp.array([1.0]), options=options,
                                  has_aux=True, max_steps=LIMIT, throw=False)
    return solution.value, int(solution.stats["num_steps"])


def test_racing_with_no_best_is_the_solver():
    value, steps = _solve(None)
    raced, raced_steps = _solve(np.inf)
    assert steps > 3 * race.WINDOW
    assert raced_steps == steps
    np.testing.assert_array_equal(raced, value)


def test_racing_stops_a_start_that_cannot_reach_the_best():
    _, steps = _solve(None)
    _, stopped = _solve(0.5)  # under the least loss, 1
    assert stopped % race.WINDOW == 0 and stopped <= 2 * race.WINDOW < steps


def test_racing_lets_a_start_that_can_reach_the_best_run():
    value, steps = _solve(None)
    raced, raced_steps = _solve(1.0 + 1e-3)  # above the least loss
    assert raced_steps == steps
    np.testing.assert_array_equal(raced, value)


@pytest.mark.parametrize("order", [(0, 1, 2), (2, 0, 1), (1, 2, 0)])
def test_refine_keeps_the_best_and_races_against_the_best_so_far(order):
    # Each start's own refinement ends at its own loss (solve_fn halves the vector), so the
    # best is the start of least loss, wherever it sits among them.
    starts = jnp.array([[3.0], [1.0], [2.0]])[jnp.array(order)]
    seen = []

    def solve_fn(start, best):
        jax.debug.callback(lambda b: seen.append(float(b)), best)
        return start / 2

    phi, best = jax.jit(lambda s: race.refine(s, lambda p: jnp.sum(p**2), solve_fn))(starts)
    jax.effects_barrier()
    np.testing.assert_allclose(phi, [0.5])
    assert float(best) == 0.25
    # In order of the loss at the start: the first runs against nothing, each later one
    # against the best refined loss so far.
    assert seen == [np.inf, 0.25, 0.25]
