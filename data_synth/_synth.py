"""Synthetic scenes, materials, lights, sensor effects and seeded random problems."""

from __future__ import annotations

import dataclasses

import numpy as np

import phongfit

from ._geometry import (
    Cylinder,
    Orthographic,
    Pinhole,
    Plane,
    Sphere,
    Torus,
    _unit,
    gbuffer_arrays,
    shadow_visibility,
)
from ._mesh import implicit_mesh, load_mesh, rasterize, torus_function

SHAPES = ("sphere", "plane-sphere", "cylinder", "torus", "torus-mesh", "blob")

# Light placements by name (positions for point lights, directions towards the light).
LIGHT_PRESETS = {
    "key-fill-rim": ({"type": "point", "position": [2.5, 2.0, 3.5]},
                     {"type": "point", "position": [-3.0, 0.5, 2.5]},
                     {"type": "directional", "direction": [0.0, 0.6, -1.0]}),
    "overhead": ({"type": "directional", "direction": [0.0, 1.0, 0.2]},),
    "headlight": ({"type": "directional", "direction": [0.0, 0.0, 1.0]},),
    "ring": tuple({"type": "point", "position": [3 * np.cos(a), 3 * np.sin(a), 3.0]}
                  for a in np.linspace(0, 2 * np.pi, 6, endpoint=False)),
}

MATERIALS = {
    "matte-rubber": dict(ra=[0.12, 0.12, 0.12], rd=[0.55, 0.5, 0.45], rs=[0.04, 0.04, 0.04],
                         h=3.0),
    "glossy-plastic": dict(ra=[0.2, 0.05, 0.05], rd=[0.7, 0.12, 0.1], rs=[0.5, 0.5, 0.5],
                           h=60.0),
    "satin": dict(ra=[0.1, 0.12, 0.15], rd=[0.35, 0.45, 0.6], rs=[0.25, 0.25, 0.3], h=15.0),
    "ceramic": dict(ra=[0.2, 0.2, 0.18], rd=[0.8, 0.78, 0.72], rs=[0.7, 0.7, 0.7], h=120.0),
}


@dataclasses.dataclass(frozen=True)
class SynthScene:
    """A synthetic scene: the spec's camera and light JSON, and the G-buffer arrays."""

    camera: dict
    lights: tuple
    position: np.ndarray
    normal: np.ndarray
    mask: np.ndarray
    visibility: np.ndarray | None

    def phongfit_scene(self) -> phongfit.Scene:
        camera = (phongfit.EyeCamera(self.camera["eye"]) if "eye" in self.camera
                  else phongfit.DistantCamera(self.camera["view_dir"]))
        lights = [phongfit.PointLight(li["position"]) if li["type"] == "point"
                  else phongfit.DirectionalLight(li["direction"]) for li in self.lights]
        gbuffer = phongfit.GBuffer(self.position, self.normal, self.mask, self.visibility)
        return phongfit.Scene(camera, lights, gbuffer)


def _shapes(name: str):
    if name == "sphere":
        return [Sphere()]
    if name == "plane-sphere":
        return [Sphere((0.0, 0.0, 0.0), 0.8), Plane((0.0, -0.8, 0.0), (0.0, 1.0, 0.0), 2.5)]
    if name == "cylinder":
        return [Cylinder()]
    if name == "torus":
        return [Torus()]
    raise ValueError(f"unknown analytic shape {name!r}")


def geometry(shape: str = "sphere", *, size: int = 64, camera=None, mesh_path=None):
    """`(position, normal, mask, shapes)` for a named shape (or a mesh file) and camera.

    `shapes` is the list of analytic shapes, for shadows (empty for meshes)."""
    camera = camera or Pinhole()
    if mesh_path is not None:
        return (*rasterize(_fit_unit_cube(load_mesh(mesh_path)), camera, size), [])
    if shape == "torus-mesh":
        mesh = implicit_mesh(torus_function(), bounds=1.3, resolution=48)
        return (*rasterize(mesh, camera, size), [])
    if shape == "blob":
        blob = lambda x, y, z: (np.sqrt(x**2 + y**2 + z**2) - 0.9  # noqa: E731
                                - 0.15 * np.sin(4 * x) * np.sin(4 * y) * np.sin(4 * z))
        return (*rasterize(implicit_mesh(blob, 1.3, 48), camera, size), [])
    shapes = _shapes(shape)
    return (*gbuffer_arrays(shapes, camera, size), shapes)


