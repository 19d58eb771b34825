"""`render`: any model's parameters over a scene's G-buffer."""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp

from ._custom_types import ImageHW
from ._errors import InputError
from ._scene import Scene, lights_on_vector
from .models import get_model, model_of


@eqx.filter_jit
def _render(model, params, scene: Scene, lights_on, albedo=None) -> ImageHW:
    height, width = scene.gbuffer.shape
    valid = scene.gbuffer.mask.reshape(-1)
    terms = model.terms(scene, jnp.arange(height * width), valid)
    if albedo is not None:  # the per-pixel colour in place of the global one
        params = eqx.tree_at(lambda p: getattr(p, model.texture), params,
                             albedo.reshape(-1, 3))
    colour = model.shade(params, terms, lights_on[None])[0]
    return jnp.where(valid[:, None], colour, 0).reshape(height, width, 3)


def render(params, scene: Scene, *, model: str | None = None, lights=None,
           albedo=None) -> ImageHW:
    """Render a reflectance model over the scene's G-buffer.

    **Arguments:**

    - `params`: the material and light intensities, one of the models' parameter pytrees
      (`PhongParams`, `StraussParams`, `GGXParams`), one intensity per light.
    - `scene`: camera, lights and G-buffer.
    - `model`: one of `phongfit.MODELS`; by default the model the parameters belong to
      (`PhongParams`: `"phong"`, the dataset format's; `"blinn-phong"` and
      `"normalized-phong"` take `PhongParams` too).
    - `lights`: indices of the lights that are on (default: all of them).
    - `albedo`: optional `(H, W, 3)` diffuse texture, in place of the global diffuse colour
      (`rd`); for the models whose diffuse term is linear in it.

    **Returns:** the linear `(H, W, 3)` image; 0 outside the mask.
    """
    spec = model_of(params) if model is None else get_model(model)
    if spec is None or not isinstance(params, spec.params_type):
        raise InputError(f"{type(params).__name__} are not parameters of the "
                         f"{model or 'any'} model", field="params")
    if params.IL.shape[0] != scene.num_lights:
        raise InputError(f"params have {params.IL.shape[0]} light intensities, the scene has "
                         f"{scene.num_lights} lights", field="IL")
    on = lights_on_vector(lights, scene.num_lights)
    if albedo is not None:
        if spec.texture is None:
            raise InputError(f"the {spec.name} model takes no albedo texture: none of its "
                             "colours can be a per-pixel map", field="albedo")
        # jnp, not np: the albedo may be a tracer (the render is differentiable in it too).
        albedo = jnp.asarray(albedo, params.IL.dtype)
        if albedo.shape != (*scene.gbuffer.shape, 3):
            raise InputError(f"expected shape {(*scene.gbuffer.shape, 3)}, got {albedo.shape}",
                             field="albedo")
    return _render(spec, params, scene, jnp.asarray(on, dtype=params.IL.dtype), albedo)
