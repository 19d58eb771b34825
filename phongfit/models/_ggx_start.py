"""GGX's Fresnel start: metallic and the base colour in closed form, from one linear fit.

Per light k and channel, GGX's radiance is, with S = (1 - V.H)^5, d and s the diffuse and
specular lobes, F0 = 0.04 (1 - m) + base_color m and c_diff = base_color (1 - m):

    IL_k [(1 - F0) c_diff (1 - S) d + F0 (1 - S) s + S s]

(as `phongfit.models._ggx.light_response` has it, with F = F0 + (1 - F0) S). Once the roughness
is fixed it is linear in three features per light whatever the metallic value is, with the
coefficients `IL_k D`, `IL_k F0` and `IL_k`, where D = (1 - F0) c_diff. So the linear fit on
the basis [(1 - S) d, (1 - S) s, S s] gives, per channel, D and F0 (in units of the known
intensities), and from them metallic and the base colour exactly, on noise-free data at
the right roughness: with P = D / (1 - F0) = (1 - m) base_color, u = 1 - m solves
0.04 u^2 - (F0 + P) u + P = 0 (its smaller root).

The grid of `grid_starts` fixes metallic at a few values and factors the colour at each,
which on many-image captures with a metallic between them can leave a channel's colour
near 0 (experiment 20's GGX seed 12: base colour 0.015 for 0.744, a poor optimum at which
the fit stopped). This start does not need metallic's value; it is one more start, refined
and judged with the grid's.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from ._linear_start import (
    _factor_ambient,
    _lights_given_colour,
    _vector,
    linear_fit,
    shape_search,
)


def fresnel_start(model, data, lobes, features, grid, dielectric: float, search=None):
    """One starting vector `(1, params)`: the roughness of least linear-fit residual (on
    the metallic-free basis; `grid` its search grid; on `search`, a thinner sample of
    `data`, default `data`), then metallic and the base colour
    from that fit's coefficients (`_metallic_and_colour`), the free intensities by least
    squares given them, and `Ia ra` from the fit. `lobes(terms, roughness, metallic)` and
    `features(terms, roughness, metallic)` are GGX's (`_ggx.lobes`, `_ggx._start_features`);
    `dielectric` its F0 of a dielectric (0.04)."""
    num_lights = data.num_lights
    free = model.split(np.asarray(data.free), num_lights)
    known = model.split(data.known, num_lights)

    search = data if search is None else search

    def basis(roughness, on=data):
        diffuse, specular, schlick = lobes(on.terms, roughness, 0.0)
        return [jnp.ones_like(diffuse[:, :1]), (1 - schlick) * diffuse,
                (1 - schlick) * specular, schlick * specular]

    if free["roughness"]:
        roughness = shape_search(lambda a: linear_fit(search, basis(a, search))[1],
                                 jnp.asarray(grid, data.observed.dtype))
    else:
        roughness = known["roughness"]
    x, _ = linear_fit(data, basis(roughness))
    metallic, colour = _metallic_and_colour(x, data, free, known, dielectric)
    u = features(data.terms, roughness, metallic)
    values = _factor_ambient(x[:, 0], data, free, known)
    values["IL"] = _lights_given_colour(data, u, colour, values["Ia"] * values["ra"],
                                        free["IL"], known["IL"])
    values["base_color"], values["roughness"], values["metallic"] = colour, roughness, metallic
    return _vector(model, values, free, known)[None]


def _metallic_and_colour(x, data, free, known, dielectric: float):
    """`(metallic, base colour)` from the basis fit's solution `x` `(3, 1 + 3M)` =
    [Ia ra, IL_k D, IL_k F0, IL_k]: D and F0 per channel in units of the intensities (the
    known ones where some are, else the fit's own `IL_k`), metallic from each channel's
    quadratic, averaged with the channels' signal as weights, and the colour from F0 where
    metallic is at least 1/2, from D where less (each the better conditioned)."""
    num_lights = data.num_lights
    tinted, fresnel, white = (x[:, 1 + b * num_lights: 1 + (b + 1) * num_lights].T
                              for b in range(3))  # each (M, 3)
    used = jnp.any(data.lights_on > 0, axis=0)[:, None]
    given = ~jnp.asarray(free["IL"])
    reference = jnp.where(jnp.any(given & used), given & used, used)
    scale = jnp.where(given, known["IL"], jnp.maximum(white, 0)) * reference.astype(x.dtype)
    norm = jnp.maximum(jnp.sum(scale**2, axis=0), 1e-30)
    diffuse = jnp.maximum(jnp.sum(scale * tinted, axis=0) / norm, 0)
    f0 = jnp.clip(jnp.sum(scale * fresnel, axis=0) / norm, 0, 1 - 1e-6)
    p = diffuse / (1 - f0)
    total = f0 + p
    root = jnp.sqrt(jnp.maximum(total**2 - 4 * dielectric * p, 0))
    # The smaller root, written without cancellation: 2 P / ((F0 + P) + root).
    one_minus = jnp.clip(2 * p / jnp.maximum(total + root, 1e-30), 0, 1)
    signal = total / jnp.maximum(jnp.sum(total), 1e-30)
    metallic = jnp.where(jnp.asarray(free["metallic"]),
                         jnp.clip(1 - jnp.sum(signal * one_minus), 0, 1), known["metallic"])
    from_f0 = (f0 - dielectric * (1 - metallic)) / jnp.maximum(metallic, 1e-30)
    from_diffuse = p / jnp.maximum(1 - metallic, 1e-30)
    colour = jnp.clip(jnp.where(metallic >= 0.5, from_f0, from_diffuse), 0, 1)
    return metallic, colour
