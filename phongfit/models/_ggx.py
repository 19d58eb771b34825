"""GGX: the glTF 2.0 metallic-roughness model (glTF 2.0 specification, Appendix B), with the
ambient term of the Phong family kept.

    I = Ia ra + sum_k IL_k vis_k max(N.L_k, 0) (f_diffuse + f_specular)
    c_diff = base_color (1 - metallic),   F0 = 0.04 (1 - metallic) + base_color metallic
    alpha = roughness^2,   F = F0 + (1 - F0) (1 - V.H)^5
    f_diffuse = (1 - F) c_diff / pi,   f_specular = F D Vis
    D = alpha^2 / (pi ((N.H)^2 (alpha^2 - 1) + 1)^2)
    Vis = 0.5 / (N.L sqrt((N.V)^2 (1 - alpha^2) + alpha^2)
                 + N.V sqrt((N.L)^2 (1 - alpha^2) + alpha^2))

H = normalize(L + V). A light contributes only where N.L > 0 and N.V > 0. Parameters:
`base_color` (RGB in [0, 1]), `roughness` (in (0, 1]; glTF's, so alpha = roughness^2; alpha^2
is floored at 1e-12, roughness 1e-3),
`metallic` (in [0, 1]), `ra` (RGB >= 0), `Ia` (RGB >= 0) and `IL` (RGB >= 0 per light).
Only `Ia ra` shows, so with both free the fit applies the gauge Ia = 1.
"""

from __future__ import annotations

from typing import ClassVar

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._custom_types import RGB, LightsRGB, PixelLights, PixelMask, Scalar
from .._errors import InputError
from .._params import _rgb, to_device
from .._scene import Scene, falling_lights
from ._base import POSITIVE, UNIT, AbstractReflectanceModel
from ._directions import directions
from ._ggx_start import fresnel_start
from ._linear_start import grid_starts
from ._normal import respond

DIELECTRIC_F0 = 0.04
ALPHA2_FLOOR = 1e-12


class GGXParams(eqx.Module):
    """Parameters of the GGX (glTF metallic-roughness) model; grey numbers stand for RGB."""

    SCALARS: ClassVar[tuple[str, ...]] = ("roughness", "metallic")

    base_color: RGB
    roughness: Scalar
    metallic: Scalar
    ra: RGB
    Ia: RGB
    IL: LightsRGB

    def __init__(self, base_color, roughness, metallic, ra, Ia, IL):
        traced = any(isinstance(v, jax.core.Tracer)
                     for v in (base_color, roughness, metallic, ra, Ia, IL))
        dtype = None if traced else jnp.result_type(float)
        rgb = (lambda v, name: v) if traced else _rgb  # noqa: E731
        self.base_color = to_device(rgb(base_color, "base_color"), dtype)
        self.roughness = to_device(roughness, dtype)
        self.metallic = to_device(metallic, dtype)
        self.ra, self.Ia = (to_device(rgb(v, n), dtype) for v, n in ((ra, "ra"), (Ia, "Ia")))
        self.IL = (jnp.asarray(IL) if traced else
                   to_device(np.stack([_rgb(v, f"IL[{k}]") for k, v in enumerate(IL)])
                             .reshape(-1, 3), dtype))
        if not any(isinstance(getattr(self, f), jax.core.Tracer) for f in
                   ("base_color", "roughness", "metallic", "ra", "Ia", "IL")):
            _check(self)

    @property
    def num_lights(self) -> int:
        return self.IL.shape[0]

    def to_dict(self) -> dict:
        """The parameter JSON, `"model": "ggx"` included."""
        return GGX().to_dict(self)


def _check(params: GGXParams) -> None:
    for name, low, high in (("base_color", 0, 1), ("roughness", 1e-6, 1), ("metallic", 0, 1),
                            ("ra", 0, np.inf), ("Ia", 0, np.inf), ("IL", 0, np.inf)):
        value = np.asarray(getattr(params, name))
        if not np.all(np.isfinite(value)) or np.any(value < low) or np.any(value > high):
            raise InputError(f"expected values in [{low:g}, {high:g}], got "
                             f"{np.round(value, 6).tolist()}", field=name)


