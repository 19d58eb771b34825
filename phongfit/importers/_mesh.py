"""A triangle mesh seen by calibrated pinhole cameras, imported as a (multi-view) dataset.

The mesh (OBJ, PLY, glTF/GLB, or anything else trimesh reads) is in world units. Each image
has an OpenCV pinhole camera, distortion-free: intrinsics `K`, and the world-to-camera
rotation `R` and translation `t` (a world point X is at `R X + t` in the camera frame, x to
the right, y down, z forward; the pixel of column j, row i has its centre at (j, i)). Images
taken from the same camera (the same `K`, `R`, `t` and size) share one view; each view is
rasterised by ray casting into a G-buffer (the first surface along each pixel's centre ray:
its position, its normal, the mask), with per-light visibility from shadow rays.

Cameras come as a JSON file (`{"images": [{"file", "K", "R", "t", "lights"}]}`, `lights` the
indices of the lights on, default all) or as COLMAP's `cameras.txt` / `images.txt` (a folder
holding both; models PINHOLE and SIMPLE_PINHOLE). Lights come as a JSON file
(`{"lights": [...], "known": {...}}` in the dataset format's terms; with COLMAP cameras, an
optional `"images": {"NAME": [lights]}` says which are on in each image).

Normals: `"smooth"` interpolates the mesh's vertex normals across each triangle
(barycentric), `"face"` takes the triangle's own. A surface seen from its back (an open mesh,
a plane) is shaded as two-sided: its normal is turned toward the camera.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

from .._errors import InputError
from .._scene import EyeCamera, GBuffer, Scene
from ..io._dataset import _check_known, _lights, _read_json
from ..io._imageio import read_image_and_range
from ..io._save import save_dataset
from ._cameras import Pinhole, _colmap_cameras, _json_cameras

EXTRA = "pip install 'phongfit[mesh]'"
NORMALS = ("smooth", "face")


def _trimesh():
    try:
        import trimesh
    except ImportError:
        raise InputError(f"importing a mesh needs trimesh, which is not installed: {EXTRA}",
                         field="mesh") from None
    return trimesh


def load_mesh(path):
    """The triangle mesh of `path`, its vertices as given, face indices checked."""
    trimesh = _trimesh()
    path = Path(path)
    if not path.is_file():
        raise InputError("the mesh file does not exist", file=str(path))
    _check_obj_faces(path)
    try:
        mesh = trimesh.load(path, force="mesh", process=False)
    except Exception as error:  # each of trimesh's loaders raises its own errors
        raise InputError(f"cannot read the mesh ({type(error).__name__}: {error})",
                         file=str(path)) from None
    faces = np.asarray(getattr(mesh, "faces", np.zeros((0, 3))))
    vertices = np.asarray(getattr(mesh, "vertices", np.zeros((0, 3))))
    if faces.size == 0 or vertices.size == 0:
        raise InputError("the mesh has no triangles", file=str(path))
    bad = np.flatnonzero((faces < 0).any(axis=1) | (faces >= len(vertices)).any(axis=1))
    if bad.size:
        raise InputError(f"face {bad[0]} has a vertex index out of range ({faces[bad[0]]}; "
                         f"the mesh has {len(vertices)} vertices)", file=str(path),
                         field=f"face {bad[0]}")
    if not np.all(np.isfinite(vertices)):
        raise InputError("a vertex is not finite", file=str(path))
    return mesh


def _check_obj_faces(path: Path) -> None:
    """An OBJ face that names a vertex the file does not have, by its line (trimesh would
    drop it or fail without saying where)."""
    if path.suffix.lower() != ".obj":
        return
    try:
        lines = path.read_text().splitlines()
    except (OSError, UnicodeDecodeError) as error:
        raise InputError(f"cannot read it ({error})", file=str(path)) from None
    vertices = 0
    for number, line in enumerate(lines, 1):
        words = line.split()
        if not words:
            continue
        if words[0] == "v":
            vertices += 1
        elif words[0] == "f":
            for word in words[1:]:
                try:
                    index = int(word.split("/")[0])
                except ValueError:
                    raise InputError(f"expected vertex indices, got {line.strip()!r}",
                                     file=str(path), field=f"line {number}") from None
                resolved = index - 1 if index > 0 else vertices + index
                if index == 0 or not 0 <= resolved < vertices:
                    raise InputError(f"face vertex index {index} is out of range ("
                                     f"{vertices} vertices so far)", file=str(path),
                                     field=f"line {number}")


def _hits(mesh, origin, direction):
    """Per ray, the first hit: `(hit, point, triangle)`."""
    hit = np.zeros(len(origin), bool)
    point = np.zeros((len(origin), 3))
    triangle = np.zeros(len(origin), int)
    locations, rays, triangles = mesh.ray.intersects_location(origin, direction,
                                                              multiple_hits=False)
    hit[rays] = True
    point[rays] = locations
    triangle[rays] = triangles
    return hit, point, triangle


def rasterize(mesh, camera: Pinhole, normals: str = "smooth"):
    """`(position, normal, mask)` of `mesh` seen by `camera`, each `(H, W, ...)`."""
    trimesh = _trimesh()
    origin, direction = camera.rays()
    hit, point, triangle = _hits(mesh, origin, direction)
    if normals == "face":
        normal = np.asarray(mesh.face_normals)[triangle]
    else:
        corners = np.asarray(mesh.triangles)[triangle[hit]]
        weights = trimesh.triangles.points_to_barycentric(corners, point[hit])
        at = np.asarray(mesh.vertex_normals)[np.asarray(mesh.faces)[triangle[hit]]]
        normal = np.zeros_like(point)
        normal[hit] = np.einsum("pk,pkc->pc", weights, at)
    length = np.linalg.norm(normal, axis=1, keepdims=True)
    normal = np.where(hit[:, None], normal / np.where(length > 0, length, 1), 0)
    # Two-sided: a surface seen from its back is shaded from the side the camera sees.
    facing = np.sum(normal * direction, axis=1) > 0
    normal[facing] *= -1
    height, width = camera.shape
    return (point.reshape(height, width, 3), normal.reshape(height, width, 3),
            hit.reshape(height, width))


def shadow_visibility(mesh, position, normal, mask, lights, needed) -> np.ndarray:
    """`(H, W, M)` 1 where light m reaches the surface point, 0 where the mesh blocks it,
    for the lights `needed` (1 for the others, which no image of the view turns on)."""
    scale = float(np.max(mesh.extents)) if len(mesh.vertices) else 1.0
    eps = 1e-6 * max(scale, 1e-12)
    points = position[mask]
    origin = points + eps * normal[mask]
    visibility = np.ones((*mask.shape, len(lights)))
    for k in needed:
        light = lights[k]
        if hasattr(light, "position"):
            toward = np.asarray(light.position, float) - origin
            distance = np.linalg.norm(toward, axis=1)
            toward /= np.where(distance > 0, distance, 1)[:, None]
        else:
            toward = np.broadcast_to(np.asarray(light.direction, float), origin.shape)
            distance = np.full(len(origin), np.inf)
        start = origin + eps * toward
        hit, point, _ = _hits(mesh, start, np.ascontiguousarray(toward))
        blocked = hit & (np.linalg.norm(point - start, axis=1) < distance - 2 * eps)
        layer = np.ones(mask.shape)
        layer[mask] = np.where(blocked, 0.0, 1.0)
        visibility[..., k] = layer
    return visibility


@dataclasses.dataclass(frozen=True)
class MeshCapture:
    """A mesh capture, read: the scene (multi-view where the cameras differ), and per image
    its file, the lights on (None: all), its view and whether its size was read from the
    file (else its camera entry gave it); the known values of the lights file."""

    scene: Scene
    files: tuple[Path, ...]
    lights: tuple
    views: tuple[int, ...]
    known: dict | None
    sized_from_file: tuple[bool, ...] = ()


def mesh_capture(mesh_path, cameras, lights_path, *, image_dir=None,
                 normals: str = "smooth", shadows: bool = True) -> MeshCapture:
    """Read a mesh, calibrated cameras (a JSON file, or a COLMAP folder with cameras.txt and
    images.txt) and lights (a JSON file), and rasterise every view (module docstring).

    `image_dir`: where the images' files are (default: the cameras file's folder). An image
    whose JSON entry gives `"width"` and `"height"` need not exist yet (a capture to be made,
    or rendered); others are read for their size. `shadows`: compute per-light visibility
    (off: none, every light reaches every point)."""
    if normals not in NORMALS:
        raise InputError(f"expected one of {', '.join(NORMALS)}, got {normals!r}",
                         field="normals")
    cameras = Path(cameras)
    lights_path = Path(lights_path)
    light_doc = _read_json(lights_path)
    light_list = light_doc.get("lights") if isinstance(light_doc, dict) else light_doc
    lights = _lights(light_list, str(lights_path))
    known = light_doc.get("known") if isinstance(light_doc, dict) else None
    _check_known(known, len(lights), str(lights_path))
    on_by_name = light_doc.get("images", {}) if isinstance(light_doc, dict) else {}
    if not isinstance(on_by_name, dict):
        raise InputError('expected {"NAME": [light indices], ...}', file=str(lights_path),
                         field="images")
    if cameras.is_dir():
        image_dir = Path(image_dir) if image_dir is not None else cameras
        entries, cameras_file = _colmap_cameras(cameras, image_dir, on_by_name)
    else:
        image_dir = Path(image_dir) if image_dir is not None else cameras.parent
        entries, cameras_file = _json_cameras(cameras, image_dir), str(cameras)
    mesh = load_mesh(mesh_path)
    views, keys, view_of, on, files, from_file = [], {}, [], [], [], []
    for path, entry, field, lights_on in entries:
        declared = "shape" in entry or "width" in entry or "height" in entry
        camera = Pinhole(entry["K"], entry["R"], entry["t"], _image_shape(path, entry, field,
                                                                          cameras_file),
                         field=field, file=cameras_file)
        from_file.append(not declared)
        if lights_on is not None and (not isinstance(lights_on, list) or not all(
                isinstance(k, int) and not isinstance(k, bool) and 0 <= k < len(lights)
                for k in lights_on)):
            raise InputError(f"expected light indices 0 to {len(lights) - 1}, got "
                             f"{lights_on!r}", file=cameras_file, field=f"{field}.lights")
        view = keys.setdefault(camera.key(), len(views))
        if view == len(views):
            views.append(camera)
        view_of.append(view)
        on.append(None if lights_on is None else tuple(lights_on))
        files.append(path)
    if len({path.name for path in files}) != len(files):
        raise InputError("two images have the same file name", file=cameras_file)
    pairs = []
    for v, camera in enumerate(views):
        position, normal, mask = rasterize(mesh, camera, normals)
        if not mask.any():
            raise InputError(f"view {v}'s camera does not see the mesh", file=cameras_file,
                             field=entries[view_of.index(v)][2])
        needed = sorted({k for w, lit in zip(view_of, on) if w == v
                         for k in (range(len(lights)) if lit is None else lit)})
        visibility = (shadow_visibility(mesh, position, normal, mask, lights, needed)
                      if shadows else None)
        pairs.append((EyeCamera(camera.centre), GBuffer(position, normal, mask, visibility)))
    # One camera: a version-1 layout (one G-buffer), which every reader of the format reads.
    camera, gbuffer = pairs[0]
    scene = Scene.from_views(pairs, lights) if len(pairs) > 1 else Scene(camera, lights, gbuffer)
    return MeshCapture(scene, tuple(files), tuple(on), tuple(view_of), known,
                       tuple(from_file))


def _image_shape(path: Path, entry: dict, field: str, file: str) -> tuple[int, int]:
    if "shape" in entry:
        return entry["shape"]
    if "width" in entry or "height" in entry:
        size = (entry.get("height"), entry.get("width"))
        if not all(isinstance(n, int) and not isinstance(n, bool) and n > 0 for n in size):
            raise InputError(f'expected "width" and "height", positive integers, got '
                             f"{size[1]!r} and {size[0]!r}", file=file, field=field)
        return size
    if not path.is_file():
        raise InputError("the image file does not exist", file=str(path))
    return read_image_and_range(path, "linear")[0].shape[:2]


def import_mesh(mesh_path, cameras, lights_path, out, *, image_dir=None,
                normals: str = "smooth", shadows: bool = True, encoding: str | None = None,
                overwrite: bool = False) -> Path:
    """Write a dataset from a mesh capture (`mesh_capture`, which takes the same arguments):
    the G-buffer of each view and the images' files, copied as they are. `encoding`: the
    images' (default: their format's, sRGB for integer files)."""
    capture = mesh_capture(mesh_path, cameras, lights_path, image_dir=image_dir,
                           normals=normals, shadows=shadows)
    for path, view, read in zip(capture.files, capture.views, capture.sized_from_file):
        if read:  # its size came from the file itself
            continue
        if not path.is_file():
            raise InputError("the image file does not exist", file=str(path))
        shape = read_image_and_range(path, "linear")[0].shape[:2]
        expected = capture.scene.view_shape(view)
        if tuple(shape) != tuple(expected):
            raise InputError(f"image is {shape[0]}x{shape[1]}, its camera's entry says "
                             f"{expected[0]}x{expected[1]}", file=str(path))
    multi = bool(capture.scene.views)
    return save_dataset(out, capture.scene, list(capture.files),
                        lights=list(capture.lights), files=[p.name for p in capture.files],
                        encoding=encoding, known=capture.known,
                        views=list(capture.views) if multi else None, copy=True,
                        overwrite=overwrite)
