"""The starts' golden section (`phongfit._start.golden_section`): the textbook search's
points and result, and its cost compiled once."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.extend import core

from phongfit._start import _INV_PHI, golden_section


def _textbook(cost, low, high, steps):
    """Golden section in plain Python: the points it evaluates, and its result."""
    left, right = high - _INV_PHI * (high - low), low + _INV_PHI * (high - low)
    f_left, f_right = cost(left), cost(right)
    points = [left, right]
    for _ in range(steps):
        if f_left < f_right:
            high, right, f_right = right, left, f_left
            left = high - _INV_PHI * (high - low)
            f_left = cost(left)
            points.append(left)
        else:
            low, left, f_left = left, right, f_right
            right = low + _INV_PHI * (high - low)
            f_right = cost(right)
            points.append(right)
    return points, (left, f_left) if f_left < f_right else (right, f_right)


@pytest.mark.parametrize("steps", [0, 1, 8])
def test_golden_section_is_the_textbook_search(steps):
    """The same points, in the same order, and the same result (float64, as the suite runs;
    to rounding: XLA may contract a product and a sum into one operation, and its sine is
    not numpy's)."""
    seen = []

    def cost(x):
        jax.debug.callback(lambda v: seen.append(float(v)), x, ordered=True)
        return (x - 0.3) ** 2 + 0.1 * jnp.sin(7 * x)

    x, value = jax.jit(lambda: golden_section(cost, jnp.asarray(-1.0), jnp.asarray(2.0),
                                              steps))()
    jax.effects_barrier()
    points, (want_x, want_value) = _textbook(
        lambda v: (v - 0.3) ** 2 + 0.1 * np.sin(7 * v), -1.0, 2.0, steps)
    assert len(seen) == len(points) == steps + 2
    np.testing.assert_allclose(seen, points, rtol=0, atol=1e-15)
    np.testing.assert_allclose([x, value], [want_x, want_value], rtol=0, atol=1e-15)
    assert float(x) in seen


def test_golden_section_searches_each_channel_alone():
    """A cost per channel: each channel's own least, at the bracket's width."""
    centre = jnp.asarray([0.2, 0.5, 0.9])
    x, value = golden_section(lambda v: (v - centre) ** 2, jnp.zeros(3), jnp.ones(3), 20)
    np.testing.assert_allclose(x, centre, atol=2 * _INV_PHI**20)
    np.testing.assert_allclose(value, (x - centre) ** 2, rtol=1e-6)


def _count(jaxpr, name):
    total = 0
    for eqn in jaxpr.eqns:
        total += eqn.primitive.name == name
        for param in eqn.params.values():
            for inner in param if isinstance(param, (list, tuple)) else [param]:
                if isinstance(inner, core.ClosedJaxpr):
                    total += _count(inner.jaxpr, name)
                elif isinstance(inner, core.Jaxpr):
                    total += _count(inner, name)
    return total


def test_golden_section_holds_its_cost_once():
    """Its program holds one copy of the cost (a linear fit over the pixels in the starts),
    not one for each of the first two points and one for the steps."""
    jaxpr = jax.make_jaxpr(lambda low, high: golden_section(jnp.cos, low, high, 8))(
        jnp.asarray(0.0), jnp.asarray(3.0))
    assert _count(jaxpr.jaxpr, "cos") == 1
