"""The fit's data and its sufficient statistics.

The model is linear in a small coefficient vector per image and channel,

    I[i, p, c] = u_p(h) . coef[i, c],   u_p = [1, d_p, s_p(h), s_p(h) log b_p],

with d and s the diffuse and specular factors of each light, and
`coef[i, c] = [Ia ra, on_i IL rd, on_i IL rs, 0]`. The last block of u is dI/dh up to the
factor `on_i IL rs`. So one pass over the pixels gives the Gram matrices `sum_p w u u^T` per
image and channel, and from them the exact Gauss-Newton quantities J^T J and J^T r of the full
residual vector, for about the cost of one render.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp

from ._custom_types import LightsOn, Observed, ParamVector, Weight
from ._geometry import ShadingGeometry
from ._params import H_INDEX, from_vector


class FitData(eqx.Module):
    """Everything a fit reads, with the known/free pattern of the parameters.

    - `observed[i, p, c]`: linear observed values at the geometry's pixels.
    - `weight[i, p, c]`: least-squares weight of each value (0 leaves it out); its last
      axis has length 1 where every channel of a pixel has the same weight, which makes the
      Gram matrices three times cheaper.
    - `lights_on[i, k]`: 1 where light k is on in image i.
    - `known`: the physical parameter vector; entries that are free hold a placeholder.
    - `free`: which entries of the parameter vector are fitted (static).
    """

    geometry: ShadingGeometry
    observed: Observed
    weight: Weight
    lights_on: LightsOn
    known: ParamVector
    free: tuple[bool, ...] = eqx.field(static=True)

    @property
    def num_lights(self) -> int:
        return self.lights_on.shape[1]


def features(geometry: ShadingGeometry, h) -> jax.Array:
    """`u_p(h)`, shape `(pixels, 1 + 3M)`."""
    specular = geometry.specular(h)
    ones = jnp.ones_like(specular[:, :1])
    return jnp.concatenate([ones, geometry.diffuse, specular, geometry.specular_dh(h)],
                           axis=1)


def coefficients(phi: ParamVector, lights_on: LightsOn) -> jax.Array:
    """`coef[i, c]`, shape `(images, 3, 1 + 3M)`."""
    params = from_vector(phi)
    on = lights_on[:, :, None]
    diffuse = jnp.swapaxes(on * params.IL * params.rd, 1, 2)
    specular = jnp.swapaxes(on * params.IL * params.rs, 1, 2)
    ambient = jnp.broadcast_to((params.Ia * params.ra)[None, :, None], (on.shape[0], 3, 1))
    return jnp.concatenate([ambient, diffuse, specular, jnp.zeros_like(specular)], axis=-1)


def coefficient_jacobian(phi: ParamVector, lights_on: LightsOn) -> jax.Array:
    """`d I[i, p, c] / d phi_j = u_p . C[i, c, :, j]`: shape `(images, 3, 1 + 3M, params)`."""
    jac = jax.jacfwd(coefficients)(phi, lights_on)
    num_lights = lights_on.shape[1]
    # h enters only through u; its column picks the dI/dh block of u.
    by_h = jnp.roll(coefficients(phi, lights_on), num_lights, axis=-1)
    by_h = by_h.at[..., : 1 + 2 * num_lights].set(0)
    return jac.at[..., H_INDEX].set(by_h)


def channel_grams(weight, u):
    """`sum_p weight[i, p, c] u_p u_p^T`, shape `(images, 3, A, A)`."""
    gram = jnp.einsum("ipc,pa,pb->icab", weight, u, u)
    return jnp.broadcast_to(gram, (gram.shape[0], 3, *gram.shape[2:]))


def model(phi: ParamVector, data: FitData) -> jax.Array:
    """The rendered values at the data's pixels, `(images, pixels, 3)`."""
    u = features(data.geometry, phi[H_INDEX])
    return jnp.einsum("pa,ica->ipc", u, coefficients(phi, data.lights_on))


def normal_equations(phi: ParamVector, data: FitData):
    """`(J^T J, J^T r, r^T W r)` of the weighted residual `model - observed`, with J taken
    with respect to every physical parameter."""
    u = features(data.geometry, phi[H_INDEX])
    coef = coefficients(phi, data.lights_on)
    residual = jnp.einsum("pa,ica->ipc", u, coef) - data.observed
    weighted = data.weight * residual
    ssr = jnp.sum(weighted * residual)
    gram = channel_grams(data.weight, u)
    by_u = jnp.einsum("ipc,pa->ica", weighted, u)
    jac = coefficient_jacobian(phi, data.lights_on)
    jtj = jnp.einsum("icaj,icab,icbk->jk", jac, gram, jac)
    jtr = jnp.einsum("icaj,ica->j", jac, by_u)
    return jtj, jtr, ssr
