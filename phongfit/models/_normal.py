"""The default normal-equations path: J^T J, J^T r and |r|^2 by forward-mode differentiation
of the model's `shade`, image by image over the lights on in it, one block of pixels at a
time, so that memory is (local parameters x block), never (free parameters x values), and
the cost is linear in the pixels times the lights on."""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._data import ModelData, fold_ties

CHUNK = 16384  # pixels per block when forming J^T J


def local_index(model, data: ModelData):
    """Per image, where its local parameters (every field, with IL cut to the lights of its
    slots) sit in the flat vector: `(images, Q)`, in the model's field order, so that
    `model.from_vector(phi[index[i]], L)` is image i's parameter pytree."""
    num_lights = data.num_lights
    images = data.slots.shape[0]
    parts = []
    for field in model.fields():
        where = jnp.asarray(model.index(field, num_lights), data.slots.dtype)
        if field == "IL":
            parts.append(where[data.slots].reshape(images, -1))
        else:
            parts.append(jnp.broadcast_to(where.reshape(-1), (images, where.size)))
    return jnp.concatenate(parts, axis=1)


def blockwise_normal_equations(model, phi, data: ModelData):
    """`(J^T J, J^T r, |r|^2)` over the physical parameters (rows and columns of known
    entries 0). Image by image, over its local parameters (the IL of its own lights only),
    a block of pixels at a time; each image's sums are added into the global ones."""
    width = data.slots.shape[1]
    index = local_index(model, data)
    free = jnp.asarray(np.asarray(data.free))
    eye = jnp.eye(index.shape[1], dtype=phi.dtype)
    terms, observed, weight = _blocks(data)
    per_image = (index, data.slots, data.slot_weight, jnp.moveaxis(observed, 1, 0),
                 jnp.moveaxis(weight, 1, 0))

    def image(totals, inputs):
        where, slots, on, observed, weight = inputs
        tangents = eye * free[where][:, None].astype(phi.dtype)  # known entries: no column

        def block(sums, chunk):
            local_terms, observed, weight = chunk
            local_terms = model.light_terms(local_terms, slots)

            def shade(v):
                return model.shade(model.from_vector(v, width), local_terms, on[None])[0]

            value, linear = jax.linearize(shade, phi[where])
            root = jnp.sqrt(weight)
            jac = (jax.vmap(linear)(tangents) * root).reshape(tangents.shape[0], -1)
            residual = ((value - observed) * root).reshape(-1)
            jtj, jtr, ssr = sums
            return (jtj + jac @ jac.T, jtr + jac @ residual, ssr + residual @ residual), None

        zeros = (jnp.zeros_like(eye), jnp.zeros(eye.shape[0], phi.dtype),
                 jnp.zeros((), phi.dtype))
        (jtj, jtr, ssr), _ = jax.lax.scan(block, zeros, (terms, observed, weight))
        all_jtj, all_jtr, all_ssr = totals
        return (all_jtj.at[where[:, None], where[None, :]].add(jtj),
                all_jtr.at[where].add(jtr), all_ssr + ssr), None

    init = (jnp.zeros((phi.size, phi.size), phi.dtype), jnp.zeros(phi.size, phi.dtype),
            jnp.zeros((), phi.dtype))
    (jtj, jtr, ssr), _ = jax.lax.scan(image, init, per_image)
    return jtj, jtr, ssr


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
    """`model.normal_equations` as a hashable callable (what the solver path takes), with
    the data's tied entries folded in (`phongfit._data.fold_ties`)."""

    model: eqx.Module

    def __call__(self, phi, data: ModelData):
        jtj, jtr, ssr = self.model.normal_equations(phi, data)
        return (*fold_ties(jtj, jtr, data), ssr)