def _fit_unit_cube(mesh):
    center = (mesh.vertices.max(0) + mesh.vertices.min(0)) / 2
    scale = np.max(mesh.vertices.max(0) - mesh.vertices.min(0)) / 2
    return dataclasses.replace(mesh, vertices=(mesh.vertices - center) / scale)


def view_vectors(camera, position):
    if isinstance(camera, Orthographic):
        return np.broadcast_to(_unit(camera.view_dir), position.shape)
    return _unit(np.asarray(camera.eye) - position)


def highlight_light(rng, camera, position, normal, mask, *, kind="point", distance=4.0):
    """A light placed so that some visible pixel reflects it straight to the viewer."""
    rows, cols = np.nonzero(mask)
    view = view_vectors(camera, position)
    for _ in range(100):
        i = rng.integers(rows.size)
        n, v = normal[rows[i], cols[i]], view[rows[i], cols[i]]
        if n @ v > 0.3:
            break
    mirror = 2 * (n @ v) * n - v
    if kind == "directional":
        return {"type": "directional", "direction": [float(x) for x in _unit(mirror)]}
    point = position[rows[i], cols[i]] + distance * mirror
    return {"type": "point", "position": [float(x) for x in point]}


def random_light(rng, *, kind="point", distance=4.0):
    direction = _unit(rng.normal(size=3) * [1, 1, 0.5] + [0, 0.6, 1.0])
    if kind == "directional":
        return {"type": "directional", "direction": [float(x) for x in direction]}
    return {"type": "point", "position": [float(x) for x in distance * direction]}


def _lit_fraction(light, position, normal, mask) -> float:
    if light["type"] == "point":
        to_light = _unit(np.asarray(light["position"]) - position)
    else:
        to_light = np.broadcast_to(_unit(light["direction"]), position.shape)
    return float(((np.sum(to_light * normal, -1) > 0) & mask).sum() / mask.sum())


def _lit_random_light(rng, position, normal, mask, kind, minimum=0.1):
    """A random light that lights at least `minimum` of the visible pixels."""
    for _ in range(100):
        light = random_light(rng, kind=kind)
        if _lit_fraction(light, position, normal, mask) >= minimum:
            return light
    return light


def make_scene(shape="sphere", *, size=64, num_lights=3, camera=None, seed=0,
               light_kind="point", highlight=True, shadows=False, mesh_path=None,
               light_preset=None) -> SynthScene:
    """A synthetic scene; with `highlight`, the first light makes a visible highlight; with
    `light_preset` (a key of `LIGHT_PRESETS`), the lights are those instead."""
    rng = np.random.default_rng(seed)
    camera = camera or Pinhole()
    position, normal, mask, shapes = geometry(shape, size=size, camera=camera,
                                              mesh_path=mesh_path)
    lights = [] if light_preset is None else [dict(li) for li in LIGHT_PRESETS[light_preset]]
    for k in range(num_lights if light_preset is None else 0):
        if k == 0 and highlight:
            lights.append(highlight_light(rng, camera, position, normal, mask, kind=light_kind))
        else:
            lights.append(_lit_random_light(rng, position, normal, mask, light_kind))
    vis = shadow_visibility(shapes, position, normal, mask, lights) if shadows else None
    return SynthScene(camera.to_json(), tuple(lights), position, normal, mask, vis)


def random_material(rng, *, coefficient=(0.0, 1.0), h=(1.0, 200.0)) -> dict:
    """Coefficients uniform in `coefficient`, h log-uniform in `h`."""
    low, high = coefficient
    return {"ra": rng.uniform(low, high, 3).tolist(), "rd": rng.uniform(low, high, 3).tolist(),
            "rs": rng.uniform(low, high, 3).tolist(),
            "h": float(np.exp(rng.uniform(np.log(h[0]), np.log(h[1]))))}


def make_params(material: dict, num_lights: int, rng=None, *, intensity=(0.1, 2.0),
                ambient=None) -> phongfit.PhongParams:
    rng = rng or np.random.default_rng(0)
    Ia = ambient if ambient is not None else rng.uniform(*intensity, 3)
    IL = rng.uniform(*intensity, (num_lights, 3))
    return phongfit.PhongParams(material["ra"], material["rd"], material["rs"], material["h"],
                                Ia, IL)