class GGXTerms(eqx.Module):
    """Per-pixel, per-light geometry of GGX: the clamped cosines N.L, N.V and N.H,
    visibility (bool, `lit` itself, without a visibility map or falloff), and where a light
    contributes (N.L > 0, N.V > 0, a valid pixel). V.H follows from the cosines (`v_dot_h`):
    one pixel-by-light array fewer to hold (at 4096² with 3 lights in float64, 320 MB)."""

    n_dot_l: PixelLights
    n_dot_v: jax.Array
    n_dot_h: PixelLights
    visibility: PixelLights
    lit: PixelMask

    @property
    def v_dot_h(self) -> PixelLights:
        """V.H where lit (else 0). With H = (L + V) / |L + V|, N.H = (N.L + N.V) / |L + V|
        and V.H = (1 + L.V) / |L + V| = |L + V| / 2, so V.H = (N.L + N.V) / (2 N.H), and
        N.H >= (N.L + N.V) / 2 > 0 wherever a light is lit."""
        ratio = (self.n_dot_l + self.n_dot_v[:, None]) / (2 * jnp.where(self.lit,
                                                                         self.n_dot_h, 1))
        return jnp.where(self.lit, jnp.clip(ratio, 0, 1), 0)


class GGX(AbstractReflectanceModel):
    """glTF 2.0 metallic-roughness (see the module docstring)."""

    name: ClassVar[str] = "ggx"
    params_type: ClassVar[type] = GGXParams
    ranges: ClassVar[dict[str, str]] = {"base_color": UNIT, "roughness": UNIT,
                                        "metallic": UNIT, "ra": POSITIVE, "Ia": POSITIVE,
                                        "IL": POSITIVE}
    simpler: ClassVar[str | None] = "phong"
    gltf: ClassVar[bool] = True
    # base_color enters c_diff and F0: the shading is quadratic in it (where metallic is
    # neither 0 nor 1), and a texture is a base colour map, as glTF's baseColorTexture.
    texture: ClassVar[str | None] = "base_color"
    texture_degree: ClassVar[int] = 2
    channel_separable: ClassVar[bool] = True
    lights_linear: ClassVar[bool] = True
    light_fields: ClassVar[tuple[str, ...]] = ("n_dot_l", "n_dot_h", "visibility", "lit")
    highlight_fields: ClassVar[tuple[str, ...]] = ("roughness", "metallic")

    def terms(self, scene: Scene, index, valid) -> GGXTerms:
        normal, view, light, visibility = directions(scene, index)
        n_dot_l = jnp.einsum("pkc,pc->pk", light, normal)
        n_dot_v = jnp.sum(normal * view, axis=-1)
        half = light + view[:, None, :]
        length = jnp.linalg.norm(half, axis=-1, keepdims=True)
        half = half / jnp.where(length > 0, length, 1)
        lit = (n_dot_l > 0) & (n_dot_v > 0)[:, None] & valid[:, None]
        clamp = lambda x: jnp.where(lit, jnp.clip(x, 0, 1), 0)  # noqa: E731
        n_dot_h = jnp.einsum("pkc,pc->pk", half, normal)
        # Without a visibility map or falloff the visibility is 1 wherever a light is lit:
        # then it is `lit` itself (bool, an eighth of float64's bytes), and shades the same.
        unit = scene.gbuffer.visibility is None and not falling_lights(scene)
        return GGXTerms(clamp(n_dot_l), jnp.clip(n_dot_v, 0, 1), clamp(n_dot_h),
                        lit if unit else jnp.where(lit, visibility, 0), lit)

    def shade(self, params: GGXParams, terms: GGXTerms, lights_on):
        return respond(self, params, terms, lights_on)

    def light_response(self, params: GGXParams, terms: GGXTerms):
        """`(ra, f)`: what Ia and each light's IL multiply."""
        diffuse, specular, schlick = lobes(terms, params.roughness, params.metallic)
        # f = (1 - F) c_diff / pi + F D Vis with F = F0 + (1 - F0) S, per channel. A base
        # colour per pixel (a texture, `(pixels, 3)`) gets a light axis.
        base = params.base_color if params.base_color.ndim < 2 else params.base_color[:, None]
        f0 = DIELECTRIC_F0 * (1 - params.metallic) + base * params.metallic
        c_diff = base * (1 - params.metallic)
        fresnel = f0 + (1 - f0) * schlick[..., None]  # pixels, lights, 3
        f = (1 - fresnel) * c_diff * diffuse[..., None] + fresnel * specular[..., None]
        return params.ra, f

    def starts(self, data, search=None):
        grid = grid_starts(self, data, _start_features, colour="base_color",
                           shape=("roughness", ROUGHNESS_GRID),
                           second=("metallic", METALLIC_GRID), search=search)
        # Its search of the roughness reaches the top of the range (1: the grid's 0.9 ends
        # short of it, which the grid's starts leave to their refinement).
        fresnel = fresnel_start(self, data, lobes, _start_features, (*ROUGHNESS_GRID, 1.0),
                                DIELECTRIC_F0, search)
        return jnp.concatenate([grid, fresnel.astype(grid.dtype)])

    def highlight(self, terms: GGXTerms):
        return terms.lit.astype(terms.n_dot_h.dtype), jnp.log(jnp.where(terms.lit,
                                                                         terms.n_dot_h, 1))

    def gauge_candidates(self, free, num_lights: int, lights_used) -> list:
        """Ia * ra per channel: only the product shows."""
        return self.ambient_gauges(free, num_lights)


