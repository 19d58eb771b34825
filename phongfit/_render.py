"""The Phong renderer."""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
import numpy as np

from ._custom_types import ImageHW, LightsOn
from ._errors import InputError
from ._geometry import ShadingGeometry, geometry_at
from ._models import check_model
from ._params import PhongParams
from ._scene import Scene


def shade(params: PhongParams, geometry: ShadingGeometry, lights_on: LightsOn, albedo=None):
    """Colours of the geometry's pixels, one image per row of `lights_on` (images, lights),
    as `(images, pixels, 3)`; `albedo` `(pixels, 3)`, if given, replaces the global rd."""
    weights = lights_on[:, :, None] * params.IL[None]  # images, lights, 3
    diffuse = jnp.einsum("pk,ikc->ipc", geometry.diffuse, weights)
    specular = jnp.einsum("pk,ikc->ipc", geometry.specular(params.h), weights)
    rd = params.rd if albedo is None else albedo
    return params.Ia * params.ra + rd * diffuse + params.rs * specular


def lights_on_vector(lights, num_lights: int) -> np.ndarray:
    """A 0/1 vector of the lights that are on, from indices (None: all)."""
    on = np.zeros(num_lights)
    if lights is None:
        on[:] = 1
        return on
    for k in lights:
        if not isinstance(k, int | np.integer) or isinstance(k, bool) or not 0 <= k < num_lights:
            raise InputError(f"light index {k!r} is out of range: the scene has {num_lights} "
                             f"lights (0 to {num_lights - 1})", field="lights")
        on[k] = 1
    return on


@eqx.filter_jit
def _render(params: PhongParams, scene: Scene, lights_on, model: str = "phong",
            albedo=None) -> ImageHW:
    height, width = scene.gbuffer.shape
    everywhere = jnp.arange(height * width)
    geometry = geometry_at(scene, everywhere, scene.gbuffer.mask.reshape(-1), model)
    flat_albedo = None if albedo is None else albedo.reshape(-1, 3)
    colour = shade(params, geometry, lights_on[None], flat_albedo)[0]
    colour = jnp.where(geometry.valid[:, None], colour, 0)
    return colour.reshape(height, width, 3)


def render(params: PhongParams, scene: Scene, *, lights=None, model: str = "phong",
           albedo=None) -> ImageHW:
    """Render the Phong model (or another of `phongfit.MODELS`) over the scene's G-buffer.

    **Arguments:**

    - `params`: the material and light intensities (`PhongParams`, one intensity per light).
    - `scene`: camera, lights and G-buffer.
    - `lights`: indices of the lights that are on (default: all of them).
    - `model`: `"phong"` (the default, the dataset format's), `"blinn-phong"` or
      `"normalized-phong"`.
    - `albedo`: optional `(H, W, 3)` diffuse texture, used in place of `params.rd`.

    **Returns:** the linear `(H, W, 3)` image; 0 outside the mask.
    """
    if params.num_lights != scene.num_lights:
        raise InputError(f"params have {params.num_lights} light intensities, the scene has "
                         f"{scene.num_lights} lights", field="IL")
    on = lights_on_vector(lights, scene.num_lights)
    if albedo is not None:
        # jnp, not np: the albedo may be a tracer (the render is differentiable in it too).
        albedo = jnp.asarray(albedo, params.IL.dtype)
        if albedo.shape != (*scene.gbuffer.shape, 3):
            raise InputError(f"expected shape {(*scene.gbuffer.shape, 3)}, got {albedo.shape}",
                             field="albedo")
    return _render(params, scene, jnp.asarray(on, dtype=params.IL.dtype), check_model(model),
                   albedo)
