"""Per-pixel, per-light geometric terms of the Phong model.

Geometry is known and fixed, so a fit computes these once per scene and every solver step
reuses them: the model is then a few multiply-adds and one `exp` per pixel and light.
"""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
import numpy as np

from ._custom_types import PixelIndex, PixelLights, PixelMask, Points
from ._models import check_model, lobe_cosine, log_normalization
from ._scene import Scene, falling_lights, light_attenuation, light_directions


class ShadingGeometry(eqx.Module):
    """The geometric factors of the model for a list of pixels.

    For pixel p and light k, with vis the visibility:

    - `diffuse[p, k]` = vis * max(L.N, 0);
    - `spec_weight[p, k]` = vis where L.N > 0 and R.V > 0, else 0 (bool where vis is 1
      everywhere, as with no visibility map and no falloff: an eighth of the bytes);
    - `log_base[p, k]` = log(c) where `spec_weight` > 0, else 0, with c the lobe's cosine
      (R.V for Phong, N.H for Blinn-Phong: see `phongfit._models`),

    so that the specular factor is `spec_weight * n(h) * exp(h * log_base)`: finite, with
    finite derivatives in h, everywhere (the double-`where` is applied here, once).
    `index` holds each pixel's flat index into the image; `valid` is False on padding;
    `model` names the reflectance model.
    """

    diffuse: PixelLights
    spec_weight: PixelLights
    log_base: PixelLights
    index: PixelIndex
    valid: PixelMask
    model: str = eqx.field(static=True, default="phong")

    def specular(self, h) -> PixelLights:
        log_norm, _ = log_normalization(self.model, h)
        return self.weights * jnp.exp(h * self.log_base + log_norm)

    @property
    def weights(self) -> PixelLights:
        """`spec_weight` in the terms' float type (a bool `spec_weight` as 0 and 1)."""
        return self.spec_weight.astype(self.log_base.dtype)

    def specular_dh(self, h) -> PixelLights:
        """d specular / dh."""
        _, dlog_norm = log_normalization(self.model, h)
        return self.specular(h) * (self.log_base + dlog_norm)


def pixel_terms(scene: Scene, index, position: Points, normal: Points, visibility,
                model: str = "phong") -> tuple:
    """(diffuse, spec_weight, log_base) for the flat pixels `index`, at `position` with
    `normal`."""
    view = scene.camera.view(position, index)
    light_dir = light_directions(scene, position)  # pixels, lights, 3
    n_dot_l = jnp.einsum("pkc,pc->pk", light_dir, normal)
    r_dot_v = lobe_cosine(model, light_dir, normal, view, n_dot_l)
    lit = n_dot_l > 0
    highlight = lit & (r_dot_v > 0)
    vis = light_attenuation(scene, position, visibility)
    diffuse = vis * jnp.where(lit, n_dot_l, 0)
    # vis is 1 everywhere without a visibility map or falloff: then the weight is bool
    unit = visibility is None and not falling_lights(scene)
    spec_weight = highlight if unit else jnp.where(highlight, vis, 0)
    log_base = jnp.where(highlight, jnp.log(jnp.where(highlight, r_dot_v, 1)), 0)
    return diffuse, spec_weight, log_base


def padded_size(count: int) -> int:
    """Round a pixel count up to a multiple of 2^(k-2) (so 2^k, 1.25 2^k, 1.5 2^k, ...), so
    that masks of similar size share one compiled fit; at most a fifth is padding."""
    if count <= 64:
        return 64
    step = 1 << max(int(count - 1).bit_length() - 3, 0)
    return -(-count // step) * step


def geometry_at(scene: Scene, index, valid, model: str = "phong") -> ShadingGeometry:
    """The terms at flat pixel `index` (zeroed where `valid` is False)."""
    gbuffer = scene.gbuffer
    flat = lambda a: a.reshape(-1, a.shape[-1])[index]  # noqa: E731
    vis = None if gbuffer.visibility is None else flat(gbuffer.visibility)
    diffuse, spec_weight, log_base = pixel_terms(
        scene, index, flat(gbuffer.position), flat(gbuffer.normal), vis, model
    )
    keep = lambda a: jnp.where(valid[:, None], a, jnp.zeros((), a.dtype))  # noqa: E731
    return ShadingGeometry(keep(diffuse), keep(spec_weight), keep(log_base), index, valid, model)


def shading_geometry(scene: Scene, pixels: np.ndarray | None = None, *,
                     model: str = "phong") -> ShadingGeometry:
    """The geometric terms of `model` for the masked pixels (or the flat pixel indices
    `pixels`), padded to a bucketed size."""
    mask = np.asarray(scene.gbuffer.mask)
    index = np.flatnonzero(mask) if pixels is None else np.asarray(pixels)
    size = padded_size(index.size)
    padded = np.zeros(size, dtype=np.int32)
    padded[: index.size] = index
    valid = np.arange(size) < index.size
    return _geometry_jit(scene, jnp.asarray(padded), jnp.asarray(valid), check_model(model))


_geometry_jit = eqx.filter_jit(geometry_at)


def take_pixels(geometry: ShadingGeometry, take, valid) -> ShadingGeometry:
    """The geometry at rows `take` of its pixel list (`valid` False marks padding)."""
    pick = lambda a: jnp.where(valid[:, None], a[take], jnp.zeros((), a.dtype))  # noqa: E731
    return ShadingGeometry(pick(geometry.diffuse), pick(geometry.spec_weight),
                           pick(geometry.log_base), geometry.index[take], valid, geometry.model)
