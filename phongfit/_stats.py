"""The Phong family's sufficient statistics.

The model is linear in a small coefficient vector per image and channel,

    I[i, p, c] = u_ip(h) . coef[i, c],   u_ip = [1, d_pk, s_pk(h), s_pk(h) log b_pk],

for the lights k in image i's slots (`phongfit._data.light_slots`: the lights on in it), with
d and s the diffuse and specular factors of each light, and
`coef[i, c] = [Ia ra, w_ik IL_k rd, w_ik IL_k rs, 0]`. The last block of u is dI/dh up to the
factor `w_ik IL_k rs`. So one pass over the pixels gives the Gram matrices `sum_p w u u^T` per
image and channel, of size (1 + 3L)^2 with L the most lights on in one image, and from them
the exact Gauss-Newton quantities J^T J and J^T r of the full residual vector: per image over
its local parameters (the material and the IL of its lights), added into the global ones. A
step costs about one render of every image, whatever the number of lights of the scene.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from ._data import CHUNK, ModelData, sum_blocks
from ._geometry import ShadingGeometry
from ._params import H_INDEX

MATERIAL = 13  # ra, rd, rs, h, Ia: the entries before the first IL
# Pixel-images per block of the pass over the pixels: a block's features (1 + 3L columns per
# image) stay a few MB, and one 256x256 image is one block.
BLOCK_VALUES = 4 * CHUNK


def features(geometry: ShadingGeometry, h) -> jax.Array:
    """`u_p(h)` over every light, shape `(pixels, 1 + 3M)`."""
    specular = geometry.specular(h)
    ones = jnp.ones_like(specular[:, :1])
    return jnp.concatenate([ones, geometry.diffuse, specular, geometry.specular_dh(h)],
                           axis=1)


def local_features(u, data: ModelData) -> jax.Array:
    """The features each image sees, `(images, pixels, 1 + B L)`, from `u` `(pixels, 1 + B M)`
    (a column of ones, then B blocks of one column per light)."""
    num_lights = data.num_lights
    blocks = (u.shape[1] - 1) // num_lights
    slots = data.slots
    columns = jnp.concatenate([jnp.zeros_like(slots[:, :1])]
                              + [1 + b * num_lights + slots for b in range(blocks)], axis=1)
    return jnp.moveaxis(u[:, columns], 1, 0)


def local_index(data: ModelData) -> jax.Array:
    """Per image, where its local parameters `[ra, rd, rs, h, Ia, IL of its slots]` sit in the
    flat vector, `(images, 13 + 3L)`."""
    images = data.slots.shape[0]
    slots = data.slots
    lights = (MATERIAL + 3 * slots[..., None] + jnp.arange(3, dtype=slots.dtype)).reshape(
        images, -1)
    material = jnp.broadcast_to(jnp.arange(MATERIAL, dtype=slots.dtype), (images, MATERIAL))
    return jnp.concatenate([material, lights], axis=1)


def _coefficients(q, weight):
    """`coef[c]` `(3, 1 + 3L)` of one image from its local parameters `q` and slot weights."""
    ra, rd, rs, ia = q[0:3], q[3:6], q[6:9], q[10:13]
    lights = q[MATERIAL:].reshape(-1, 3) * weight[:, None]
    return jnp.concatenate([(ia * ra)[:, None], (lights * rd).T, (lights * rs).T,
                            jnp.zeros_like(lights.T)], axis=1)


def _jacobian(q, weight):
    """`d coef[c, a] / d q_j`, `(3, 1 + 3L, 13 + 3L)`. h enters only through u; its column
    picks the dI/dh block of u, whose coefficient is the specular one."""
    jac = jax.jacfwd(_coefficients)(q, weight)
    width = weight.shape[0]
    by_h = jnp.roll(_coefficients(q, weight), width, axis=-1)
    by_h = by_h.at[:, : 1 + 2 * width].set(0)
    return jac.at[..., H_INDEX].set(by_h)


def channel_grams(weight, u):
    """`sum_p weight[i, p, c] u_p u_p^T`, shape `(images, 3, A, A)`, for features shared by
    every image `(pixels, A)` or one set per image `(images, pixels, A)`."""
    spec = "ipc,pa,pb->icab" if u.ndim == 2 else "ipc,ipa,ipb->icab"
    gram = jnp.einsum(spec, weight, u, u)
    return jnp.broadcast_to(gram, (gram.shape[0], 3, *gram.shape[2:]))


def model(phi, data: ModelData) -> jax.Array:
    """The rendered values at the data's pixels, `(images, pixels, 3)`."""
    u = local_features(features(data.geometry, phi[H_INDEX]), data)
    coef = jax.vmap(_coefficients)(phi[local_index(data)], data.slot_weight)
    return jnp.einsum("ipa,ica->ipc", u, coef)


def normal_equations(phi, data: ModelData):
    """`(J^T J, J^T r, r^T W r)` of the weighted residual `model - observed`, with J taken
    with respect to every physical parameter. The pass over the pixels is made a block of
    pixels at a time (`sum_blocks`, `BLOCK_VALUES` pixel-images), so that its memory is one
    block's features, not every pixel's."""
    index = local_index(data)
    q = phi[index]
    coef = jax.vmap(_coefficients)(q, data.slot_weight)

    def block(geometry, observed, weight):
        u = local_features(features(geometry, phi[H_INDEX]), data)
        residual = jnp.einsum("ipa,ica->ipc", u, coef) - observed
        weighted = weight * residual
        return (channel_grams(weight, u), jnp.einsum("ipc,ipa->ica", weighted, u),
                jnp.sum(weighted * residual))

    images = index.shape[0]
    gram, by_u, ssr = sum_blocks(block, data.observed.shape[1], (data.geometry, 0),
                                 (data.observed, 1), (data.weight, 1),
                                 chunk=max(BLOCK_VALUES // images, 64))
    jac = jax.vmap(_jacobian)(q, data.slot_weight)
    local_jtj = jnp.einsum("icaj,icab,icbk->ijk", jac, gram, jac)
    local_jtr = jnp.einsum("icaj,ica->ij", jac, by_u)
    jtj = jnp.zeros((phi.size, phi.size), phi.dtype).at[index[:, :, None],
                                                         index[:, None, :]].add(local_jtj)
    jtr = jnp.zeros(phi.size, phi.dtype).at[index].add(local_jtr)
    return jtj, jtr, ssr
