"""Cameras and analytic shapes, ray cast into a G-buffer (NumPy, on the host)."""

from __future__ import annotations

import dataclasses

import numpy as np

import phongfit


def _unit(v) -> np.ndarray:
    v = np.asarray(v, dtype=float)
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


@dataclasses.dataclass(frozen=True)
class Pinhole:
    """A pinhole camera at `eye` looking at `target`, vertical field of view `fov` degrees."""

    eye: tuple = (0.0, 0.0, 4.0)
    target: tuple = (0.0, 0.0, 0.0)
    fov: float = 35.0
    up: tuple = (0.0, 1.0, 0.0)

    def basis(self):
        """(right, up, forward) unit vectors of the image plane and the optical axis."""
        forward = _unit(np.subtract(self.target, self.eye))
        right = _unit(np.cross(forward, self.up))
        return right, np.cross(right, forward), forward

    def rays(self, size: int):
        right, up, forward = self.basis()
        half = np.tan(np.radians(self.fov) / 2)
        s = (np.arange(size) + 0.5) / size * 2 - 1
        x, y = np.meshgrid(s * half, -s * half)
        direction = _unit(forward + x[..., None] * right + y[..., None] * up)
        origin = np.broadcast_to(np.asarray(self.eye, float), direction.shape)
        return origin, direction

    def image_coordinates(self, points):
        """(x, y) of world points on the image, in [-1, 1] across the field of view."""
        right, up, forward = self.basis()
        rel = points - np.asarray(self.eye)
        depth = np.maximum(rel @ forward, 1e-9)
        half = np.tan(np.radians(self.fov) / 2)
        return (rel @ right) / depth / half, (rel @ up) / depth / half

    def phongfit_camera(self):
        return phongfit.EyeCamera(self.eye)

    def opencv(self, size: int) -> dict:
        """OpenCV `K`, world-to-camera `R`, `t` of this camera at `size` x `size` pixels,
        whose pixel centre rays are `rays(size)`'s (OpenCV puts column j's centre at j)."""
        right, up, forward = self.basis()
        focal = size / (2 * np.tan(np.radians(self.fov) / 2))
        K = [[focal, 0.0, size / 2 - 0.5], [0.0, focal, size / 2 - 0.5], [0.0, 0.0, 1.0]]
        R = np.stack([right, -up, forward])
        t = -R @ np.asarray(self.eye, float)
        return {"K": K, "R": R.tolist(), "t": t.tolist()}

    def to_json(self):
        return {"eye": [float(v) for v in self.eye]}


@dataclasses.dataclass(frozen=True)
class Orthographic:
    """A distant viewer along `view_dir` (surface towards viewer), `extent` wide."""

    view_dir: tuple = (0.0, 0.0, 1.0)
    extent: float = 2.4
    up: tuple = (0.0, 1.0, 0.0)

    def basis(self):
        """(right, up, back) unit vectors: the image plane, and towards the viewer."""
        back = _unit(self.view_dir)
        up = np.asarray(self.up, float)
        if abs(np.dot(up, back)) > 0.99:
            up = np.array([1.0, 0.0, 0.0])
        right = _unit(np.cross(up, back))
        return right, np.cross(back, right), back

    def rays(self, size: int):
        right, up, back = self.basis()
        s = ((np.arange(size) + 0.5) / size * 2 - 1) * self.extent / 2
        x, y = np.meshgrid(s, -s)
        origin = 10 * back + x[..., None] * right + y[..., None] * up
        return origin, np.broadcast_to(-back, origin.shape)

    def image_coordinates(self, points):
        """(x, y) of world points on the image, in [-1, 1] across `extent`."""
        right, up, _ = self.basis()
        return (points @ right) / (self.extent / 2), (points @ up) / (self.extent / 2)

    def phongfit_camera(self):
        return phongfit.DistantCamera(self.view_dir)

    def to_json(self):
        return {"view_dir": [float(v) for v in _unit(self.view_dir)]}


