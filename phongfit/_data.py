"""What a fit reads (`ModelData`), and the light slots that keep its cost linear in the
lights that are on: image i sees only the lights `slots[i]` (padded with weight 0), so every
per-image quantity has `L` = the most lights on in one image, not all `M` lights."""

from __future__ import annotations

import equinox as eqx
import jax
import numpy as np

from ._custom_types import LightsOn, Observed, ParamVector, Weight


class ModelData(eqx.Module):
    """Everything a fit reads, with the known/free pattern of the parameters.

    - `terms`: the model's per-pixel, per-light geometric terms (`ShadingGeometry` for the
      Phong family), pixels first.
    - `observed[i, p, c]`: linear observed values at the terms' pixels.
    - `weight[i, p, c]`: least-squares weight of each value (0 leaves it out); its last
      axis has length 1 where every channel of a pixel has the same weight, which makes the
      Gram matrices three times cheaper.
    - `lights_on[i, k]`: 1 where light k is on in image i.
    - `slots[i, j]`, `slot_weight[i, j]`: the lights on in image i and their `lights_on`
      values (`light_slots`); padding has weight 0.
    - `known`: the physical parameter vector; entries that are free hold a placeholder.
    - `free`: which entries of the parameter vector are fitted (static).
    """

    terms: object
    observed: Observed
    weight: Weight
    lights_on: LightsOn
    slots: jax.Array
    slot_weight: jax.Array
    known: ParamVector
    free: tuple[bool, ...] = eqx.field(static=True)

    @property
    def num_lights(self) -> int:
        return self.lights_on.shape[1]

    @property
    def geometry(self):
        """The terms, by the name the Phong family's code gives them."""
        return self.terms


def light_slots(lights_on: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """`(slots, weight)`, each `(images, L)`: per image the indices of the lights on (in
    order) and their values, padded with light 0 at weight 0; L >= 1 is the most lights on
    in any one image."""
    lights_on = np.asarray(lights_on)
    on = lights_on != 0
    width = max(1, int(on.sum(axis=1).max(initial=0)))
    slots = np.zeros((lights_on.shape[0], width), np.int32)
    weight = np.zeros((lights_on.shape[0], width))
    for i, row in enumerate(on):
        lit = np.flatnonzero(row)
        slots[i, : lit.size] = lit
        weight[i, : lit.size] = lights_on[i, lit]
    return slots, weight
