"""Reading and writing observed images: PNG (8/16-bit, via imagecodecs' libpng at native
speed, at full depth), TIFF (8/16-bit and float, via tifffile), EXR (float, via OpenEXR) and
NPY; camera RAW files are read (via rawpy, LibRaw), linear."""

from __future__ import annotations

import contextlib
import os
import shutil
import tempfile
import threading
from pathlib import Path

import imagecodecs
import numpy as np
import tifffile

from .._errors import InputError
from .._srgb import srgb_decode, srgb_encode

FORMATS = ("png", "tif", "tiff", "exr", "npy")
# Camera RAW files, read only: demosaiced by LibRaw, linear in the sensor's response.
RAW_FORMATS = ("dng", "cr2", "cr3", "nef", "nrw", "arw", "raf", "orf", "rw2", "pef", "srw",
               "3fr", "iiq", "rwl")
READ_FORMATS = FORMATS + RAW_FORMATS
RAW_EXTRA = "pip install 'phongfit[raw]'"


def _read_camera_raw(path: Path):
    """A RAW file, linear: LibRaw's demosaic (AHD) in the camera's own colour space, with
    no white balance (unit multipliers), no brightening and no gamma, the camera's black
    level subtracted and its white level scaled to 65535: a value is (raw - black) /
    (white - black) of the sensor's range, and 1 is where it saturates."""
    try:
        import rawpy
    except ImportError:
        raise InputError(f"reading camera RAW files needs rawpy, which is not installed: "
                         f"{RAW_EXTRA}", file=str(path)) from None
    with rawpy.imread(str(path)) as raw:
        rgb = raw.postprocess(gamma=(1, 1), no_auto_bright=True, output_bps=16,
                              use_camera_wb=False, use_auto_wb=False, user_wb=[1, 1, 1, 1],
                              output_color=rawpy.ColorSpace.raw, user_flip=0)
    return rgb, 65535


# numpy parses a .npy header with `ast.literal_eval`, and CPython 3.11's AST constructor
# keeps its recursion count per interpreter, not per thread: two threads parsing at once, at
# different stack depths, can fail with "SystemError: AST constructor recursion depth
# mismatch" (seen in a test run, and made to happen within seconds by loading .npy files from
# four threads). Images are decoded on a thread pool, so the headers are parsed one at a
# time; the pixels are read in parallel, straight into the array (a memory-mapped copy
# also held the file's pages, as much again as the image, until it was let go).
_NPY_HEADER = threading.Lock()


def _read_npy(path: Path):
    with open(path, "rb") as file:
        with _NPY_HEADER:
            try:
                version = np.lib.format.read_magic(file)
                read_header = {(1, 0): np.lib.format.read_array_header_1_0,
                               (2, 0): np.lib.format.read_array_header_2_0}.get(version)
                shape, fortran, dtype = read_header(file) if read_header else (None,) * 3
            except ValueError:  # a broken header
                read_header = None
            if read_header is None or dtype.hasobject:  # numpy's own reading, or its error
                file.seek(0)
                return np.load(file, allow_pickle=False)
        array = np.empty(shape[::-1] if fortran else shape, dtype)
        got = file.readinto(memoryview(array.reshape(-1)).cast("B"))
    if got != array.nbytes:
        raise ValueError(f"expected {shape} = {array.size} elements, could only read "
                         f"{got // dtype.itemsize} (the file is cut short)")
    return array.T if fortran else array


def _read_png(path: Path):
    # libpng expands palettes and depths below 8 bits to 8-bit codes (a 1-bit 1 is 255), so
    # the full range is that of the array's type.
    array = imagecodecs.png_decode(path.read_bytes())
    return array, int(np.iinfo(array.dtype).max)


def _read_exr(path: Path):
    import OpenEXR

    with OpenEXR.File(str(path)) as exr:
        channels = exr.channels()
        for name in ("RGBA", "RGB"):
            if name in channels:
                return np.asarray(channels[name].pixels, np.float64), None
        if all(c in channels for c in "RGB"):
            return np.stack([np.asarray(channels[c].pixels, np.float64) for c in "RGB"],
                            -1), None
        if "Y" in channels:
            return np.asarray(channels["Y"].pixels, np.float64)[..., None], None
    raise InputError(f"no RGB or Y channels (found {sorted(channels)})", file=str(path))


def read_raw(path) -> tuple[np.ndarray, int | None]:
    """`(pixels, full_range)`: the stored values, and 255/65535 for integer files (None for
    float files)."""
    path = Path(path)
    suffix = path.suffix.lower().lstrip(".")
    if suffix not in READ_FORMATS:
        raise InputError(f"unsupported image format '.{suffix}' (expected one of "
                         f"{', '.join('.' + f for f in READ_FORMATS)})", file=str(path))
    if not path.is_file():
        raise InputError("the image file does not exist", file=str(path))
    try:
        if suffix in RAW_FORMATS:
            return _read_camera_raw(path)
        if suffix == "png":
            return _read_png(path)
        if suffix == "exr":
            return _read_exr(path)
        array = _read_npy(path) if suffix == "npy" else tifffile.imread(path)
    except InputError:
        raise
    except Exception as error:  # every reader has its own errors for a broken file
        raise InputError(f"cannot read the image ({type(error).__name__}: {error})",
                         file=str(path)) from None
    if array.dtype.kind in "ui":
        if array.dtype.itemsize > 2:
            raise InputError(f"integer images must be 8 or 16 bit, got {array.dtype}",
                             file=str(path))
        return array, int(np.iinfo(array.dtype).max)
    if array.dtype.kind != "f":
        raise InputError(f"unsupported pixel type {array.dtype}", file=str(path))
    return array.astype(np.float64, copy=False), None


