"""The default normal-equations path: J^T J, J^T r and |r|^2 by forward-mode differentiation
of the model's `shade`, image by image over the lights on in it, one block of pixels at a
time, so that memory is (local parameters x block), never (free parameters x values), and
the cost is linear in the pixels times the lights on.

For a model whose RGB parameters each change only their own channel
(`channel_separable`), the three entries of an RGB parameter share one tangent (its
channel-c output is the derivative by its channel-c entry: a compressed Jacobian, as in
Curtis, Powell and Reid 1974), and each channel's Gram matrix has only the parameters that
reach it: for GGX 6 tangents and three 6 x 6 products per pixel instead of 14 and one
14 x 14 x 3.

For a model linear in its lights (`lights_linear`: the colour is `Ia * ambient + sum_k
IL_k * per_light_k`, neither factor depending on Ia or IL, as GGX's and Strauss's), only the
tangents of the material's parameters go through the shading, each by a JVP of its own
field, which costs only what that field reaches; those of Ia and of each IL_k are `ambient`
and `per_light_k` themselves. The Jacobian is the same one, at a fraction of the cost of
carrying every tangent through `shade` (experiments 11 and 12 time the fits)."""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .. import _data
from .._data import ModelData, fold_ties, moving, sum_blocks, sum_views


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


# The lights-linear path cuts the pixels into blocks of a quarter of `CHUNK`. Its pass holds
# about three times the memory per block of the path through `shade` (a warm Strauss fit of
# 48 images of 256², one light each, rose 206 MB over its start with blocks of 16384 pixels,
# 148 MB with 4096, and 168 MB on the path through `shade` with 16384; timed by hand), and
# blocks of 2048-16384 pixels took the same time per pass.
LINEAR_SHARE = 4


def blockwise_normal_equations(model, phi, data: ModelData, *, lights_only: bool = False):
    """`(J^T J, J^T r, |r|^2)` over the physical parameters (rows and columns of known
    entries 0). A block of pixels at a time, and in each block image by image, over the
    image's local parameters (the IL of its own lights only); each image's sums are added
    into the block's, and the blocks' are summed. `lights_only` (a `lights_linear` model's):
    the rows and columns of the material are 0 too, and no tangent goes through the
    shading, which leaves about a third of the pass's cost (GGX, Strauss).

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
    parts = _local_parts(model, groups, width, data) if model.lights_linear else None
    if lights_only:
        parts = ([], *parts[1:])
    groups = jnp.asarray(groups)
    # tied entries (`"IL_scale": "free"`) move with their anchor: they get tangents too,
    # which `NormalEquations` folds into the anchor's row (`fold_ties`)
    free = jnp.asarray(moving(data))

    def block(terms, observed, weight):
        def image(totals, inputs):
            where, slots, on, observed, weight = inputs
            tangents = seeds * free[where][None, :].astype(phi.dtype)  # known entries: none
            local_terms = model.light_terms(terms, slots)

            if model.lights_linear:
                value, jac = _linear_in_lights(model, parts, phi[where], tangents,
                                               local_terms, on, width)
            else:
                def shade(v):
                    return model.shade(model.from_vector(v, width), local_terms, on[None])[0]

                value, linear = jax.linearize(shade, phi[where])
                jac = jax.vmap(linear)(tangents)  # (groups, pixels, 3)
            root = jnp.sqrt(weight)
            jac = jac * root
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
    return sum_blocks(block, size, (data.terms, 0), (data.observed, 1), (data.weight, 1),
                      chunk=_data.CHUNK // LINEAR_SHARE if model.lights_linear else None)


def respond(model, params, terms, lights_on):
    """`shade` of a model linear in its lights (`lights_linear`), from its
    `light_response`: `Ia * ambient + sum_k lights_on_k IL_k * per_light_k`."""
    ambient, per_light = model.light_response(params, terms)
    weights = lights_on[:, :, None] * params.IL[None]  # images, lights, 3
    return params.Ia * ambient + jnp.einsum("pkc,ikc->ipc", per_light, weights)


def _local_parts(model, groups: np.ndarray, width: int, data: ModelData):
    """For the lights-linear path: `(material, ia, il)`. `material` lists, per tangent
    group that moves a material entry (one that is neither Ia nor IL) and a free one, `(group,
    field, seed)`: the field it moves and the tangent of that field, 1 at its free entries
    (static: a material entry is the same parameter in every image). `ia` `(3,)` and `il`
    `(width, 3)` are the local entries of Ia and IL, in `local_index`'s order."""
    free = np.asarray(data.free)
    sizes = [width * 3 if f == "IL" else model.index(f, data.num_lights).size
             for f in model.fields()]
    starts = np.cumsum([0, *sizes])
    at = dict(zip(model.fields(), starts[:-1]))
    material = []
    for g, entries in enumerate(groups):
        field = next(f for f in reversed(model.fields()) if at[f] <= entries[0])
        if field in ("Ia", "IL"):
            continue
        where = model.index(field, data.num_lights)
        seed = np.zeros(where.shape)
        seed.reshape(-1)[np.unique(entries) - at[field]] = 1
        seed *= free[where]
        if seed.any():
            material.append((g, field, seed))
    ia = at["Ia"] + np.arange(3)
    il = at["IL"] + np.arange(width * 3).reshape(width, 3)
    return material, ia, il


