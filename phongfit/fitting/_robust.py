"""Robust losses by iteratively reweighted least squares.

Each round fits with weights `w = rho'(u) / u` of the standardised residuals `u = r / s`,
where the scale `s` = 1.4826 * MAD of the residuals (a consistent estimate of sigma for
Gaussian noise, unmoved by a minority of outliers). Huber (c = 1.345) keeps 95% efficiency at
the Gaussian; Cauchy (c = 2.385) rejects gross outliers more firmly.
"""

from __future__ import annotations

import numpy as np

from .._errors import InputError

LOSSES = ("linear", "huber", "cauchy")
_TUNING = {"huber": 1.345, "cauchy": 2.385}


def robust_scale(residuals: np.ndarray) -> float:
    """1.4826 * the median absolute deviation from the median."""
    median = np.median(residuals)
    return float(1.4826 * np.median(np.abs(residuals - median)))


def robust_weights(residuals: np.ndarray, loss: str, scale: float) -> np.ndarray:
    """IRLS weights in [0, 1] for `loss` at residual `scale`."""
    if loss not in _TUNING:
        raise InputError(f"unknown loss {loss!r}; choose one of {', '.join(LOSSES)}",
                         field="loss")
    c = _TUNING[loss]
    u = np.abs(residuals) / max(scale, np.finfo(float).tiny)
    if loss == "huber":
        return np.where(u <= c, 1.0, c / np.maximum(u, c))
    return 1.0 / (1.0 + (u / c) ** 2)
