"""`LookAheadLM`: optimistix's Levenberg-Marquardt that also stops where the Gauss-Newton
step from the point just accepted is within the tolerances (in y and in the residual's
change), which optimistix's own test only sees after evaluating that step."""

import jax.numpy as jnp
import lineax as lx
import numpy as np
import optimistix as optx
import pytest

from phongfit._lookahead import LookAheadLM

RTOL, ATOL = 1e-10, 1e-12
TIMES = np.linspace(0, 3, 40)
# The fourth parameter is one the data hardly see, and its optimum is 0, where its
# tolerance in y is atol alone: a step in it that the residual hardly notices must still be
# taken.
WEAK = 1e-3
OPTIMUM = np.array([2.0, 1.3, 0.5, 0.0])


def _model(y):
    return y[0] * jnp.exp(-y[1] * TIMES) + y[2] + WEAK * y[3] * TIMES**2


def _jacobian(y):
    return np.stack([np.exp(-y[1] * TIMES), -y[0] * TIMES * np.exp(-y[1] * TIMES),
                     np.ones_like(TIMES), WEAK * TIMES**2], axis=1)


def _observed():
    """Noise orthogonal to the model's tangent space at OPTIMUM, which is therefore the
    least-squares optimum exactly, at a residual that does not vanish (so that Gauss-Newton
    converges linearly and its last steps are small but not negligible)."""
    noise = 0.05 * np.random.default_rng(3).standard_normal(TIMES.size)
    jac = _jacobian(OPTIMUM)
    noise -= jac @ np.linalg.lstsq(jac, noise, rcond=None)[0]
    return np.asarray(_model(OPTIMUM)) + noise


OBSERVED = _observed()


def _residual(y, args):
    return _model(y) - OBSERVED


def _solve(solver, start):
    out = optx.least_squares(_residual, solver, jnp.asarray(start, float), max_steps=256,
                             throw=False)
    return np.asarray(out.value), int(out.stats["num_steps"])


def _at_optimum(y):
    """Within the tolerances of the optimum, in y and in the residual."""
    y_off = np.abs(y - OPTIMUM) / (ATOL + RTOL * np.abs(OPTIMUM))
    r = np.asarray(_residual(jnp.asarray(OPTIMUM), None))
    r_off = np.abs(np.asarray(_residual(jnp.asarray(y), None)) - r) / (ATOL + RTOL * np.abs(r))
    return np.max(y_off) < 1 and np.max(r_off) < 1


def _look_ahead():
    return LookAheadLM(RTOL, ATOL, linear_solver=lx.QR())


def _plain():
    return optx.LevenbergMarquardt(RTOL, ATOL, linear_solver=lx.QR())


def test_it_stops_sooner_than_optimistix_and_at_the_optimum():
    start = (1.0, 0.5, 0.0, 1.0)
    _, plain_steps = _solve(_plain(), start)
    ahead, ahead_steps = _solve(_look_ahead(), start)
    assert ahead_steps < plain_steps, (ahead_steps, plain_steps)  # 20 against 33
    assert _at_optimum(ahead), ahead - OPTIMUM


def test_at_the_optimum_it_takes_one_evaluation():
    ahead, steps = _solve(_look_ahead(), OPTIMUM)
    assert steps == 1 and _at_optimum(ahead)


@pytest.mark.parametrize("off", [(0, 0, 0, 1e-3), (0, 0, 0, 1e-8), (1e-10, 0, 0, 0)])
def test_it_never_stops_where_optimistix_would_go_on(off):
    """Starts off the optimum in the weak parameter only (by what a damped step would leave
    of it, and by what the residual hardly notices) or in a strong one by its tolerance in y
    but not in the residual. From these optimistix's own test stops (a few tolerances short
    of the optimum: its damped steps are small there) before the step the look-ahead looks
    at is within the tolerances, in y and in the residual: the two solves are the same."""
    plain, _ = _solve(_plain(), OPTIMUM + np.asarray(off))
    ahead, _ = _solve(_look_ahead(), OPTIMUM + np.asarray(off))
    np.testing.assert_array_equal(ahead, plain)


def test_the_look_ahead_step_is_damped_by_rounding_alone_at_any_scale():
    """Its damping follows the Jacobian's scale: the same relative share at any units."""
    from phongfit._lookahead import _undamped

    jac = jnp.asarray(_jacobian(OPTIMUM))
    for scale in (1e-6, 1.0, 1e6):
        np.testing.assert_allclose(_undamped(scale * jac), _undamped(jac) / scale**2,
                                   rtol=1e-12)
    assert 1 / _undamped(jac) < 1e-28 * np.sum(_jacobian(OPTIMUM) ** 2)
