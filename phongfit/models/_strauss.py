"""Strauss (1990) through the protocol: the model that can make metals. The shading and its
constants are in `phongfit._strauss`; this module says how to fit it.

The start uses what is linear: for fixed smoothness s, metalness m and transparency t the
model is linear, per channel, in x = [Ia c, IL_k c, IL_k] with features
u = [rd, N.L d rd + lobe rj m (1 - F), lobe rj (1 - m (1 - F))] per pixel and light, the
structure of the Phong start, so the same per-channel linear solve applies.
"""

from __future__ import annotations

from typing import ClassVar

import jax
import jax.numpy as jnp
import numpy as np

from .._scene import Scene
from .._start import golden_section, linear_fit
from .._strauss import (
    StraussGeometry,
    StraussParams,
    reflectivity,
    strauss_geometry,
    strauss_response,
)
from ._base import POSITIVE, UNIT, AbstractReflectanceModel
from ._linear_start import lights_and_colour
from ._normal import ModelData, respond

GRID_S = (0.2, 0.45, 0.65, 0.78, 0.86, 0.91, 0.95)  # exponents 3.75 to 60
GRID_M = (0.0, 0.3, 0.6, 0.9)
GOLDEN_S_STEPS = 12


class Strauss(AbstractReflectanceModel):
    """Strauss's colour c, smoothness s, metalness m and transparency t (0, opaque, unless
    freed), with Ia and IL. No combination is structurally unidentifiable: the white part of
    the specular colour separates IL from c, and the diffuse term c from Ia."""

    name: ClassVar[str] = "strauss"
    params_type: ClassVar[type] = StraussParams
    channel_separable: ClassVar[bool] = True
    lights_linear: ClassVar[bool] = True
    ranges: ClassVar[dict[str, str]] = {"c": UNIT, "s": UNIT, "m": UNIT, "t": UNIT,
                                        "Ia": POSITIVE, "IL": POSITIVE}
    defaults: ClassVar[dict] = {"t": 0.0}
    simpler: ClassVar[str | None] = "phong"
    light_fields: ClassVar[tuple[str, ...]] = ("n_dot_l", "spec_weight", "log_rv",
                                               "held_incidence")
    highlight_fields: ClassVar[tuple[str, ...]] = ("s", "m")

    def terms(self, scene: Scene, index, valid) -> StraussGeometry:
        return strauss_geometry(scene, index, valid)

    def shade(self, params: StraussParams, terms: StraussGeometry, lights_on):
        return respond(self, params, terms, lights_on)

    def light_response(self, params: StraussParams, terms: StraussGeometry):
        return strauss_response(params, terms)

    def highlight(self, terms: StraussGeometry):
        return terms.spec_weight.astype(terms.log_rv.dtype), terms.log_rv

    def starts(self, data: ModelData, search: ModelData | None = None):
        """One start per metalness of the grid: the smoothness of least linear-fit residual
        on `search` (grid, then golden section in the log of the exponent 3 / (1 - s)),
        factored from the linear fit on `data`. The
        linear fit tells s well (it sets the lobe's width) but m hardly (the IL, free per
        channel, absorb most of the highlight's colour), so every m is kept as a start."""
        num_lights = data.num_lights
        free = self.split(np.asarray(data.free), num_lights)
        known = self.split(data.known, num_lights)
        t = jnp.where(free["t"], 0.05, known["t"])
        grid = jnp.asarray(GRID_S, data.known.dtype)
        search = data if search is None else search

        def for_metalness(m):
            if free["s"]:
                ssr = jax.lax.map(lambda s: _linear_fit(search, s, m, t)[1], grid)
                best = jnp.argmin(ssr)
                low = _log_exponent(grid[jnp.maximum(best - 1, 0)])
                high = _log_exponent(grid[jnp.minimum(best + 1, grid.size - 1)])
                cost = lambda e: _linear_fit(search, _smoothness(e), m, t)[1]  # noqa: E731
                s = _smoothness(golden_section(cost, low, high, GOLDEN_S_STEPS)[0])
            else:
                s = known["s"]
            x, _, gram = _linear_fit(data, s, m, t, with_gram=True)
            return self._factor(x, gram, s, m, t, data, free, known)

        metalness = GRID_M if free["m"] else (known["m"],)
        return jax.lax.map(for_metalness, jnp.asarray(metalness, data.known.dtype))

    def _factor(self, x, gram, s, m, t, data: ModelData, free: dict, known: dict):
        """The physical vector from the linear solution `x` (3, 1 + 2M) at (s, m, t), whose
        features have the Gram matrices `gram`."""
        # a floor on Ia from the ambient term, not from every coefficient: noise can make a
        # light's two nearly proportional ones large
        floor = 1e-3 * jnp.maximum(jnp.max(jnp.abs(x[:, 0])), jnp.max(jnp.abs(data.observed)))
        lights, colour = lights_and_colour(x, data, free["IL"], known["IL"], gram)
        colour = jnp.where(jnp.asarray(free["c"]), jnp.clip(colour, 0.02, 0.98), known["c"])
        ambient = jnp.where(jnp.asarray(free["Ia"]), jnp.maximum(x[:, 0] / colour, floor),
                            known["Ia"])
        return jnp.concatenate([colour, jnp.stack([s, m, t]), ambient, lights.reshape(-1)])


def _linear_fit(data: ModelData, s, m, t, *, with_gram: bool = False):
    rd, d, fresnel, lobe = reflectivity(data.terms, s, m, t)
    metal = m * (1 - fresnel)
    tinted = data.terms.n_dot_l * d * rd + lobe * metal
    return linear_fit(data, jnp.broadcast_to(rd, tinted[:, :1].shape),
                      [tinted, lobe * (1 - metal)], with_gram=with_gram)


def _log_exponent(s):
    return jnp.log(3 / (1 - s))


def _smoothness(log_exponent):
    return 1 - 3 / jnp.exp(log_exponent)
