"""The Strauss reflectance model, which can make metals (Phong cannot).

P. S. Strauss, "A Realistic Lighting Model for Computer Animators", IEEE Computer Graphics and
Applications 10(6), 1990. With surface colour c, smoothness s, metalness m, transparency t:

    rd = (1 - s^3)(1 - t)                      diffuse reflectivity
    d  = 1 - m s                               diffuse scale
    h  = 3 / (1 - s)                           specular exponent
    rn = (1 - t) - rd
    j  = F(alpha) G(alpha) G(beta)
    rj = min(1, rn + (rn + kj) j)              specular reflectivity, kj = 0.1
    Cs = C1 + m (1 - F(alpha)) (c - C1)        specular colour, C1 = white
    Q  = Ia rd c + sum_k IL_k [ (N.L) d rd c + (R.V)^h rj Cs ]

F (Fresnel) and G (shadowing) are his approximations, of the angles alpha (incidence, N to L)
and beta (view, N to V) normalised by pi/2 to [0, 1]:

    F(x) = (1/(x - kf)^2 - 1/kf^2) / (1/(1 - kf)^2 - 1/kf^2),   kf = 1.12
    G(x) = (1/(1 - ks)^2 - 1/(x - ks)^2) / (1/(1 - ks)^2 - 1/ks^2),   ks = 1.01

The specular term is 0 where L.N <= 0 or R.V <= 0; visibility multiplies each light's term.
The `min(1, .)` of rj is kept as Strauss wrote it; its kink is met only when rj reaches 1.
"""

from __future__ import annotations

from typing import ClassVar

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ._custom_types import RGB, LightsRGB, Scalar
from ._errors import InputError
from ._params import _check_range, _rgb, to_device
from ._scene import Scene, falling_lights, light_attenuation, light_directions

KF, KS, KJ = 1.12, 1.01, 0.1


class StraussParams(eqx.Module):
    """Strauss's surface colour `c` (RGB in [0, 1]), smoothness `s` in [0, 1), metalness `m`
    and transparency `t` in [0, 1], with the ambient `Ia` and per-light `IL` intensities."""

    SCALARS: ClassVar[tuple[str, ...]] = ("s", "m", "t")

    c: RGB
    s: Scalar
    m: Scalar
    t: Scalar
    Ia: RGB
    IL: LightsRGB

    def __init__(self, c, s, m, t, Ia, IL):
        if any(isinstance(v, jax.core.Tracer) for v in (c, s, m, t, Ia, IL)):
            self.c, self.s, self.m, self.t, self.Ia, self.IL = c, s, m, t, Ia, IL
            return
        dtype = jnp.result_type(float)
        colour = _rgb(c, "c")
        _check_range(colour, "c", 0.0)
        for name, value, high in (("s", s, 1.0 - 1e-9), ("m", m, 1.0), ("t", t, 1.0)):
            v = np.asarray(value, float)
            if v.shape != () or not 0 <= v <= high:
                raise InputError(f"expected one number in [0, {high:g}], got {value!r}",
                                 field=name)
        lights = np.stack([_rgb(v, f"IL[{k}]") for k, v in enumerate(IL)])
        ambient = _rgb(Ia, "Ia")
        for name, array in (("Ia", ambient), ("IL", lights)):
            _check_range(array, name, 0.0)
        self.c, self.Ia, self.IL = (to_device(a, dtype) for a in (colour, ambient, lights))
        self.s, self.m, self.t = (to_device(float(v), dtype) for v in (s, m, t))

    def to_dict(self) -> dict:
        """The parameter JSON, `"model": "strauss"` included."""
        from .models import get_model

        return get_model("strauss").to_dict(self)


def _fresnel(x):
    return (1 / (x - KF) ** 2 - 1 / KF**2) / (1 / (1 - KF) ** 2 - 1 / KF**2)


def _shadow(x):
    return (1 / (1 - KS) ** 2 - 1 / (x - KS) ** 2) / (1 / (1 - KS) ** 2 - 1 / KS**2)


