"""The Phong family through the protocol: phong, blinn-phong and normalized-phong (see
`phongfit._models` for how their lobes differ).

    I = Ia ra + sum_k IL_k (rd max(L.N, 0) + rs n(h) c_k^h)

The model is linear in `ra`, `rd`, `rs`, `Ia` and `IL` once h is fixed, so it overrides the
default normal equations with its sufficient statistics (`phongfit._stats`: per image and
channel a Gram matrix of the per-pixel features, no per-pixel Jacobian), and its start is the
golden-section search in h of `phongfit._start`.
"""

from __future__ import annotations

from typing import ClassVar

import equinox as eqx
import jax.numpy as jnp
import numpy as np

from .._custom_types import LightsOn
from .._data import ModelData
from .._geometry import ShadingGeometry, geometry_at
from .._params import PhongParams
from .._scene import Scene
from .._start import start
from .._stats import normal_equations
from ._base import AT_LEAST_ONE, POSITIVE, AbstractReflectanceModel, Gauge


def shade(params: PhongParams, geometry: ShadingGeometry, lights_on: LightsOn, albedo=None):
    """Colours of the geometry's pixels, one image per row of `lights_on` (images, lights),
    as `(images, pixels, 3)`; `albedo` `(pixels, 3)`, if given, replaces the global rd."""
    weights = lights_on[:, :, None] * params.IL[None]  # images, lights, 3
    diffuse = jnp.einsum("pk,ikc->ipc", geometry.diffuse, weights)
    specular = jnp.einsum("pk,ikc->ipc", geometry.specular(params.h), weights)
    rd = params.rd if albedo is None else albedo
    return params.Ia * params.ra + rd * diffuse + params.rs * specular


class _PhongFamily(AbstractReflectanceModel):
    """What the three lobes share; each final class below names its lobe."""

    params_type: ClassVar[type] = PhongParams
    channel_separable: ClassVar[bool] = True
    ranges: ClassVar[dict[str, str]] = {"ra": POSITIVE, "rd": POSITIVE, "rs": POSITIVE,
                                        "h": AT_LEAST_ONE, "Ia": POSITIVE, "IL": POSITIVE}
    light_fields: ClassVar[tuple[str, ...]] = ("diffuse", "spec_weight", "log_base")
    highlight_fields: ClassVar[tuple[str, ...]] = ("rs", "h")
    texture: ClassVar[str | None] = "rd"
    texture_closed_form: ClassVar[bool] = True

    def terms(self, scene: Scene, index, valid) -> ShadingGeometry:
        return geometry_at(scene, index, valid, self.name)

    def shade(self, params: PhongParams, terms: ShadingGeometry, lights_on):
        return shade(params, terms, lights_on)

    def with_pixels(self, terms: ShadingGeometry, index) -> ShadingGeometry:
        return eqx.tree_at(lambda t: t.index, terms, index)

    def starts(self, data: ModelData, search=None):
        return start(data, search)[None]

    def normal_equations(self, phi, data: ModelData):
        return normal_equations(phi, data)

    def highlight(self, terms: ShadingGeometry):
        return terms.weights, terms.log_base

    def gauge_candidates(self, free, num_lights: int, lights_used) -> list:
        """Ia * ra per channel, and, with no light intensity known, IL against (rd, rs)
        per channel (fixed at IL of the first light that is on = 1)."""
        out = self.ambient_gauges(free, num_lights)
        lights = self.index("IL", num_lights)
        used = np.flatnonzero(lights_used)
        rd, rs = self.index("rd", num_lights), self.index("rs", num_lights)
        for c, channel in enumerate("rgb"):
            column = lights[used, c]
            if column.size and free[column].all() and (free[rd[c]] or free[rs[c]]):
                direction = np.zeros(free.size)
                direction[column] = 1
                direction[[i for i in (rd[c], rs[c]) if free[i]]] = -1
                first = int(used[0])
                out.append(Gauge(direction, int(lights[first, c]),
                                 f"IL[{first}].{channel} = 1: no light intensity is known, "
                                 f"so only IL*rd and IL*rs are determined in channel "
                                 f"{channel}; rd, rs and IL report values relative to "
                                 f"IL[{first}] (make one IL known to fix the scale)"))
        return out


class Phong(_PhongFamily):
    """The dataset format's model: the lobe max(R.V, 0)^h."""

    name: ClassVar[str] = "phong"


class BlinnPhong(_PhongFamily):
    """The lobe max(N.H, 0)^h, H the half vector."""

    name: ClassVar[str] = "blinn-phong"


class NormalizedPhong(_PhongFamily):
    """Phong's lobe times (h + 2) / (2 pi), which conserves energy."""

    name: ClassVar[str] = "normalized-phong"
