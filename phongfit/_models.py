"""The reflectance models of the Phong family that phongfit renders and fits.

All share the spec's structure `I = Ia ra + sum_k IL_k (rd max(L.N, 0) + rs n(h) c_k^h)` and
differ in the lobe's cosine c and its normalisation n(h):

- `"phong"` (the dataset format's model): c = max(R.V, 0), n = 1.
- `"blinn-phong"`: c = max(N.H, 0) with the half vector H = normalize(L + V), n = 1.
- `"normalized-phong"`: c = max(R.V, 0), n = (h + 2) / (2 pi), the factor that makes the lobe
  conserve energy (Lewis, "Making Shaders More Physically Plausible", 1994).

The specular term is 0 where L.N <= 0, in every model.
"""

from __future__ import annotations

import jax.numpy as jnp

from ._errors import InputError

LOBES = ("phong", "blinn-phong", "normalized-phong")


def check_model(name: str) -> str:
    if name not in LOBES:
        raise InputError(f"unknown model {name!r}; choose one of {', '.join(LOBES)}",
                         field="model")
    return name


def lobe_cosine(model: str, light_dir, normal, view, n_dot_l):
    """The cosine raised to h, per pixel and light: R.V or N.H."""
    if model == "blinn-phong":
        half = light_dir + view[:, None, :]
        length = jnp.linalg.norm(half, axis=-1)
        safe = jnp.where(length > 0, length, 1)
        return jnp.where(length > 0, jnp.einsum("pkc,pc->pk", half, normal) / safe, 0)
    reflect = 2 * n_dot_l[..., None] * normal[:, None, :] - light_dir
    return jnp.einsum("pkc,pc->pk", reflect, view)


def log_normalization(model: str, h):
    """`(log n(h), d log n / dh)` of the lobe's normalisation."""
    if model == "normalized-phong":
        return jnp.log((h + 2) / (2 * jnp.pi)), 1 / (h + 2)
    return jnp.zeros_like(h), jnp.zeros_like(h)