class StraussGeometry(eqx.Module):
    """Per-pixel, per-light geometric terms of the Strauss model (computed once)."""

    n_dot_l: jax.Array  # clamped at 0, times visibility
    view_angle: jax.Array  # beta: angle(N, V) / (pi / 2), per pixel
    spec_weight: jax.Array  # visibility where L.N > 0 and R.V > 0 (bool where it is 1)
    log_rv: jax.Array  # log(R.V) there, else 0
    valid: jax.Array
    # alpha, where the visibility is not 1 everywhere (else None: `incidence` is
    # _angle(n_dot_l), the same values wherever they show, and one pixel-by-light array
    # fewer to hold: at 4096² with 3 lights in float64, 320 MB)
    held_incidence: jax.Array | None = None

    @property
    def incidence(self) -> jax.Array:
        """alpha: angle(N, L) / (pi / 2), per pixel and light."""
        return _angle(self.n_dot_l) if self.held_incidence is None else self.held_incidence


def _angle(cosine):
    return jnp.arccos(jnp.clip(cosine, 0, 1)) / (jnp.pi / 2)


def strauss_geometry(scene: Scene, index, valid) -> StraussGeometry:
    g = scene.gbuffer
    flat = lambda a: a.reshape(-1, a.shape[-1])[index]  # noqa: E731
    position, normal = flat(g.position), flat(g.normal)
    view = scene.camera.view(position, index)
    light_dir = light_directions(scene, position)
    n_dot_l = jnp.einsum("pkc,pc->pk", light_dir, normal)
    r_dot_v = jnp.einsum("pkc,pc->pk", 2 * n_dot_l[..., None] * normal[:, None] - light_dir,
                         view)
    vis = light_attenuation(scene, position, None if g.visibility is None
                            else flat(g.visibility))
    lit, keep = n_dot_l > 0, valid[:, None]
    highlight = lit & (r_dot_v > 0) & keep
    n_dot_v = jnp.clip(jnp.sum(normal * view, -1), -1, 1)
    # vis is 1 everywhere without a visibility map or falloff: the weight is then bool, and
    # alpha follows from the clamped N.L (at padding, where nothing shows, it is alpha of 0)
    unit = g.visibility is None and not falling_lights(scene)
    return StraussGeometry(
        jnp.where(lit & keep, n_dot_l, 0) * vis, _angle(n_dot_v),
        highlight if unit else jnp.where(highlight, vis, 0),
        jnp.where(highlight, jnp.log(jnp.where(highlight, r_dot_v, 1)), 0), valid,
        None if unit else _angle(n_dot_l))


def _EPS(s):
    return jnp.finfo(jnp.result_type(s)).eps


def reflectivity(geometry: StraussGeometry, s, m, t):
    """Strauss's `(rd, d, F(alpha), lobe)`: the diffuse reflectivity and scale, and per pixel
    and light the Fresnel factor and the specular lobe `(R.V)^h rj`."""
    rd = (1 - s**3) * (1 - t)
    d = 1 - m * s
    rn = (1 - t) - rd
    fresnel = _fresnel(geometry.incidence)  # pixels, lights
    j = fresnel * _shadow(geometry.incidence) * _shadow(geometry.view_angle)[:, None]
    rj = jnp.minimum(1.0, rn + (rn + KJ) * j)
    # s comes through the logistic map, which rounds to exactly 1 in float32 long before the
    # fit is done: 1 - s is floored at the precision's epsilon so that h and its derivative
    # stay finite (h is 3e7 there in float32, a lobe no pixel resolves).
    weight = geometry.spec_weight.astype(geometry.log_rv.dtype)
    lobe = weight * jnp.exp(geometry.log_rv * 3 / jnp.maximum(1 - s, _EPS(s))) * rj
    return rd, d, fresnel, lobe


def strauss_response(params: StraussParams, geometry: StraussGeometry):
    """`(rd c, per_light)`: what Ia multiplies, and per pixel and light `(pixels, lights,
    3)` what IL_k does, N.L d rd c + (R.V)^h rj Cs."""
    rd, d, fresnel, lobe = reflectivity(geometry, params.s, params.m, params.t)
    spec_colour = 1 + params.m * (1 - fresnel)[..., None] * (params.c - 1)  # pixels, lights, 3
    diffuse = d * rd * params.c
    return rd * params.c, geometry.n_dot_l[..., None] * diffuse + lobe[..., None] * spec_colour