def _linear_in_lights(model, parts, v, tangents, terms, on, width: int):
    """`(value (pixels, 3), jac (groups, pixels, 3))` of one image, for a model whose colour
    is `Ia * ambient + sum_k on_k IL_k * per_light_k` with `ambient` and `per_light` free of
    Ia and IL. Along Ia the colour moves by `ambient`, along IL_k by `on_k per_light_k`;
    each material tangent is carried through `light_response` (forward mode) by a JVP of its
    own field alone, so that it costs only the operations that field reaches (GGX's base
    colour reaches no lobe, its ra only the ambient term)."""
    material, ia, il = parts
    params = model.from_vector(v, width)
    response = lambda p: model.light_response(p, terms)  # noqa: E731
    ambient, per_light = response(params)
    weights = on[:, None] * params.IL  # lights, 3
    ambient = jnp.broadcast_to(ambient, per_light[:, 0].shape)
    value = _colour(params.Ia, ambient, per_light, weights)
    jac = (tangents[:, ia][:, None, :] * ambient[None]
           + jnp.einsum("gkc,pkc->gpc", tangents[:, il] * on[None, :, None], per_light))
    for g, field, seed in material:
        def moved(x, field=field):
            return response(eqx.tree_at(lambda p: getattr(p, field), params, x))

        _, (d_ambient, d_light) = jax.jvp(moved, (getattr(params, field),),
                                          (jnp.asarray(seed, v.dtype),))
        jac = jac.at[g].add(_colour(params.Ia, d_ambient, d_light, weights))
    return value, jac


def _colour(ia, ambient, per_light, weights):
    """One image's `Ia * ambient + sum_k weights_k * per_light_k` `(pixels, 3)` (linear in
    the factors, so also their derivative from the factors' derivatives)."""
    return ia * ambient + jnp.einsum("pkc,kc->pc", per_light, weights)


class NormalEquations(eqx.Module):
    """`model.normal_equations` as a hashable callable (what the solver path takes), with
    the data's tied entries folded in (`phongfit._data.fold_ties`); for data grouped by
    view, the sum of each view's (`phongfit._data.sum_views`)."""

    model: eqx.Module

    def __call__(self, phi, data: ModelData):
        jtj, jtr, ssr = sum_views(lambda view: self.model.normal_equations(phi, view), data)
        return (*fold_ties(jtj, jtr, data), ssr)

    def lights_only(self, phi, data: ModelData):
        """As a call, but with the rows and columns of every parameter other than Ia and IL
        0, without carrying the material's tangents through the shading (a `lights_linear`
        model's; `phongfit._project`)."""
        jtj, jtr, ssr = sum_views(lambda view: blockwise_normal_equations(
            self.model, phi, view, lights_only=True), data)
        return (*fold_ties(jtj, jtr, data), ssr)
