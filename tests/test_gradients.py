"""Gradients of the renderer against central finite differences, in float64."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import scene, truth

import phongfit as pf
from phongfit._params import from_vector, param_names, to_vector


def finite_difference(f, x, step=1e-6):
    grads = []
    for i in range(x.size):
        e = jnp.zeros_like(x).at[i].set(step * max(1.0, abs(float(x[i]))))
        grads.append((f(x + e) - f(x - e)) / (2 * e[i]))
    return jnp.stack(grads)


@pytest.mark.parametrize("h", [1.0, 1.0001, 35.0])
def test_gradients_match_finite_differences(h):
    sc = scene()
    base = to_vector(truth(h=h))
    weights = jax.random.normal(jax.random.PRNGKey(0), (sc.gbuffer.shape + (3,)),
                                dtype=jnp.float64)
    # The scene has pixels with R.V <= 0 and with L.N <= 0 for some light.
    geometry = pf.shading_geometry(sc)
    assert np.any((np.asarray(geometry.spec_weight) == 0) & np.asarray(geometry.valid)[:, None])

    def loss(vector):
        return jnp.sum(weights * pf.render(from_vector(vector), sc))

    exact = jax.grad(loss)(base)
    assert np.all(np.isfinite(np.asarray(exact)))
    if h == 1.0:
        # At the boundary h = 1, only a one-sided difference stays inside the domain.
        base = base.at[9].set(1.0 + 2e-6)
        exact = jax.grad(loss)(base)
    numeric = finite_difference(loss, base)
    for name, a, b in zip(param_names(3), np.asarray(exact), np.asarray(numeric)):
        assert abs(a - b) <= 1e-6 * max(1.0, abs(b)), (name, a, b)


def test_gradients_finite_where_everything_is_zero():
    sc = scene()
    params = truth(rs=[0.0, 0.0, 0.0], IL=[[0.0] * 3] * 3, h=1.0)
    grad = jax.grad(lambda v: jnp.sum(pf.render(from_vector(v), sc) ** 2))(to_vector(params))
    assert np.all(np.isfinite(np.asarray(grad)))