def read_image(path, encoding: str | None = None) -> np.ndarray:
    """A linear `(H, W, 3)` float64 image. Integer files are scaled by their full range and,
    unless `encoding` says `"linear"`, sRGB-decoded; float files are linear unless `encoding`
    says `"srgb"`. Grey images are repeated to RGB; an alpha channel is ignored."""
    return read_image_and_range(path, encoding)[0]


def read_image_and_range(path, encoding: str | None = None):
    """`(pixels, full_range)`: `read_image`'s linear pixels, and the file's full integer
    range (255 or 65535; None for a float file, whose values above 1 are data)."""
    if Path(path).suffix.lower().lstrip(".") in RAW_FORMATS:
        if encoding == "srgb":
            raise InputError("a camera RAW file is linear: it cannot be sRGB-encoded",
                             file=str(path), field="encoding")
        encoding = "linear"
    raw, full_range = read_raw(path)
    if raw.ndim == 2:
        raw = raw[..., None]
    if raw.ndim != 3 or raw.shape[2] not in (1, 2, 3, 4):
        raise InputError(f"expected a grey, RGB or RGBA image, got shape {raw.shape}",
                         file=str(path))
    colour = raw[..., :1] if raw.shape[2] in (1, 2) else raw[..., :3]
    # One float64 array: a float64 file's own (no copy), an integer file's converted copy,
    # divided in place.
    values = np.asarray(colour, dtype=np.float64)
    if full_range:
        values /= full_range
    encoding = encoding or ("srgb" if full_range else "linear")
    if encoding == "srgb":
        values = srgb_decode(values)
    return (np.repeat(values, 3, axis=2) if values.shape[2] == 1 else values), full_range


def _atomic_write(path: Path, write) -> None:
    """Write through a temporary file in the same folder, then rename over `path`."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=path.suffix)
    os.close(fd)
    try:
        write(Path(tmp))
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


@contextlib.contextmanager
def atomic_folder(path):
    """Write a folder through a temporary one beside it (yielded), renamed into place when
    the block ends without an error (replacing `path`) and removed when it raises: a reader
    never sees half a folder."""
    root = Path(path)
    root.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(dir=root.parent, prefix=f".{root.name}."))
    try:
        yield tmp
        if root.exists():
            shutil.rmtree(root)
        tmp.rename(root)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def atomic_write_text(path, text: str) -> None:
    _atomic_write(Path(path), lambda tmp: tmp.write_text(text))


def write_image(path, linear: np.ndarray, *, encoding: str | None = None,
                bits: int | None = None) -> None:
    """Write a linear `(H, W, 3)` image. PNG/TIFF with `bits` 8 or 16 are quantised (sRGB
    encoded unless `encoding="linear"`); TIFF without `bits`, EXR and NPY store float32/64
    linear values (or sRGB-encoded floats if `encoding="srgb"`)."""
    path = Path(path)
    suffix = path.suffix.lower().lstrip(".")
    linear = np.asarray(linear, np.float64)
    if suffix == "png" and bits is None:
        bits = 16
    if bits is not None:
        encoding = encoding or "srgb"
        values = np.clip(linear, 0, 1)
        values = srgb_encode(values) if encoding == "srgb" else values
        dtype = {8: np.uint8, 16: np.uint16}[bits]
        stored = np.round(values * (2**bits - 1)).astype(dtype)
    else:
        stored = srgb_encode(linear) if encoding == "srgb" else linear
    if suffix == "png":
        if bits is None:
            raise InputError("PNG images are integer: give bits=8 or 16", file=str(path))
        _atomic_write(path, lambda tmp: tmp.write_bytes(imagecodecs.png_encode(stored)))
    elif suffix in ("tif", "tiff"):
        data = stored if bits else stored.astype(np.float32)
        _atomic_write(path, lambda tmp: tifffile.imwrite(tmp, data, photometric="rgb"))
    elif suffix == "exr":
        _atomic_write(path, lambda tmp: _write_exr(tmp, stored.astype(np.float32)))
    elif suffix == "npy":
        _atomic_write(path, lambda tmp: np.save(tmp, stored))
    else:
        raise InputError(f"unsupported image format '.{suffix}'", file=str(path))


def _write_exr(tmp: Path, pixels: np.ndarray) -> None:
    import OpenEXR

    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    with OpenEXR.File(header, {"RGB": pixels}) as exr:
        exr.write(str(tmp))