@dataclasses.dataclass(frozen=True)
class Sphere:
    center: tuple = (0.0, 0.0, 0.0)
    radius: float = 1.0

    def intersect(self, origin, direction):
        oc = origin - np.asarray(self.center)
        b = np.sum(oc * direction, -1)
        c = np.sum(oc * oc, -1) - self.radius**2
        disc = b * b - c
        root = np.sqrt(np.where(disc >= 0, disc, 0))
        t = np.where(-b - root > 1e-9, -b - root, -b + root)
        t = np.where((disc >= 0) & (t > 1e-9), t, np.inf)
        point = origin + np.where(np.isfinite(t), t, 0)[..., None] * direction
        return t, (point - np.asarray(self.center)) / self.radius


@dataclasses.dataclass(frozen=True)
class Plane:
    """The plane through `point` with `normal`, limited to a square of half-size `half`."""

    point: tuple = (0.0, -1.0, 0.0)
    normal: tuple = (0.0, 1.0, 0.0)
    half: float = 3.0

    def intersect(self, origin, direction):
        n = _unit(self.normal)
        denom = direction @ n
        safe = np.where(np.abs(denom) > 1e-12, denom, 1)
        t = ((np.asarray(self.point) - origin) @ n) / safe
        point = origin + t[..., None] * direction
        offset = point - np.asarray(self.point)
        inside = np.max(np.abs(offset - (offset @ n)[..., None] * n), axis=-1) <= self.half
        t = np.where((np.abs(denom) > 1e-12) & (t > 1e-9) & inside, t, np.inf)
        return t, np.broadcast_to(n, point.shape)


@dataclasses.dataclass(frozen=True)
class Cylinder:
    """A capped cylinder along unit `axis` through `center`."""

    center: tuple = (0.0, 0.0, 0.0)
    axis: tuple = (0.0, 1.0, 0.0)
    radius: float = 0.8
    height: float = 1.6

    def intersect(self, origin, direction):
        a = _unit(self.axis)
        oc = origin - np.asarray(self.center)
        d_perp = direction - (direction @ a)[..., None] * a
        o_perp = oc - (oc @ a)[..., None] * a
        qa = np.sum(d_perp**2, -1)
        qb = np.sum(d_perp * o_perp, -1)
        qc = np.sum(o_perp**2, -1) - self.radius**2
        disc = qb**2 - qa * qc
        root = np.sqrt(np.where(disc >= 0, disc, 0))
        safe_qa = np.where(qa > 1e-12, qa, 1)
        best_t = np.full(origin.shape[:-1], np.inf)
        best_n = np.zeros(origin.shape)
        for t in ((-qb - root) / safe_qa, (-qb + root) / safe_qa):
            p = oc + t[..., None] * direction
            along = p @ a
            ok = (disc >= 0) & (qa > 1e-12) & (t > 1e-9) & (np.abs(along) <= self.height / 2)
            n = p - along[..., None] * a
            best_n = np.where((ok & (t < best_t))[..., None], n / self.radius, best_n)
            best_t = np.where(ok & (t < best_t), t, best_t)
        for sign in (1.0, -1.0):
            cap = Plane(tuple(np.asarray(self.center) + sign * a * self.height / 2),
                        tuple(sign * a), half=np.inf)
            t, n = cap.intersect(origin, direction)
            p = oc + np.where(np.isfinite(t), t, 0)[..., None] * direction
            ok = np.isfinite(t) & (np.sum((p - (p @ a)[..., None] * a) ** 2, -1)
                                   <= self.radius**2)
            best_n = np.where((ok & (t < best_t))[..., None], n, best_n)
            best_t = np.where(ok & (t < best_t), t, best_t)
        return best_t, best_n


