"""The default normal-equations path: J^T J,
J^T r and |r|^2 by forward-mode differentiation of the model's `shade`, one block of pixels
at a time, so that memory is (free parameters x block), never (free parameters x values)."""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._data import ModelData

CHUNK = 16384  # pixels per block when forming J^T J


def blockwise_normal_equations(model, phi, data: ModelData):
    """`(J^T J, J^T r, |r|^2)` over the physical parameters (rows and columns of known
    entries 0)."""
    free = np.flatnonzero(np.asarray(data.free))
    tangents = jnp.eye(phi.size, dtype=phi.dtype)[free]
    num_lights = data.num_lights

    def block(totals, chunk):
        terms, observed, weight = chunk

        def shade(v):
            return model.shade(model.from_vector(v, num_lights), terms, data.lights_on)

        value, linear = jax.linearize(shade, phi)
        root = jnp.sqrt(weight)
        jac = (jax.vmap(linear)(tangents) * root).reshape(free.size, -1)
        residual = ((value - observed) * root).reshape(-1)
        jtj, jtr, ssr = totals
        return (jtj + jac @ jac.T, jtr + jac @ residual, ssr + residual @ residual), None

    init = (jnp.zeros((free.size, free.size), phi.dtype),
            jnp.zeros(free.size, phi.dtype), jnp.zeros((), phi.dtype))
    (jtj, jtr, ssr), _ = jax.lax.scan(block, init, _blocks(data))
    full = jnp.zeros((phi.size, phi.size), phi.dtype).at[np.ix_(free, free)].set(jtj)
    return full, jnp.zeros(phi.size, phi.dtype).at[free].set(jtr), ssr


def _blocks(data: ModelData):
    """The terms, observations and weights as blocks of at most CHUNK pixels, stacked on a
    leading axis (the fit pads longer pixel lists to whole blocks: `pixel_count`)."""
    size = data.observed.shape[1]
    count = -(-size // CHUNK)
    chunk = size // count
    split = lambda a, axis: jnp.moveaxis(  # noqa: E731
        a.reshape(*a.shape[:axis], count, chunk, *a.shape[axis + 1:]), axis, 0)
    terms = jax.tree_util.tree_map(lambda a: split(a, 0), data.terms)
    return terms, split(data.observed, 1), split(data.weight, 1)


class NormalEquations(eqx.Module):
    """`model.normal_equations` as a hashable callable (what the solver path takes)."""

    model: eqx.Module

    def __call__(self, phi, data: ModelData):
        return self.model.normal_equations(phi, data)
