"""`LookAheadLM`: optimistix's Levenberg-Marquardt that also stops where the Gauss-Newton
step from the point just accepted is within the tolerances (in y and in the residual's
change), which optimistix's own test only sees after evaluating that step."""

import jax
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


def test_it_solves_for_the_look_ahead_only_where_it_could_stop(monkeypatch):
    """The look-ahead's solve runs only at the few points whose proposed step is short
    enough (`_may_stop`), and skipping it elsewhere changes nothing: the solve is the one
    that looks ahead at every point. (Each solve has its own residual function, so that
    each is traced with what is patched.)"""
    import phongfit._lookahead as module

    solves = []
    ahead_within = module._ahead_within

    def counted(*args):
        jax.debug.callback(lambda: solves.append(1))
        return ahead_within(*args)

    def run():
        def residual(y, args):
            return _model(y) - OBSERVED

        out = optx.least_squares(residual, _look_ahead(), jnp.asarray((1.0, 0.5, 0.0, 1.0)),
                                 max_steps=256, throw=False)
        jax.effects_barrier()
        return np.asarray(out.value), int(out.stats["num_steps"])

    monkeypatch.setattr(module, "_ahead_within", counted)
    gated, gated_steps = run()
    gated_solves, solves[:] = len(solves), []
    monkeypatch.setattr(module, "_may_stop", lambda *args: jnp.array(True))
    every, every_steps = run()
    assert 1 <= gated_solves <= 3 < len(solves), (gated_solves, len(solves), every_steps)
    assert gated_steps == every_steps
    np.testing.assert_array_equal(gated, every)


@pytest.mark.parametrize("factor, stops", [(0.9, True), (1.1, False)])
def test_the_look_ahead_judges_the_gauss_newton_step_and_the_gate_lets_it(factor, stops):
    """A residual whose Gauss-Newton step is `factor` times the tolerance in y in every
    entry (the rest of it orthogonal to J's columns, and large, so that the residual's side
    holds): the look-ahead stops below 1 and not above, and wherever it would stop the gate
    lets it, for the step Levenberg-Marquardt proposes at any damping from rounding's up."""
    from phongfit._lookahead import _ahead_within, _may_stop, _undamped

    rng = np.random.default_rng(5)
    jac = rng.standard_normal((12, 6))
    y = rng.uniform(0.5, 2.0, 6)
    step = factor * (ATOL + RTOL * np.abs(y)) * rng.choice([-1.0, 1.0], 6)
    across = rng.standard_normal(12)
    across -= jac @ np.linalg.lstsq(jac, across, rcond=None)[0]
    residual = jac @ step + 1e3 * across
    info = optx.FunctionInfo.ResidualJac(jnp.asarray(residual),
                                         lx.MatrixLinearOperator(jnp.asarray(jac)))
    assert bool(_ahead_within(info, jnp.asarray(y), RTOL, ATOL)) == stops
    lowest = 1 / float(_undamped(jnp.asarray(jac)))
    for damping in lowest * np.logspace(0, 30, 7):
        proposed = np.linalg.solve(jac.T @ jac + damping * np.eye(6), jac.T @ residual)
        assert bool(_may_stop(jnp.asarray(proposed), jnp.asarray(y), RTOL, ATOL)) or not stops


