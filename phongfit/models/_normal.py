"""The default normal-equations path: J^T J, J^T r and |r|^2 by forward-mode differentiation
of the model's `shade`, image by image over the lights on in it, one block of pixels at a
time, so that memory is (local parameters x block), never (free parameters x values), and
the cost is linear in the pixels times the lights on.

For a model whose RGB parameters each change only their own channel
(`channel_separable`), the three entries of an RGB parameter share one tangent (its
channel-c output is the derivative by its channel-c entry: a compressed Jacobian, as in
Curtis, Powell and Reid 1974), and each channel's Gram matrix has only the parameters that
reach it: for GGX 6 tangents and three 6 x 6 products per pixel instead of 14 and one
14 x 14 x 3."""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._data import ModelData, fold_ties, sum_blocks, sum_views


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


def tangent_groups(model, num_lights: int, width: int) -> np.ndarray:
    """`(groups, 3)`: for each tangent of the compressed Jacobian, the local entry (in
    `local_index`'s order) whose derivative its channel c output is. An RGB parameter of a
    `channel_separable` model is one group (its three entries); every other entry is a
    group of its own, the same entry in all three channels."""
    rows, at = [], 0
    for field in model.fields():
        shape = (width, 3) if field == "IL" else model.index(field, num_lights).shape
        size = int(np.prod(shape))
        entries = at + np.arange(size)
        if model.channel_separable and shape and shape[-1] == 3:
            rows.extend(entries.reshape(-1, 3))
        else:
            rows.extend(np.stack([entries] * 3, axis=1))
        at += size
    return np.asarray(rows, np.int32).reshape(-1, 3)


def blockwise_normal_equations(model, phi, data: ModelData):
    """`(J^T J, J^T r, |r|^2)` over the physical parameters (rows and columns of known
    entries 0). A block of pixels at a time, and in each block image by image, over the
    image's local parameters (the IL of its own lights only); each image's sums are added
    into the block's, and the blocks' are summed.

    The blocks are the outer loop and the images the inner one: with the images outer, the
    cutting of the terms into blocks does not depend on the image, and differentiating the
    solve (optimistix linearizes the residual) hoisted it out of the image loop, a copy of
    every term (pixels x lights) in memory."""
    width = data.slots.shape[1]
    index = local_index(model, data)
    groups = tangent_groups(model, data.num_lights, width)
    local = index.shape[1]
    # seeds[g, q]: tangent g moves local entry q (one per channel it stands for)
    seeds = np.zeros((groups.shape[0], local))
    for g, entries in enumerate(groups):
        seeds[g, entries] = 1
    seeds = jnp.asarray(seeds, phi.dtype)
    groups = jnp.asarray(groups)
    free = jnp.asarray(np.asarray(data.free))

    def block(terms, observed, weight):
        def image(totals, inputs):
            where, slots, on, observed, weight = inputs
            tangents = seeds * free[where][None, :].astype(phi.dtype)  # known entries: none
            local_terms = model.light_terms(terms, slots)

            def shade(v):
                return model.shade(model.from_vector(v, width), local_terms, on[None])[0]

            value, linear = jax.linearize(shade, phi[where])
            root = jnp.sqrt(weight)
            jac = jax.vmap(linear)(tangents) * root  # (groups, pixels, 3)
            residual = (value - observed) * root
            jtj = jnp.zeros((local, local), phi.dtype)
            jtr = jnp.zeros(local, phi.dtype)
            for c in range(3):  # channel c: the entries groups[:, c]
                j = jac[:, :, c]
                rows = groups[:, c]
                jtj = jtj.at[rows[:, None], rows[None, :]].add(j @ j.T)
                jtr = jtr.at[rows].add(j @ residual[:, c])
            all_jtj, all_jtr, all_ssr = totals
            return (all_jtj.at[where[:, None], where[None, :]].add(jtj),
                    all_jtr.at[where].add(jtr), all_ssr + jnp.sum(residual**2)), None

        init = (jnp.zeros((phi.size, phi.size), phi.dtype), jnp.zeros(phi.size, phi.dtype),
                jnp.zeros((), phi.dtype))
        per_image = (index, data.slots, data.slot_weight, observed, weight)
        return jax.lax.scan(image, init, per_image)[0]

    size = data.observed.shape[1]
    return sum_blocks(block, size, (data.terms, 0), (data.observed, 1), (data.weight, 1))


class NormalEquations(eqx.Module):
    """`model.normal_equations` as a hashable callable (what the solver path takes), with
    the data's tied entries folded in (`phongfit._data.fold_ties`); for data grouped by
    view, the sum of each view's (`phongfit._data.sum_views`)."""

    model: eqx.Module

    def __call__(self, phi, data: ModelData):
        jtj, jtr, ssr = sum_views(lambda view: self.model.normal_equations(phi, view), data)
        return (*fold_ties(jtj, jtr, data), ssr)