def lobes(terms: GGXTerms, roughness, metallic):
    """`(diffuse, specular, schlick)` per pixel and light, the radiance factor vis N.L
    included: `diffuse` multiplies (1 - F) c_diff (that is vis N.L / pi), `specular`
    multiplies F (vis N.L D Vis), and `schlick` is (1 - V.H)^5."""
    # alpha^2 is floored at 1e-12 (roughness 1e-3, a mirror no pixel resolves), so that D,
    # which grows as 1 / alpha^2 at the peak, and its derivatives stay finite in float32 and
    # float64 when a fit drives the roughness toward 0.
    a2 = jnp.maximum(roughness**4, ALPHA2_FLOOR)
    lit = terms.lit
    n_dot_l, n_dot_v = terms.n_dot_l, terms.n_dot_v[:, None]
    d_den = terms.n_dot_h**2 * (a2 - 1) + 1
    distribution = a2 / (jnp.pi * d_den**2)
    vis_den = (n_dot_l * jnp.sqrt(n_dot_v**2 * (1 - a2) + a2)
               + n_dot_v * jnp.sqrt(n_dot_l**2 * (1 - a2) + a2))
    visibility = jnp.where(lit, 0.5 / jnp.where(lit, vis_den, 1), 0)
    radiance = terms.visibility.astype(n_dot_l.dtype) * n_dot_l
    schlick = (1 - terms.v_dot_h) ** 5
    return radiance / jnp.pi, radiance * distribution * visibility, schlick


# The start. For fixed roughness and metallic m the model is linear, per channel, in
# x = [Ia ra, IL_k base_color, IL_k base_color^2, IL_k], exactly: with g = 0.04 (1 - m) and
# S = (1 - V.H)^5, F0 = g + base_color m, so per light
#   (1 - F) c_diff d + F s = base_color [(1 - g)(1 - m)(1 - S) d + m (1 - S) s]
#                            - base_color^2 m (1 - m)(1 - S) d + [g (1 - S) + S] s
# (d and s the diffuse and specular lobes). The square's feature vanishes at m = 0 and 1.
ROUGHNESS_GRID = (0.05, 0.08, 0.13, 0.2, 0.3, 0.45, 0.65, 0.9)
# The grid's metallic values. With the Fresnel start, which takes metallic in closed form,
# the former grid's 0 and 0.35 (0, 0.35, 0.7, 1) rescued no problem that start misses in the
# run of experiment 21 (its printed records, at experiment 10's threshold); 0.7 and 1 did.
# With them the fit refines five starts, not nine (three where every intensity is known).
METALLIC_GRID = (0.7, 1.0)


def _start_features(terms: GGXTerms, roughness, metallic):
    diffuse, specular, schlick = lobes(terms, roughness, metallic)
    one_minus = 1 - schlick
    grey = DIELECTRIC_F0 * (1 - metallic)
    tinted = ((1 - grey) * (1 - metallic) * one_minus * diffuse
              + metallic * one_minus * specular)
    squared = -metallic * (1 - metallic) * one_minus * diffuse
    white = (grey * one_minus + schlick) * specular
    return jnp.ones_like(tinted[:, :1]), tinted, squared, white