def random_params(model: str, num_lights: int, rng, *, intensity=(0.1, 2.0)):
    """Random parameters of any model of `phongfit.MODELS`, drawn by each field's range: unit
    fields (colours, smoothness, roughness, metalness) uniform in [0.1, 0.9], ambient
    coefficients in [0.05, 0.3], exponents log-uniform in [5, 80], intensities uniform in
    `intensity`; the model's defaults (Strauss's t = 0) as they are."""
    spec = phongfit.get_model(model)
    values = {}
    for field in spec.fields():
        shape = (num_lights, 3) if field == "IL" else () if field in spec.params_type.SCALARS \
            else (3,)
        kind = spec.ranges[field]
        if field in spec.defaults:
            values[field] = spec.defaults[field]
        elif field in ("Ia", "IL"):
            values[field] = rng.uniform(*intensity, shape)
        elif kind == "unit":
            values[field] = rng.uniform(0.1, 0.9, shape)
        elif kind == "at least one":
            values[field] = np.exp(rng.uniform(np.log(5.0), np.log(80.0), shape))
        else:
            values[field] = rng.uniform(0.05, 0.3, shape)
    return spec.params_type(**values)


@dataclasses.dataclass(frozen=True)
class Sensor:
    """Sensor effects, applied in this order: exposure, shot noise (variance value / gain),
    Gaussian read noise, saturation clipping at 1, quantisation."""

    exposure: float = 1.0
    read_noise: float = 0.0
    gain: float | None = None
    clip: bool = True
    bits: int | None = None
    encoding: str = "linear"

    def apply(self, image: np.ndarray, rng) -> np.ndarray:
        """The recorded linear image (what a reader decodes from the file)."""
        out = np.asarray(image, float) * self.exposure
        if self.gain is not None:
            out = out + rng.normal(size=out.shape) * np.sqrt(np.maximum(out, 0) / self.gain)
        if self.read_noise:
            out = out + rng.normal(0, self.read_noise, out.shape)
        if self.clip or self.bits:
            out = np.clip(out, 0, 1)
        if self.bits:
            levels = 2**self.bits - 1
            encoded = phongfit.srgb_encode(out) if self.encoding == "srgb" else out
            encoded = np.round(encoded * levels) / levels
            out = phongfit.srgb_decode(encoded) if self.encoding == "srgb" else encoded
        return out


def render_images(scene: SynthScene, params, lights_per_image, sensor=None, seed=0,
                  model="phong"):
    """The observed images of a scene, one per entry of `lights_per_image`."""
    rng = np.random.default_rng(seed)
    sensor = sensor or Sensor()
    pf_scene = scene.phongfit_scene()
    return [sensor.apply(np.asarray(phongfit.render(params, pf_scene, lights=lights,
                                                    model=model)), rng)
            for lights in lights_per_image]


@dataclasses.dataclass(frozen=True)
class Problem:
    """A random fitting problem with its truth."""

    scene: phongfit.Scene
    truth: phongfit.PhongParams
    images: list
    lights: list
    known: dict


def random_problem(seed: int, *, size: int = 32, noise: float = 0.0, num_lights=None,
                   shape=None, h=(1.0, 200.0)) -> Problem:
    """A seeded random problem in the core issue's ranges: coefficients in [0, 1], h in
    [1, 200], intensities in [0.1, 2], 1-8 lights, a visible highlight, Ia and IL[0] known."""
    rng = np.random.default_rng(seed)
    num_lights = num_lights or int(rng.integers(1, 9))
    shape = shape or str(rng.choice(["sphere", "plane-sphere", "cylinder"]))
    kind = str(rng.choice(["point", "directional"]))
    camera = Pinhole(eye=tuple(_unit(rng.normal(size=3) * [0.3, 0.3, 0.1] + [0, 0.2, 1]) * 4))
    scene = make_scene(shape, size=size, num_lights=num_lights, camera=camera,
                       seed=int(rng.integers(2**31)), light_kind=kind)
    material = random_material(rng, coefficient=(0.05, 1.0), h=h)
    truth = make_params(material, num_lights, rng)
    images = render_images(scene, truth, [None], Sensor(read_noise=noise, clip=False),
                           seed=int(rng.integers(2**31)))
    known = {"Ia": np.asarray(truth.Ia).tolist(),
             "IL": [np.asarray(truth.IL[0]).tolist()] + [None] * (num_lights - 1)}
    return Problem(scene.phongfit_scene(), truth, images, [None], known)
