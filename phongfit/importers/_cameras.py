"""Calibrated pinhole cameras for the mesh importer: OpenCV `K`, `R`, `t` per image from a
JSON file, or COLMAP's `cameras.txt` / `images.txt` (PINHOLE, SIMPLE_PINHOLE)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .._errors import InputError
from ..io._dataset import _read_json

ROTATION_TOLERANCE = 1e-4  # R R^T within this of the identity

def _matrix(value, shape, field, file):
    try:
        array = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        array = np.zeros(0)
    if array.shape != shape or not np.all(np.isfinite(array)):
        raise InputError(f"expected {' x '.join(map(str, shape))} finite numbers, got "
                         f"{value!r}", file=file, field=field)
    return array


class Pinhole:
    """An OpenCV pinhole camera: `K`, world-to-camera `R`, `t`, and the image's size."""

    def __init__(self, K, R, t, shape, *, field: str, file: str):
        self.K = _matrix(K, (3, 3), f"{field}.K", file)
        self.R = _matrix(R, (3, 3), f"{field}.R", file)
        self.t = _matrix(t, (3,), f"{field}.t", file)
        self.shape = tuple(shape)
        fx, fy = self.K[0, 0], self.K[1, 1]
        if not (fx > 0 and fy > 0) or not np.allclose(self.K[2], [0, 0, 1]) \
                or self.K[1, 0] != 0:
            raise InputError(f"expected intrinsics [[fx, s, cx], [0, fy, cy], [0, 0, 1]] with "
                             f"fx, fy > 0, got {self.K.tolist()}", file=file, field=f"{field}.K")
        off = np.abs(self.R @ self.R.T - np.eye(3)).max()
        if off > ROTATION_TOLERANCE or np.linalg.det(self.R) < 0:
            raise InputError(f"expected a rotation (R R^T = I, det R = 1); R R^T is off by "
                             f"{off:.2g}, det R = {np.linalg.det(self.R):.3g}", file=file,
                             field=f"{field}.R")

    @property
    def centre(self) -> np.ndarray:
        return -self.R.T @ self.t

    def key(self) -> tuple:
        return (*self.K.ravel(), *self.R.ravel(), *self.t, *self.shape)

    def rays(self) -> tuple[np.ndarray, np.ndarray]:
        """Origins and unit directions `(H*W, 3)`, through each pixel's centre, row-major."""
        height, width = self.shape
        rows, cols = np.meshgrid(np.arange(height), np.arange(width), indexing="ij")
        pixels = np.stack([cols.ravel(), rows.ravel(), np.ones(rows.size)], axis=0)
        direction = (self.R.T @ np.linalg.solve(self.K, pixels)).T
        direction /= np.linalg.norm(direction, axis=1, keepdims=True)
        return np.broadcast_to(self.centre, direction.shape), direction


def _json_cameras(path: Path, image_dir: Path):
    doc = _read_json(path)
    entries = doc.get("images") if isinstance(doc, dict) else doc
    if not isinstance(entries, list) or not entries:
        raise InputError('expected {"images": [{"file", "K", "R", "t"}, ...]}', file=str(path),
                         field="images")
    out = []
    for i, entry in enumerate(entries):
        field = f"images[{i}]"
        if not isinstance(entry, dict) or not isinstance(entry.get("file"), str):
            raise InputError('expected an object with "file", "K", "R" and "t"',
                             file=str(path), field=field)
        for key in ("K", "R", "t"):
            if key not in entry:
                raise InputError(f'missing "{key}"', file=str(path), field=field)
        out.append((image_dir / entry["file"], entry, field, entry.get("lights")))
    return out


def _colmap_lines(path: Path) -> list[tuple[int, list[str]]]:
    if not path.is_file():
        raise InputError("the file does not exist", file=str(path))
    return [(number, line.split()) for number, line in enumerate(path.read_text().splitlines(), 1)
            if line.strip() and not line.lstrip().startswith("#")]


def _colmap_cameras(folder: Path, image_dir: Path, on_by_name: dict):
    """COLMAP's text model: cameras.txt (intrinsics) and images.txt (poses; each image takes
    two lines, the second its 2D points)."""
    file = folder / "cameras.txt"
    intrinsics = {}
    for number, words in _colmap_lines(file):
        try:
            camera_id, model = int(words[0]), words[1]
            width, height = int(words[2]), int(words[3])
            params = [float(x) for x in words[4:]]
        except (IndexError, ValueError):
            raise InputError("expected CAMERA_ID MODEL WIDTH HEIGHT PARAMS[]", file=str(file),
                             field=f"line {number}") from None
        if model == "PINHOLE" and len(params) == 4:
            fx, fy, cx, cy = params
        elif model == "SIMPLE_PINHOLE" and len(params) == 3:
            (fx, cx, cy), fy = params, params[0]
        else:
            raise InputError(f"camera model {model} with {len(params)} parameters: expected "
                             "PINHOLE (fx fy cx cy) or SIMPLE_PINHOLE (f cx cy), "
                             "distortion-free", file=str(file), field=f"line {number}")
        # COLMAP puts a pixel's centre at (j + 0.5, i + 0.5); OpenCV at (j, i).
        intrinsics[camera_id] = ([[fx, 0, cx - 0.5], [0, fy, cy - 0.5], [0, 0, 1]],
                                 (height, width))
    file = folder / "images.txt"
    lines = _colmap_lines(folder / "images.txt")
    out = []
    # Every image takes two lines; its 2D points' line may be empty, and empty lines were
    # dropped, so an image line is told by its ten fields ending in a name.
    for number, words in lines:
        if len(words) != 10:
            continue
        try:
            qw, qx, qy, qz, tx, ty, tz = (float(x) for x in words[1:8])
            camera_id = int(words[8])
        except ValueError:
            raise InputError("expected IMAGE_ID QW QX QY QZ TX TY TZ CAMERA_ID NAME",
                             file=str(file), field=f"line {number}") from None
        if camera_id not in intrinsics:
            raise InputError(f"camera {camera_id} is not in cameras.txt", file=str(file),
                             field=f"line {number}")
        K, shape = intrinsics[camera_id]
        norm = np.sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
        if not norm > 0:
            raise InputError("the rotation quaternion is zero", file=str(file),
                             field=f"line {number}")
        qw, qx, qy, qz = qw / norm, qx / norm, qy / norm, qz / norm
        R = [[1 - 2 * (qy * qy + qz * qz), 2 * (qx * qy - qz * qw), 2 * (qx * qz + qy * qw)],
             [2 * (qx * qy + qz * qw), 1 - 2 * (qx * qx + qz * qz), 2 * (qy * qz - qx * qw)],
             [2 * (qx * qz - qy * qw), 2 * (qy * qz + qx * qw), 1 - 2 * (qx * qx + qy * qy)]]
        name = words[9]
        entry = {"K": K, "R": R, "t": [tx, ty, tz], "shape": shape}
        out.append((image_dir / name, entry, f"line {number}", on_by_name.get(name)))
    if not out:
        raise InputError("no image line (IMAGE_ID QW QX QY QZ TX TY TZ CAMERA_ID NAME)",
                         file=str(file))
    return out, str(file)