def test_the_gate_holds_where_damping_turns_the_step_toward_one_entry():
    """A damped step is no longer than the Gauss-Newton step, but can be longer in one entry:
    here the Gauss-Newton step is 0.9 of the tolerance in both entries, and damping its
    weak direction (a thousandth of the other) away leaves more than it in the first. The gate,
    bounded by the tolerances' 2-norm, still lets the look-ahead stop."""
    from phongfit._lookahead import _ahead_within, _may_stop

    turn = np.pi / 8
    right = np.array([[np.cos(turn), -np.sin(turn)], [np.sin(turn), np.cos(turn)]])
    turned, _ = np.linalg.qr(np.random.default_rng(5).standard_normal((3, 3)))
    # (Small singular values, so that the step's change of the residual is within atol.)
    jac = turned @ np.vstack([np.diag([1e-3, 1e-6]) @ right.T, np.zeros((1, 2))])
    y = np.ones(2)
    step = 0.9 * (ATOL + RTOL * y)
    residual = jac @ step
    info = optx.FunctionInfo.ResidualJac(jnp.asarray(residual),
                                         lx.MatrixLinearOperator(jnp.asarray(jac)))
    assert bool(_ahead_within(info, jnp.asarray(y), RTOL, ATOL))
    proposed = np.linalg.solve(jac.T @ jac + 1e-8 * np.eye(2), jac.T @ residual)
    assert np.max(np.abs(proposed)) > np.max(ATOL + RTOL * y)  # longer in its first entry
    assert bool(_may_stop(jnp.asarray(proposed), jnp.asarray(y), RTOL, ATOL))


def test_the_look_ahead_step_is_damped_by_rounding_alone_at_any_scale():
    """Its damping follows the Jacobian's scale: the same relative share at any units."""
    from phongfit._lookahead import _undamped

    jac = jnp.asarray(_jacobian(OPTIMUM))
    for scale in (1e-6, 1.0, 1e6):
        np.testing.assert_allclose(_undamped(scale * jac), _undamped(jac) / scale**2,
                                   rtol=1e-12)
    assert 1 / _undamped(jac) < 1e-28 * np.sum(_jacobian(OPTIMUM) ** 2)


def _unit_model(y):
    """`_model` with its fourth parameter (a unit range in `_bounded_solve`) seen as well
    as the others."""
    return y[0] * jnp.exp(-y[1] * TIMES) + y[2] + y[3] * jnp.sin(2 * TIMES)


def _bounded_solve(weight, solver, start=(1.0, 0.5, 0.2, 0.3), free=(True,) * 4):
    """`solve_normals` (every fit's solve) of `_unit_model` with its fourth parameter on
    the logistic map and the data made with it at `weight`, from `start` (where `free` is
    False, the known value): `(phi, steps)`."""
    from phongfit import _data
    from phongfit._solve import Bounds, solve_normals

    observed = _unit_model(jnp.asarray([2.0, 1.3, 0.5, weight]))

    def normal_fn(phi, data):
        r, jac = _unit_model(phi) - observed, jax.jacfwd(_unit_model)(phi)
        return jac.T @ jac, jac.T @ r, r @ r

    data = _data.ModelData(None, jnp.ones((1, TIMES.size, 1)), jnp.ones((1, TIMES.size, 1)),
                           jnp.ones((1, 1)), jnp.zeros((1, 1), jnp.int32), jnp.ones((1, 1)),
                           jnp.asarray(start, float), free)
    bounds = Bounds((0.0,) * 4, (False, False, False, True))
    phi, _, steps, _ = jax.jit(lambda p: solve_normals(
        p, data, solver, max_steps=4096, normal_fn=normal_fn, bounds=bounds))(
            jnp.asarray(start))
    return np.asarray(phi), int(steps)


def test_a_solve_heading_past_a_bound_stops_near_it_and_the_bound_settles_the_rest():
    """The fourth parameter's optimum lies past its bound 0 (the data were made at -0.2):
    optimistix crawls toward 0 on the logistic map for hundreds of steps; the bound stop ends
    the solve within `NEAR_BOUND` of it in a fraction of them, and from there the fit's
    polish at the bound (the fourth fixed at 0, the rest solved) takes a few more to the
    optimum that the crawl nears."""
    from phongfit._lookahead import NEAR_BOUND, BoundStopLM, LookAheadLM

    crawled, crawl_steps = _bounded_solve(-0.2, _plain())
    assert crawled[3] < 1e-6 and crawl_steps > 100, (crawled, crawl_steps)
    for solver in (BoundStopLM, LookAheadLM):
        solver = solver(RTOL, ATOL, linear_solver=lx.QR())
        stopped, steps = _bounded_solve(-0.2, solver)
        assert stopped[3] < NEAR_BOUND and steps < crawl_steps / 5, (stopped, steps)
        at_bound = np.asarray([*stopped[:3], 0.0])
        polished, polish_steps = _bounded_solve(-0.2, solver, at_bound, (True,) * 3 + (False,))
        assert steps + polish_steps < crawl_steps / 5, (steps, polish_steps)
        np.testing.assert_allclose(polished[:3], crawled[:3], rtol=1e-7)


