"""Camera RAW files for tests: a linear RGB image mosaicked through an RGGB Bayer pattern and
written as a minimal DNG (what `phongfit` reads through rawpy), with a black and a white
level like a camera's."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import tifffile

# DNG tags (TIFF/EP and DNG 1.4 specifications) a reader needs for a Bayer raw image.
_CFA_REPEAT_PATTERN_DIM, _CFA_PATTERN = 33421, 33422
_DNG_VERSION, _DNG_BACKWARD_VERSION, _UNIQUE_CAMERA_MODEL = 50706, 50707, 50708
_BLACK_LEVEL, _WHITE_LEVEL, _COLOR_MATRIX_1 = 50714, 50717, 50721
_AS_SHOT_NEUTRAL, _CALIBRATION_ILLUMINANT_1 = 50728, 50778
_CFA = 32803  # PhotometricInterpretation: colour filter array


def mosaic(image: np.ndarray) -> np.ndarray:
    """The RGGB Bayer samples `(H, W)` of a linear RGB image `(H, W, 3)`."""
    out = np.empty(image.shape[:2])
    out[0::2, 0::2] = image[0::2, 0::2, 0]
    out[0::2, 1::2] = image[0::2, 1::2, 1]
    out[1::2, 0::2] = image[1::2, 0::2, 1]
    out[1::2, 1::2] = image[1::2, 1::2, 2]
    return out


def write_dng(path, image, *, black: int = 512, white: int = 16383) -> Path:
    """Write the linear RGB `image` (values in [0, 1]; at least 22 x 22, LibRaw's smallest)
    as a DNG whose raw codes are `black + value * (white - black)`, rounded and clipped."""
    path = Path(path)
    codes = np.clip(np.round(black + mosaic(np.asarray(image, float)) * (white - black)),
                    0, 65535).astype(np.uint16)
    identity = (1, 1, 0, 1, 0, 1, 0, 1, 1, 1, 0, 1, 0, 1, 0, 1, 1, 1)  # 3x3, as rationals
    tags = [(271, "s", 0, "phongfit", True), (272, "s", 0, "synthetic", True),
            (_CFA_REPEAT_PATTERN_DIM, "H", 2, (2, 2), True),
            (_CFA_PATTERN, "B", 4, (0, 1, 1, 2), True),
            (_DNG_VERSION, "B", 4, (1, 4, 0, 0), True),
            (_DNG_BACKWARD_VERSION, "B", 4, (1, 1, 0, 0), True),
            (_UNIQUE_CAMERA_MODEL, "s", 0, "phongfit synthetic", True),
            (_BLACK_LEVEL, "H", 1, (black,), True), (_WHITE_LEVEL, "H", 1, (white,), True),
            (_COLOR_MATRIX_1, "2i", 9, identity, True),
            (_AS_SHOT_NEUTRAL, "2I", 3, (1, 1, 1, 1, 1, 1), True),
            (_CALIBRATION_ILLUMINANT_1, "H", 1, (21,), True)]
    tifffile.imwrite(path, codes, photometric=_CFA, extratags=tags, subfiletype=0)
    return path
