"""Export a fitted material: a glTF 2.0 `materials` entry (pbrMetallicRoughness) or a Mitsuba 3
BSDF (`principled`).

GGX is glTF's own model, so its parameters go across as they are: `baseColorFactor`,
`metallicFactor`, `roughnessFactor` (glTF's roughness, alpha = roughness^2; Mitsuba's
`principled` takes the same roughness, alpha = roughness^2 too). Any other model is first
matched to GGX by least squares: its lobe (ambient off, every light intensity 1) is rendered
on a sphere under `MATCH_LIGHTS` directional lights seen from +z, and GGX's base colour,
roughness and metallic are fitted to those images by `phongfit.fit`. The match's relative RMS
error is written with the material, so a poor match (a Phong lobe GGX cannot make) shows.
Neither format has an ambient term; ra is kept under `extras`.
"""

from __future__ import annotations

import functools

import numpy as np

from .._errors import InputError
from .._render import render
from .._scene import DirectionalLight, DistantCamera, GBuffer, Scene
from ..fitting._fit import fit
from ..models import GGXParams, get_model

MATCH_SIZE = 48
MATCH_LIGHTS = ((0.0, 0.0), (25.0, 0.0), (45.0, 90.0), (60.0, 200.0), (75.0, 300.0))
FORMATS = ("gltf", "mitsuba")


@functools.cache
def _match_scene() -> Scene:
    """A unit sphere seen from +z, lit from the elevations/azimuths of `MATCH_LIGHTS`."""
    y, x = np.mgrid[1:-1:MATCH_SIZE * 1j, -1:1:MATCH_SIZE * 1j]
    inside = x**2 + y**2 < 0.98
    z = np.sqrt(np.clip(1 - x**2 - y**2, 0, None))
    normal = np.where(inside[..., None], np.stack([x, y, z], -1), [0.0, 0.0, 1.0])
    lights = []
    for elevation, azimuth in MATCH_LIGHTS:
        e, a = np.radians(elevation), np.radians(azimuth)
        lights.append(DirectionalLight([np.sin(e) * np.cos(a), np.sin(e) * np.sin(a),
                                        np.cos(e)]))
    return Scene(DistantCamera([0.0, 0.0, 1.0]), lights, GBuffer(normal, normal, inside))


def as_ggx(params, model: str, *, match: bool | None = None) -> tuple[GGXParams, float]:
    """`(GGX parameters, relative RMS error of the match)`; a model whose parameters are
    glTF's (GGX) goes across as it is (0) unless `match` asks for the least-squares match."""
    spec = get_model(model)
    if not (not spec.gltf if match is None else match):
        return params, 0.0
    scene = _match_scene()
    count = len(MATCH_LIGHTS)
    parts = spec.split(np.asarray(spec.to_vector(params), float), params.IL.shape[0])
    lobe = {**parts, "Ia": np.zeros(3), "IL": np.ones((count, 3))}
    source = spec.params_type(**lobe)
    lights = [[k] for k in range(count)]
    images = [np.asarray(render(source, scene, model=model, lights=on)) for on in lights]
    known = {"ra": 0.0, "Ia": 0.0, "IL": [1.0] * count}
    result = fit(scene, images, model="ggx", lights=lights, known=known, saturation=None,
                 compare=False)
    mask = np.asarray(scene.gbuffer.mask)
    scale = np.sqrt(np.mean(np.concatenate([im[mask] for im in images]) ** 2))
    matched = GGXParams(result.params.base_color, result.params.roughness,
                        result.params.metallic, parts.get("ra", np.zeros(3)), 1.0,
                        np.ones((1, 3)))
    return matched, float(result.rmse / max(scale, 1e-300))


def export_material(params, model: str, to: str, *, name: str = "phongfit") -> dict | str:
    """The material of `params` (of `model`) as a glTF 2.0 `materials` entry (a dict) or a
    Mitsuba 3 BSDF XML snippet (a string)."""
    if to not in FORMATS:
        raise InputError(f"unknown export format {to!r}; choose one of {', '.join(FORMATS)}",
                         field="--to")
    ggx, error = as_ggx(params, model)
    base = [float(v) for v in np.asarray(ggx.base_color)]
    roughness, metallic = float(ggx.roughness), float(ggx.metallic)
    source = {"model": model, "match_relative_rmse": error,
              "roughness_convention": "glTF: alpha = roughness^2",
              "ra": [float(v) for v in np.asarray(ggx.ra)]}
    if to == "gltf":
        return {"name": name,
                "pbrMetallicRoughness": {"baseColorFactor": [*base, 1.0],
                                         "metallicFactor": metallic,
                                         "roughnessFactor": roughness},
                "extras": {"phongfit": source}}
    colour = ", ".join(f"{v:.9g}" for v in base)
    return (f"<!-- phongfit: fitted {model}"
            + ("" if get_model(model).gltf else f", matched to GGX (relative rms {error:.3g})")
            + "; roughness as in glTF, alpha = roughness^2 -->\n"
            f'<bsdf type="principled" id="{name}">\n'
            f'    <rgb name="base_color" value="{colour}"/>\n'
            f'    <float name="metallic" value="{metallic:.9g}"/>\n'
            f'    <float name="roughness" value="{roughness:.9g}"/>\n'
            "</bsdf>\n")


def read_gltf_material(entry: dict) -> dict:
    """`{base_color, roughness, metallic}` from a glTF `materials` entry (glTF's defaults,
    1, 1 and 1, where a factor is absent)."""
    pbr = entry.get("pbrMetallicRoughness", {}) if isinstance(entry, dict) else None
    if not isinstance(pbr, dict):
        raise InputError("expected a glTF material with pbrMetallicRoughness", field="material")
    base = pbr.get("baseColorFactor", [1.0, 1.0, 1.0, 1.0])
    return {"base_color": [float(v) for v in base[:3]],
            "roughness": float(pbr.get("roughnessFactor", 1.0)),
            "metallic": float(pbr.get("metallicFactor", 1.0))}
