"""Racing the starts: each start's iterates are those of its own uninterrupted solve, a start
that cannot reach the least loss of another is stopped, and the best one is not."""

import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx

from phongfit import _race as race

jax.config.update("jax_enable_x64", True)

LIMIT = 200
SOLVER = optx.LevenbergMarquardt(rtol=1e-6, atol=1e-8)


def _residual(y, floor):
    # Gauss-Newton shrinks y by about 0.8 a step (the residual y^5), so the loss
    # floor^2 + y^10 creeps down toward floor^2: with floor 0 it keeps falling fast relative
    # to itself, with floor 1 it soon all but stops.
    out = jnp.stack([y[0] ** 5, floor])
    return out, jnp.sum(out**2)


def _alone(y0, floor):
    solution = optx.least_squares(_residual, SOLVER, jnp.array([y0]), args=jnp.asarray(floor),
                                  has_aux=True, max_steps=LIMIT, throw=False)
    return np.asarray(solution.value), int(solution.stats["num_steps"])


def _race(y0s, floors):
    ys, steps = jax.jit(lambda y, f: race.race(_residual, SOLVER, y, f, limit=LIMIT))(
        jnp.asarray(y0s)[:, None], jnp.asarray(floors, float))
    return np.asarray(ys), np.asarray(steps)


def test_one_start_runs_as_its_own_solve():
    value, steps = _alone(1.0, 1.0)
    ys, raced = _race([1.0], [1.0])
    assert steps > 4 * race.WINDOW  # turns are taken
    assert raced[0] == steps
    np.testing.assert_array_equal(ys[0], value)


def test_a_start_that_cannot_reach_the_best_is_stopped_and_the_best_is_not():
    hopeful, hopeful_steps = _alone(1.0, 0.0)
    _, creeping_steps = _alone(1.0, 1.0)
    ys, steps = _race([1.0, 1.0], [1.0, 0.0])
    # The creeping start (loss over 1) is stopped after its second turn, the first in which
    # it has a pace; the other (loss toward 0) runs as it would alone, to its own end.
    assert steps[0] == 2 * race.WINDOW < creeping_steps
    assert steps[1] == hopeful_steps
    np.testing.assert_array_equal(ys[1], hopeful)


def test_the_least_loss_is_never_stopped():
    # Both creep; the one of the lower floor holds the least loss and runs to its limit,
    # wherever it sits among the starts; the other, 16 times above it, is stopped.
    value, alone = _alone(1.0, 1.0)
    for floors in ([1.0, 4.0], [4.0, 1.0]):
        ys, steps = _race([1.0, 1.0], floors)
        best = int(np.argmin(floors))
        assert steps[best] == alone and steps[1 - best] < alone
        np.testing.assert_array_equal(ys[best], value)


def test_a_start_near_the_best_is_not_stopped():
    # A loss within RATIO of the best may be a plateau the start leaves for the optimum (as
    # on experiment 10's GGX seed 330): 4 times the best, it runs on.
    _, alone = _alone(1.0, 2.0)
    _, steps = _race([1.0, 1.0], [1.0, 2.0])
    assert race.RATIO > 4 and steps[1] == alone
