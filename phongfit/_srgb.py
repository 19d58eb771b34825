"""The sRGB transfer curve, exactly as IEC 61966-2-1 defines it."""

import numpy as np


def srgb_decode(encoded):
    """Linear values from sRGB-encoded values in [0, 1]."""
    c = np.asarray(encoded, dtype=np.float64)
    return np.where(c <= 0.04045, c / 12.92, ((np.maximum(c, 0.04045) + 0.055) / 1.055) ** 2.4)


def srgb_encode(linear):
    """sRGB-encoded values from linear values in [0, 1]."""
    v = np.asarray(linear, dtype=np.float64)
    return np.where(v <= 0.0031308, 12.92 * v,
                    1.055 * np.maximum(v, 0.0031308) ** (1 / 2.4) - 0.055)
