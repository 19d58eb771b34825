"""Unit vectors at a list of pixels, shared by the models' `terms`."""

from __future__ import annotations

from .._scene import Scene, light_attenuation, light_directions


def directions(scene: Scene, index):
    """`(normal, view, light, visibility)` at the flat pixel `index`: N and V `(pixels, 3)`,
    L toward each light `(pixels, lights, 3)` and what multiplies each light `(pixels,
    lights)`: the visibility (1 where the G-buffer has none) times any falloff."""
    gbuffer = scene.gbuffer
    flat = lambda a: a.reshape(-1, a.shape[-1])[index]  # noqa: E731
    position, normal = flat(gbuffer.position), flat(gbuffer.normal)
    view = scene.camera.view(position, index)
    light = light_directions(scene, position)
    visibility = light_attenuation(scene, position, None if gbuffer.visibility is None
                                   else flat(gbuffer.visibility))
    return normal, view, light, visibility