@pytest.mark.parametrize("weight", [1e-5, 0.9995])
def test_a_solve_whose_optimum_is_inside_near_a_bound_is_not_stopped_short(weight):
    """Made with the fourth parameter inside its range within `NEAR_BOUND` of a bound: its
    Gauss-Newton step ends before the bound, and the bound stop leaves the solve to reach the
    optimum, where optimistix's own does."""
    from phongfit._lookahead import BoundStopLM, LookAheadLM

    plain, _ = _bounded_solve(weight, _plain())
    for solver in (BoundStopLM, LookAheadLM):
        stopped, _ = _bounded_solve(weight, solver(RTOL, ATOL, linear_solver=lx.QR()))
        np.testing.assert_allclose(stopped, plain, rtol=1e-7)
        np.testing.assert_allclose(stopped[3], weight, rtol=1e-6)


def _loss(y):
    return float(np.sum(np.asarray(_residual(jnp.asarray(y), None)) ** 2))


def test_the_race_stops_where_no_step_could_show_in_the_loss():
    """The race's solver (`bound_stopping`: `RaceLM`) stops at a point just accepted whose
    Gauss-Newton step predicts a fall of |r|^2 that rounding cannot show: from the optimum,
    after the one evaluation there, where optimistix's own test goes on evaluating steps that
    rounding accepts or refuses. From a start away from it, it reaches the loss that
    optimistix's own reaches, in no more steps."""
    from phongfit._lookahead import bound_stopping

    race = bound_stopping(_plain())
    _, plain_steps = _solve(_plain(), OPTIMUM)
    at, steps = _solve(race, OPTIMUM)
    assert steps == 1 < plain_steps, (steps, plain_steps)
    np.testing.assert_array_equal(at, OPTIMUM)
    start = (1.0, 0.5, 0.0, 1.0)
    plain, plain_steps = _solve(_plain(), start)
    raced, steps = _solve(race, start)
    assert steps <= plain_steps, (steps, plain_steps)
    assert _loss(raced) == pytest.approx(_loss(plain), rel=1e-12)
    assert _loss(raced) == pytest.approx(_loss(OPTIMUM), rel=1e-12)


def test_the_race_gives_up_a_start_whose_gauss_newton_floor_lies_above_its_ceiling():
    """The hopeless stop (`RaceLM.ceiling`): with a ceiling below the optimum's loss, which
    no point's Gauss-Newton floor here reaches, the race's solve stops at the first point
    accepted after `HOPELESS_STEPS` steps, not before; with one above the floor it reaches
    (1.5 times the optimum's loss) it is the solve without a ceiling, step for step."""
    from phongfit._lookahead import HOPELESS_STEPS, bound_stopping

    optimum = _loss(OPTIMUM)
    for start in [(1.0, 0.5, 0.0, 1.0), (5.0, 3.0, -1.0, 3.0)]:
        free, free_steps = _solve(bound_stopping(_plain()), start)
        assert free_steps > HOPELESS_STEPS
        _, steps = _solve(bound_stopping(_plain(), optimum / 10), start)
        assert steps == HOPELESS_STEPS, (start, steps)
        under, steps = _solve(bound_stopping(_plain(), 1.5 * optimum), start)
        assert steps == free_steps
        np.testing.assert_array_equal(under, free)
