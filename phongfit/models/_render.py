"""Rendering any model of the protocol over a scene's G-buffer."""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp

from .._render import lights_on_vector
from .._scene import Scene


@eqx.filter_jit
def _render(model, params, scene, lights_on):
    height, width = scene.gbuffer.shape
    valid = scene.gbuffer.mask.reshape(-1)
    terms = model.terms(scene, jnp.arange(height * width), valid)
    colour = model.shade(params, terms, lights_on[None])[0]
    return jnp.where(valid[:, None], colour, 0).reshape(height, width, 3)


def render_model(params, scene: Scene, *, model: str, lights=None):
    """Render a protocol model over the scene's G-buffer: a linear `(H, W, 3)` image."""
    from . import get_model

    spec = get_model(model)
    on = lights_on_vector(lights, scene.num_lights)
    return _render(spec, params, scene, jnp.asarray(on, params.IL.dtype))
