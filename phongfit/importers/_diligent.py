"""The DiLiGenT photometric-stereo layout, imported as a dataset.

One object folder holds `filenames.txt` (one image name per line), `light_directions.txt`
(one unit direction toward the light per line), `light_intensities.txt` (one RGB intensity
per line, calibrated relative to one another), `mask.png`, the ground-truth normals
(`Normal_gt.mat`, MATLAB v5, variable `Normal_gt`, H x W x 3; or `Normal_gt.png`, n = 2 v - 1)
and the images, 16-bit linear RGB PNGs. The camera is orthographic, the viewer along +z;
DiLiGenT's frame has x to the right, y up and z toward the camera, which is the dataset's
world frame here: a pixel's position is (column, -row, 0) about the image centre.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .._errors import InputError
from .._scene import DirectionalLight, DistantCamera, GBuffer, Scene
from ..io._imageio import read_image_and_range, read_raw
from ..io._save import save_dataset

UNIT_TOLERANCE = 1e-2  # a light direction further than this from unit length is refused
EXTRA = "pip install 'phongfit[diligent]'"


def _lines(path: Path) -> list[str]:
    if not path.is_file():
        raise InputError("the file does not exist", file=str(path))
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as error:
        raise InputError(f"cannot read it ({error})", file=str(path)) from None
    return [line.strip() for line in text.splitlines() if line.strip()]


def _rows(path: Path, count: int) -> np.ndarray:
    """`count` rows of three numbers, one per line."""
    lines = _lines(path)
    if len(lines) != count:
        raise InputError(f"expected {count} lines (one per image in filenames.txt), got "
                         f"{len(lines)}", file=str(path))
    rows = []
    for number, line in enumerate(lines, 1):
        try:
            row = [float(x) for x in line.replace(",", " ").split()]
        except ValueError:
            row = []
        if len(row) != 3 or not np.all(np.isfinite(row)):
            raise InputError(f"expected three finite numbers, got {line!r}", file=str(path),
                             field=f"line {number}")
        rows.append(row)
    return np.asarray(rows)


def _directions(path: Path, count: int) -> np.ndarray:
    rows = _rows(path, count)
    length = np.linalg.norm(rows, axis=1)
    bad = np.flatnonzero(np.abs(length - 1) > UNIT_TOLERANCE)
    if bad.size:
        raise InputError(f"a light direction must be a unit vector; this one has length "
                         f"{length[bad[0]]:.4g} ({bad.size} such lines)", file=str(path),
                         field=f"line {bad[0] + 1}")
    return rows / length[:, None]


def _intensities(path: Path, count: int) -> np.ndarray:
    rows = _rows(path, count)
    bad = np.flatnonzero(np.any(rows < 0, axis=1) | ~np.any(rows > 0, axis=1))
    if bad.size:
        raise InputError("an intensity must be >= 0 in every channel and > 0 in one",
                         file=str(path), field=f"line {bad[0] + 1}")
    return rows


def _mask(path: Path) -> np.ndarray:
    raw, _ = read_raw(path)
    return (raw.reshape(*raw.shape[:2], -1)[..., 0] > 0) if raw.ndim == 3 else raw > 0


def _normals(root: Path) -> tuple[np.ndarray, Path]:
    mat, png = root / "Normal_gt.mat", root / "Normal_gt.png"
    if mat.is_file():
        try:
            from scipy.io import loadmat
        except ImportError:
            raise InputError(f"reading Normal_gt.mat needs scipy: {EXTRA}",
                             file=str(mat)) from None
        try:
            normals = loadmat(str(mat))["Normal_gt"]
        except KeyError:
            raise InputError("no variable 'Normal_gt' in the file", file=str(mat)) from None
        except Exception as error:  # scipy raises several kinds for a broken file
            raise InputError(f"cannot read it as a MATLAB file ({type(error).__name__}: "
                             f"{error})", file=str(mat)) from None
        return np.asarray(normals, float), mat
    if png.is_file():
        raw, full_range = read_raw(png)
        return 2 * np.asarray(raw, float)[..., :3] / full_range - 1, png
    raise InputError("no ground-truth normals (Normal_gt.mat or Normal_gt.png); phongfit "
                     "needs known geometry and does not estimate normals", file=str(root))


def _gbuffer(root: Path, shape: tuple[int, int]) -> GBuffer:
    mask_path = root / "mask.png"
    mask = _mask(mask_path)
    if mask.shape != shape:
        raise InputError(f"the mask is {mask.shape[0]}x{mask.shape[1]}, the images are "
                         f"{shape[0]}x{shape[1]}", file=str(mask_path))
    normals, source = _normals(root)
    if normals.shape != (*shape, 3):
        raise InputError(f"expected normals of shape ({shape[0]}, {shape[1]}, 3), got "
                         f"{normals.shape}", file=str(source))
    rows, cols = np.indices(shape, dtype=float)
    position = np.stack([cols - (shape[1] - 1) / 2, (shape[0] - 1) / 2 - rows,
                         np.zeros(shape)], axis=-1)
    try:
        return GBuffer(position, normals, mask)
    except InputError as error:
        raise InputError(error.message, file=str(source), field="Normal_gt") from None


def select_images(count: int, images=None, every: int | None = None, offset: int = 0):
    """The positions (0-based, in filenames.txt order) of the images to import: `images`,
    or every `every`-th from `offset`, or all."""
    if images is not None and every is not None:
        raise InputError("give either --images or --every, not both", field="--images")
    if every is not None:
        if every < 1 or not 0 <= offset < every:
            raise InputError(f"expected --every >= 1 and 0 <= --offset < --every, got "
                             f"{every} and {offset}", field="--every")
        return list(range(offset, count, every))
    if images is None:
        return list(range(count))
    bad = [i for i in images if not 0 <= i < count]
    if bad or not images or len(set(images)) != len(images):
        raise InputError(f"expected distinct image numbers 0 to {count - 1}, got {images}",
                         field="--images")
    return list(images)


def import_diligent(source, out, *, images=None, every=None, offset=0,
                    overwrite: bool = False) -> Path:
    """Write the DiLiGenT object folder `source` as a dataset at `out`.

    Every light of the capture stays in the dataset's light list (light k is the k-th line
    of light_directions.txt), and each imported image selects its own, so datasets split by
    `images` or `every`/`offset` agree on what light k is. The intensities are known up to
    one common scale (`"IL_scale": "free"`). Returns the dataset's folder."""
    root = Path(source)
    if not root.is_dir():
        raise InputError("the DiLiGenT folder does not exist", file=str(root))
    names = _lines(root / "filenames.txt")
    if not names:
        raise InputError("expected one image file name per line", file=str(root /
                                                                              "filenames.txt"))
    count = len(names)
    directions = _directions(root / "light_directions.txt", count)
    intensities = _intensities(root / "light_intensities.txt", count)
    chosen = select_images(count, images, every, offset)
    pixels, shape = [], None
    for i in chosen:
        image, full_range = read_image_and_range(root / names[i], "linear")
        if full_range != 65535:
            raise InputError("expected a 16-bit PNG, as DiLiGenT's images are",
                             file=str(root / names[i]))
        if shape is not None and image.shape[:2] != shape:
            raise InputError(f"image is {image.shape[0]}x{image.shape[1]}, the first is "
                             f"{shape[0]}x{shape[1]}", file=str(root / names[i]))
        shape = image.shape[:2]
        pixels.append(image)
    scene = Scene(DistantCamera([0, 0, 1]), [DirectionalLight(d) for d in directions],
                  _gbuffer(root, shape))
    known = {"IL": intensities.tolist(), "IL_scale": "free"}
    files = [Path(names[i]).name for i in chosen]
    if len(set(files)) != len(files):
        raise InputError("two images have the same file name", file=str(root /
                                                                      "filenames.txt"))
    # Written back as 16-bit linear PNG: code / 65535 * 65535 rounds to the same code, so
    # the dataset's images hold the capture's values exactly.
    return save_dataset(out, scene, pixels, lights=[[i] for i in chosen], files=files,
                        encoding="linear", bits=16, known=known, overwrite=overwrite)
