"""Levenberg-Marquardt that stops where its next step could only confirm the answer, for
the fit on every pixel, or where the only parameters left to move are heading past a bound
of their range.

optimistix's Cauchy test looks at the step just taken: it stops once an accepted step was
within the tolerances (`rtol`, `atol`, in `y` and in the change of the residual). So the
last evaluation of every solve only confirms that the point before it was already the
answer (and near the optimum, where rounding gets steps rejected, several do), and in the
fit on every pixel each evaluation is a pass over every pixel (on
experiment 11's 128 noisy images, GGX, float64: 173 ms of a 200 ms step). `LookAheadLM`
is optimistix's `LevenbergMarquardt` (the same descent, trust region and test) that also
stops where the Gauss-Newton step from a point just accepted is itself within those
tolerances, in `y` and in the residual's predicted change: the step it would evaluate next
could only confirm it. That test costs one least-squares solve of the compressed residual's
(p + 1) x p Jacobian, no pass over the pixels, and only at the points where the step
Levenberg-Marquardt proposes is short enough that it could pass (`_may_stop`). (Its first
version solved at every step; experiment 26 found neither measurably faster than the other,
nor either than optimistix's own test, though both take fewer evaluations.)

The bound stop (`BoundStopLM`; `LookAheadLM` makes it too, in the fit's solves on every
pixel). A unit-range parameter is solved for on the logistic map, whose slope falls as
e^-|theta| toward 0 and 1: where the data want it at or past a bound (a dielectric's metallic
= 0 in GGX, a colour channel at 1), Levenberg-Marquardt's linear model over-predicts each
step's gain near it, its trust region holds the steps at a few hundredths in theta, and it
crawls toward the bound for hundreds of steps that change the residual in its last digits only
(a Phong sphere fitted with GGX: 300 of the fit's 318 passes over every pixel). So where a
point accepted has parameters within `NEAR_BOUND` of a bound whose Gauss-Newton step takes
them past it to first order (`Heading.beyond`: the model's optimum is at the bound, not before
it), and the others' step with those held is within the tolerances, or within what taking
those to their bound would move them by, the solve stops: what is left is the bound's. The
fit then fixes them there and solves for the rest (`phongfit.fitting._bounds`, which checks
the bound there and keeps it only where it fits at least as well). A parameter whose optimum
lies inside the range near a bound (a metallic of 1.2e-5) has a Gauss-Newton step that ends
before the bound, and is solved for to the tolerances.

The race of starts (`phongfit.fitting._starts._settled`) stops at a bound too
(`bound_stopping`), and where it does it holds those parameters at the bound and solves the
rest again, which it keeps where it fits at least as well. Without that hold the race crawled
(on experiment 11's 8-image GGX problem with metallic 0, 979 evaluations of the race, 1.9 s of
a 2.2 s fit); with the stop alone, a start stopped near metallic = 1 with its colour short of
its optimum got an intensity held at 0 by the projection's linear solve
(`phongfit._project`), flat on its softplus map, which the solves after it never moved
(experiment 10's GGX seed 405: a residual 1.7e-7 of the data's RMS, not 4.6e-13, and no
convergence). Its first solve of each start looks wider, within `RACE_ZONE` (0.1) of a bound
(`Heading.zone`), as the crawl toward a bound took a hundred evaluations and more from there
(Strauss's later starts on experiment 11's 128-image dielectric), and keeps the hold only
where the bound is the optimum there (experiment 32). The race's solves also stop where
nothing left could show in the loss (`RaceLM`, the rounding stop): on experiment 11's
128-image GGX problem with metallic 0, its five starts had reached their loss to 12 digits
and went on with steps that rounding accepted or refused; the stop cut the race's
evaluations from 185 to 137, to the same losses (experiment 31). The refinement after the
race is optimistix's own.

Tried and left out: Marquardt's scaled damping (`lambda diag(J^T J)` for optimistix's
`lambda I`) started small, as Madsen, Nielsen and Tingleff advise for a good start. On that
128-image fit it took 4 evaluations for 6, but `fit`'s start on every pixel is not always
good. On the noisy 64-image Phong fit of `tests/test_many_images.py` (16x16 images) the
start's sum of squares on every pixel is 1e9 times the optimum's; there it took 115
evaluations for 60 when started at `lambda = 1e-3`, and when started at `1e-9`, `0.1` or
`1` it ended at points whose sums of squares are 24 to 580 times the optimum's, which
optimistix's damping finds (all measured by hand).
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import lineax as lx
import optimistix as optx

NEAR_BOUND = 1e-3  # a unit-range parameter this close to 0 or 1 is at its bound (`Heading`)


class Heading(eqx.Module):
    """Which of a solve's coordinates are unit-range parameters on the logistic map
    (`unit`), the map from the solver's coordinates to theirs (`scaling.theta(y)`, a
    `phongfit._solve.Scaling`), and how near a bound the stop looks (`zone`, default
    `NEAR_BOUND`; the race's first solve looks wider, `phongfit.fitting._starts`), which a
    `BoundStopLM` reads from its `options["heading"]`."""

    unit: jax.Array
    scaling: eqx.Module
    zone: jax.Array | float = NEAR_BOUND

    def near(self, y, step):
        """The unit-range entries within `zone` of a bound of their range that `step` moves
        further toward it."""
        theta = self.scaling.theta(y)
        edge = jnp.log(1 / self.zone - 1)  # logit(1 - zone)
        return self.unit & (jnp.abs(theta) > edge) & (jnp.sign(step) == jnp.sign(theta))

    def beyond(self, y, step):
        """The entries that `near` names whose `step` takes them past their bound to first
        order: the logistic map's tangent there moves the parameter by `|step| s (1 - s)` in
        theta for `s` on it, which reaches the bound (a distance `s` or `1 - s`) once
        `|step|` in theta is at least 1 / (1 - s) or 1 / s, about 1 this near it."""
        s = self._distance(y)
        return self.near(y, step) & (jnp.abs(step / self.scaling.column) * (1 - s) >= 1)

    def to_bound(self, y):
        """Per entry, the step in `y` that takes it to its nearer bound to first order."""
        theta = self.scaling.theta(y)
        return -jnp.sign(theta) / (1 - self._distance(y)) * self.scaling.column

    def _distance(self, y):
        """Per entry, its distance to its nearer bound on the logistic map."""
        return jax.nn.sigmoid(-jnp.abs(self.scaling.theta(y)))


class BoundStopLM(optx.LevenbergMarquardt):
    """optimistix's Levenberg-Marquardt that also stops where the only parameters still to
    move are heading past a bound of their range (the bound stop, module docstring), given
    the solve's `Heading` as its `options["heading"]` (without it, optimistix's own)."""

    def step(self, fn, y, args, options, state, tags):
        y, state, aux = super().step(fn, y, args, options, state, tags)
        heading = options.get("heading")
        if heading is None:
            return y, state, aux
        proposed = state.y_eval - y
        near = heading.near(y, proposed)
        accepted = state.num_steps_since_acceptance == 0
        gate = accepted & ~state.terminate & jnp.any(near)
        stop = jax.lax.cond(gate, lambda: _past_bound(state.f_info, y, heading, self.rtol,
                                                      self.atol),
                            lambda: jnp.array(False))
        return y, eqx.tree_at(lambda s: s.terminate, state, state.terminate | stop), aux


# The race's solves stop where the Gauss-Newton step from a point just accepted predicts a
# fall of |r|^2 of at most this many float eps of it (`RaceLM`).
ROUNDING = 16
# A start of the race is given up at a point accepted after this many steps of a solve where
# the least |r|^2 that the Gauss-Newton model there reaches is over HOPELESS times the best
# loss of the starts refined before it (`RaceLM.ceiling`).
HOPELESS = 1e3
HOPELESS_STEPS = 8


class RaceLM(BoundStopLM):
    """`BoundStopLM` for the race of starts, which also stops at a point just accepted
    where the Gauss-Newton step predicts a fall of |r|^2 that rounding cannot show (at most
    `ROUNDING` eps of it): every step from there is accepted or refused by rounding alone,
    and optimistix's test went on for a dozen such evaluations or more (module docstring;
    `experiments/31_race_rounding_stop.py`). The race's end
    only ranks the starts and seeds the refinement after it (optimistix's own), so that what
    such a stop leaves is left to the solves that follow; the fit's solves on every pixel
    never stop this way (`LookAheadLM`).

    The hopeless stop: at a point accepted after `HOPELESS_STEPS` steps where the least
    |r|^2 of the Gauss-Newton model there (|r|^2 less the step's predicted fall, in the
    units of the data: `Heading.scaling`) is over `ceiling` (the race's: `HOPELESS` times
    the best loss of the starts before; default none), the solve stops: the start sits in
    a basin whose floor, to first order, lies far above an optimum already found, and it
    would lose the race unless the loss fell over a thousand times further than its linear
    model there says. On experiment 11's noisy 1-image GGX problem (three lights) the fifth
    of five starts crawled 352 evaluations at 4500 times the best loss, the model's floor
    4200-7400 times it from its second point accepted on, while the starts that fell to the
    optimum had floors within 160 times it at their first point and 5 times it by their
    fifth; experiment 10's Strauss seed 72, whose winner starts 3400 times above a poorer
    start's loss: its floor 100 times it at its first point, 27 by its fifth (measured by
    hand; the race's times and optima both ways: experiment 33)."""

    ceiling: jax.Array | float

    def __init__(self, rtol, atol, norm=optx.max_norm, linear_solver=lx.QR(),
                 ceiling=jnp.inf):
        super().__init__(rtol, atol, norm, linear_solver)
        self.ceiling = ceiling

    def step(self, fn, y, args, options, state, tags):
        y, state, aux = super().step(fn, y, args, options, state, tags)
        accepted = state.num_steps_since_acceptance == 0
        scale = options["heading"].scaling.residual if "heading" in options else 1.0
        stop = jax.lax.cond(accepted & ~state.terminate, lambda: _unresolved(
            state.f_info, jnp.where(state.num_steps >= HOPELESS_STEPS,
                                    self.ceiling * scale**2, jnp.inf)),
            lambda: jnp.array(False))
        return y, eqx.tree_at(lambda s: s.terminate, state, state.terminate | stop), aux


def bound_stopping(solver, ceiling=jnp.inf):
    """The race's `solver`: with the bound stop, the rounding stop and the hopeless stop
    over `ceiling` (`RaceLM`) where it is optimistix's Levenberg-Marquardt (the same
    tolerances, norm and linear solver); any other solver as it is."""
    if type(solver) is not optx.LevenbergMarquardt:
        return solver
    return RaceLM(solver.rtol, solver.atol, solver.norm, solver.descent.linear_solver,
                  ceiling)


class LookAheadLM(BoundStopLM):
    """`BoundStopLM` with the look-ahead stop (module docstring)."""

    def step(self, fn, y, args, options, state, tags):
        y, state, aux = super().step(fn, y, args, options, state, tags)
        # (After a rejected step y, f_info and the descent's state are those of the last point
        # accepted, on which this test has run already.)
        accepted = state.num_steps_since_acceptance == 0
        small = jax.lax.cond(
            accepted & ~state.terminate & _may_stop(state.y_eval - y, y, self.rtol, self.atol),
            lambda: _ahead_within(state.f_info, y, self.rtol, self.atol),
            lambda: jnp.array(False))
        return y, eqx.tree_at(lambda s: s.terminate, state, state.terminate | small), aux


def _may_stop(proposed, y, rtol, atol):
    """Whether the Gauss-Newton step from `y` can be within the tolerances, judged from the
    step Levenberg-Marquardt proposes there, without solving for it: a damped step is no
    longer than the undamped one (in the 2-norm), and a step within `w = atol + rtol |y|` in
    every entry is no longer than |w|. So where this is False the look-ahead could not stop,
    and its solve is skipped (on most steps: those still far from the answer). (The damped
    step is the longer only where optimistix's damping falls below the look-ahead's own,
    rounding's share; there the two steps are the same to rounding.)"""
    scale = atol + rtol * jnp.abs(y)
    return jnp.max(jnp.abs(proposed)) < jnp.sqrt(jnp.sum(scale**2))


def _ahead_within(f_info, y, rtol, atol):
    """Whether the Gauss-Newton step from `y` is within the tolerances, in `y` and in the
    residual's predicted change."""
    return _step_within(f_info.jac.as_matrix(), f_info.residual, y, rtol, atol)


def _unresolved(f_info, ceiling=jnp.inf):
    """Whether the Gauss-Newton step from the point of `f_info` predicts a fall of |r|^2 of
    at most `ROUNDING` eps of it, or the least |r|^2 it reaches is over `ceiling` (in the
    solver's units: `RaceLM`). Its fall is |J d|^2, for `d` minus the step: the step leaves
    the residual's part orthogonal to J's columns."""
    jac, residual = f_info.jac.as_matrix(), f_info.residual
    fall = jnp.sum((jac @ _gauss_newton(jac, residual)) ** 2)
    ssr = jnp.sum(residual**2)
    return (fall <= ROUNDING * jnp.finfo(residual.dtype).eps * ssr) | (ssr - fall > ceiling)


def _past_bound(f_info, y, heading, rtol, atol):
    """The bound stop's test at `y`: whether some entries' Gauss-Newton step takes them past
    their bound (`Heading.beyond`), and the step of the others with those held where they
    are is within the tolerances, or within what taking the held ones to their bound would
    move the others by (the polish at the bound then moves them: what is left of them is the
    bound's to settle)."""
    jac, residual = f_info.jac.as_matrix(), f_info.residual
    beyond = heading.beyond(y, -_gauss_newton(jac, residual))
    held = jnp.where(beyond[None, :], 0, jac)
    moved = jac @ jnp.where(beyond, heading.to_bound(y), 0)
    steps = -_gauss_newton(held, jnp.stack([residual, residual + moved], axis=1))
    rest, response = steps[:, 0], steps[:, 1] - steps[:, 0]
    scale = atol + rtol * jnp.abs(y)
    settled = (_within(rest, y, rtol, atol) & _within(held @ rest, residual, rtol, atol)) | (
        jnp.sum((rest / scale) ** 2) <= jnp.sum((response / scale) ** 2))
    return jnp.any(beyond) & settled


def _step_within(jac, residual, y, rtol, atol):
    ahead = _gauss_newton(jac, residual)
    return _within(ahead, y, rtol, atol) & _within(jac @ ahead, residual, rtol, atol)


def _gauss_newton(jac, residual):
    """Minus the Gauss-Newton step of `jac` and `residual` (or of each of its columns): the
    least-squares solve of
    `[J; sqrt(lambda) I] d = [r; 0]` by QR (what optimistix's damped step solves, with
    lineax's QR) at rounding's damping (`_undamped`), so that a zero column's entry stays 0."""
    root = 1 / jnp.sqrt(_undamped(jac))
    stacked = jnp.concatenate([jac, root * jnp.eye(jac.shape[1], dtype=jac.dtype)])
    q, r = jnp.linalg.qr(stacked, mode="reduced")
    zeros = jnp.zeros((jac.shape[1], *residual.shape[1:]), jac.dtype)
    rhs = q.T @ jnp.concatenate([residual, zeros])
    return jax.scipy.linalg.solve_triangular(r, rhs)


def _undamped(jac):
    """The step size (optimistix's `1 / lambda`) of a Gauss-Newton step damped by rounding's
    share only: `lambda = (eps |J|)^2`, |J| its largest column norm, so that a direction the
    compressed residual cut (a zero column) stays at 0 and every other is left as it is."""
    eps = jnp.finfo(jac.dtype).eps
    largest = jnp.sqrt(jnp.max(jnp.sum(jac**2, axis=0)))
    return 1 / jnp.maximum(eps * largest, jnp.finfo(jac.dtype).tiny) ** 2


def _within(diff, scale, rtol, atol):
    """optimistix's Cauchy test on one side: max |diff| / (atol + rtol |scale|) < 1."""
    return jnp.max(jnp.abs(diff) / (atol + rtol * jnp.abs(scale))) < 1