@dataclasses.dataclass(frozen=True)
class Torus:
    """A torus around the y axis through `center`: tube radius `minor` at distance `major`."""

    center: tuple = (0.0, 0.0, 0.0)
    major: float = 0.8
    minor: float = 0.35

    def _distance(self, p):
        ring = np.hypot(p[..., 0], p[..., 2]) - self.major
        return np.hypot(ring, p[..., 1]) - self.minor

    def intersect(self, origin, direction):
        """Sphere tracing on the exact distance function, then Newton steps on the quartic
        `(|p_xz| - R)^2 + y^2 - r^2 = 0` along the ray for full precision."""
        o = origin - np.asarray(self.center)
        bound = Sphere((0.0, 0.0, 0.0), self.major + self.minor + 1e-6)
        t_in, _ = bound.intersect(o, direction)
        hit = np.isfinite(t_in)
        t = np.where(hit, t_in, 0.0)
        t_max = t + 2 * (self.major + self.minor) + 1e-6
        for _ in range(400):
            d = self._distance(o + t[..., None] * direction)
            t = np.where(hit, t + d, t)
        for _ in range(4):
            p = o + t[..., None] * direction
            radial = np.hypot(p[..., 0], p[..., 2])
            f = (radial - self.major) ** 2 + p[..., 1] ** 2 - self.minor**2
            grad = np.stack([2 * (radial - self.major) * p[..., 0] / np.maximum(radial, 1e-12),
                             2 * p[..., 1],
                             2 * (radial - self.major) * p[..., 2] / np.maximum(radial, 1e-12)],
                            -1)
            slope = np.sum(grad * direction, -1)
            t = t - np.where(np.abs(slope) > 1e-12, f / np.where(np.abs(slope) > 1e-12, slope,
                                                                 1), 0)
        p = o + t[..., None] * direction
        ok = hit & (np.abs(self._distance(p)) < 1e-7) & (t < t_max) & (t > 1e-9)
        radial = np.maximum(np.hypot(p[..., 0], p[..., 2]), 1e-12)
        core = self.major * np.stack([p[..., 0] / radial, np.zeros_like(radial),
                                      p[..., 2] / radial], -1)
        return np.where(ok, t, np.inf), (p - core) / self.minor


def ray_cast(shapes, origin, direction):
    """`(t, normal, which)`: nearest hit over `shapes` per ray (`t = inf`: no hit)."""
    best_t = np.full(origin.shape[:-1], np.inf)
    best_n = np.zeros(origin.shape)
    which = np.full(origin.shape[:-1], -1)
    for i, shape in enumerate(shapes):
        t, n = shape.intersect(origin, direction)
        closer = t < best_t
        best_t = np.where(closer, t, best_t)
        best_n = np.where(closer[..., None], n, best_n)
        which = np.where(closer, i, which)
    return best_t, best_n, which


def gbuffer_arrays(shapes, camera, size: int):
    """`(position, normal, mask)` of the shapes seen through `camera`, `size` x `size`."""
    origin, direction = camera.rays(size)
    t, normal, _ = ray_cast(shapes, origin, direction)
    mask = np.isfinite(t)
    position = origin + np.where(mask, t, 0)[..., None] * direction
    position = np.where(mask[..., None], position, 0)
    normal = np.where(mask[..., None], _unit(np.where(mask[..., None], normal, 1)), 0)
    return position, normal, mask


def shadow_visibility(shapes, position, normal, mask, lights) -> np.ndarray:
    """`(H, W, M)`: 1 where light m reaches the point unblocked by any shape."""
    vis = np.ones((*mask.shape, len(lights)))
    origin = position + 1e-6 * normal
    for m, light in enumerate(lights):
        if light["type"] == "point":
            to_light = np.asarray(light["position"], float) - origin
            distance = np.linalg.norm(to_light, axis=-1)
            direction = to_light / np.where(distance > 0, distance, 1)[..., None]
        else:
            direction = np.broadcast_to(_unit(light["direction"]), origin.shape)
            distance = np.full(mask.shape, np.inf)
        t, _, _ = ray_cast(shapes, origin + 1e-4 * direction, direction)
        vis[..., m] = np.where(mask & (t < distance), 0.0, 1.0)
    return vis


def project(camera, points: np.ndarray, size: int) -> np.ndarray:
    """Pixel coordinates `(column, row)` of world points seen by `camera`."""
    x, y = camera.image_coordinates(points)
    return np.stack([(x + 1) / 2 * size - 0.5, (1 - y) / 2 * size - 0.5], axis=-1)
