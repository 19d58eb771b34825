"""Triangle meshes: rasterised on the CPU with a depth buffer and interpolated vertex
normals; from OBJ/PLY files or implicit surfaces (scikit-image's marching cubes)."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
from skimage import measure

from ._geometry import _unit, project


@dataclasses.dataclass(frozen=True)
class Mesh:
    """Vertices `(V, 3)`, triangles `(F, 3)` and unit vertex normals `(V, 3)`."""

    vertices: np.ndarray
    faces: np.ndarray
    normals: np.ndarray

    @classmethod
    def from_faces(cls, vertices, faces) -> Mesh:
        """A mesh with area-weighted vertex normals (faces wound counter-clockwise)."""
        vertices, faces = np.asarray(vertices, float), np.asarray(faces, int)
        a, b, c = (vertices[faces[:, i]] for i in range(3))
        face_normals = np.cross(b - a, c - a)
        normals = np.zeros_like(vertices)
        for i in range(3):
            np.add.at(normals, faces[:, i], face_normals)
        return cls(vertices, faces, _unit(normals + 1e-300))


def implicit_mesh(function, bounds: float = 1.5, resolution: int = 64) -> Mesh:
    """The surface `function(x, y, z) = 0` (negative inside) in the cube `[-bounds, bounds]^3`,
    by marching cubes; normals follow the function's gradient (outwards)."""
    axis = np.linspace(-bounds, bounds, resolution)
    x, y, z = np.meshgrid(axis, axis, axis, indexing="ij")
    step = axis[1] - axis[0]
    verts, faces, _, _ = measure.marching_cubes(function(x, y, z), level=0.0,
                                                spacing=(step, step, step))
    verts = verts - bounds
    # Normals from the function's own gradient (central differences): outwards for a function
    # that is negative inside, whatever convention the mesher uses.
    h = 1e-5
    gradient = np.stack([(function(*(verts + h * e).T) - function(*(verts - h * e).T)) / (2 * h)
                         for e in np.eye(3)], axis=-1)
    return Mesh(verts, faces, _unit(gradient))


def torus_function(major: float = 0.8, minor: float = 0.35):
    return lambda x, y, z: (np.sqrt(x**2 + z**2) - major) ** 2 + y**2 - minor**2


def load_mesh(path) -> Mesh:
    """A triangle mesh from an OBJ or ASCII PLY file (polygons are fanned into triangles)."""
    path = Path(path)
    text = path.read_text()
    if path.suffix.lower() == ".obj":
        return _parse_obj(text)
    if path.suffix.lower() == ".ply":
        return _parse_ply(text)
    raise ValueError(f"{path}: unknown mesh format (expected .obj or .ply)")


def _fan(polygon):
    return [(polygon[0], polygon[i], polygon[i + 1]) for i in range(1, len(polygon) - 1)]


def _parse_obj(text: str) -> Mesh:
    vertices, faces = [], []
    for line in text.splitlines():
        parts = line.split()
        if not parts:
            continue
        if parts[0] == "v":
            vertices.append([float(v) for v in parts[1:4]])
        elif parts[0] == "f":
            index = [int(p.split("/")[0]) for p in parts[1:]]
            index = [i - 1 if i > 0 else len(vertices) + i for i in index]
            faces.extend(_fan(index))
    return Mesh.from_faces(vertices, faces)


def _parse_ply(text: str) -> Mesh:
    lines = text.splitlines()
    if not lines or lines[0].strip() != "ply" or "format ascii" not in text[:200]:
        raise ValueError("only ASCII PLY files are read")
    counts, end = {}, 0
    for i, line in enumerate(lines):
        parts = line.split()
        if parts[:1] == ["element"]:
            counts[parts[1]] = int(parts[2])
        if line.strip() == "end_header":
            end = i + 1
            break
    body = lines[end:]
    nv, nf = counts.get("vertex", 0), counts.get("face", 0)
    vertices = [[float(v) for v in row.split()[:3]] for row in body[:nv]]
    faces = []
    for row in body[nv : nv + nf]:
        values = [int(v) for v in row.split()]
        faces.extend(_fan(values[1 : 1 + values[0]]))
    return Mesh.from_faces(vertices, faces)


def rasterize(mesh: Mesh, camera, size: int):
    """`(position, normal, mask)` of the mesh seen through `camera`.

    Each triangle's screen bounding box picks candidate pixels; the pixel's ray is then
    intersected with the triangle exactly (Moller-Trumbore), so positions and barycentric
    normal interpolation are correct for perspective and orthographic cameras alike."""
    origin, direction = camera.rays(size)
    depth = np.full((size, size), np.inf)
    position = np.zeros((size, size, 3))
    normal = np.zeros((size, size, 3))
    pixels = project(camera, mesh.vertices, size)
    for face in mesh.faces:
        corners = pixels[face]
        c0, r0 = np.maximum(np.floor(corners.min(0)).astype(int), 0)
        c1, r1 = np.minimum(np.ceil(corners.max(0)).astype(int), size - 1)
        if c0 > c1 or r0 > r1:
            continue
        o = origin[r0 : r1 + 1, c0 : c1 + 1]
        d = direction[r0 : r1 + 1, c0 : c1 + 1]
        a, b, c = mesh.vertices[face]
        t, u, v = _ray_triangle(o, d, a, b, c)
        region = depth[r0 : r1 + 1, c0 : c1 + 1]
        hit = np.isfinite(t) & (t < region)
        if not hit.any():
            continue
        region[hit] = t[hit]
        na, nb, nc = mesh.normals[face]
        n = (1 - u - v)[..., None] * na + u[..., None] * nb + v[..., None] * nc
        position[r0 : r1 + 1, c0 : c1 + 1][hit] = (o + t[..., None] * d)[hit]
        normal[r0 : r1 + 1, c0 : c1 + 1][hit] = _unit(n[hit])
    return position, normal, np.isfinite(depth)


def _ray_triangle(origin, direction, a, b, c):
    edge1, edge2 = b - a, c - a
    p = np.cross(direction, edge2)
    det = p @ edge1
    ok = np.abs(det) > 1e-12
    inv = 1 / np.where(ok, det, 1)
    s = origin - a
    u = np.sum(s * p, -1) * inv
    q = np.cross(s, edge1)
    v = np.sum(direction * q, -1) * inv
    t = (q @ edge2) * inv
    eps = 1e-9
    inside = ok & (u >= -eps) & (v >= -eps) & (u + v <= 1 + eps) & (t > 1e-9)
    return np.where(inside, t, np.inf), u, v
