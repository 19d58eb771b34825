"""Levenberg-Marquardt that stops where its next step could only confirm the answer, for
the fit on every pixel.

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
import optimistix as optx


class LookAheadLM(optx.LevenbergMarquardt):
    """optimistix's Levenberg-Marquardt with the look-ahead stop (module docstring)."""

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
    residual's predicted change: the least-squares solve of `[J; sqrt(lambda) I] d = [r; 0]`
    by QR (what optimistix's damped step solves, with lineax's QR), J materialised once."""
    jac = f_info.jac.as_matrix()
    root = 1 / jnp.sqrt(_undamped(jac))
    stacked = jnp.concatenate([jac, root * jnp.eye(jac.shape[1], dtype=jac.dtype)])
    q, r = jnp.linalg.qr(stacked, mode="reduced")
    rhs = q.T @ jnp.concatenate([f_info.residual, jnp.zeros(jac.shape[1], jac.dtype)])
    ahead = jax.scipy.linalg.solve_triangular(r, rhs)
    return (_within(ahead, y, rtol, atol)
            & _within(jac @ ahead, f_info.residual, rtol, atol))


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
