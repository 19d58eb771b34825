"""`FitResult`: what a fit found, and its result JSON."""

from __future__ import annotations

import dataclasses

import numpy as np

from ..models import get_model
from ._identify import Identifiability
from ._report import json_float


@dataclasses.dataclass(frozen=True)
class FitResult:
    """The outcome of `fit`.

    - `params`: the fitted parameters, the model's pytree (`PhongParams`, `StraussParams`,
      `GGXParams`), known values as given, gauges applied.
    - `model`: the reflectance model fitted (see `phongfit.MODELS`).
    - `stderr`: standard errors in the shape of the parameter JSON (0 for known and
      gauge-fixed values, None/`inf` for undetermined ones).
    - `covariance`: `sigma^2 (J^T J)^-1` over the flat parameter vector (`param_names`),
      with sigma^2 the residual variance; rows of fixed values are 0.
    - `rmse`: root mean square residual over the values used.
    - `steps`, `converged`, `result`: solver steps, whether optimistix reported success, and
      its result message.
    - `identifiability`: what the data determines, the gauges applied, what to make known.
    - `pixels`: counts of pixels (over all images) used and left out (saturated in any
      channel, non-finite, masked out), and the values used.
    - `warnings`: anything the user should know about this fit.
    - `start`: the data-driven starting parameters (the best of the model's starts).
    - `albedo`, `albedo_stderr`: with `texture=True`, the per-pixel diffuse colour `(H, W,
      3)` and its standard errors, which include the global parameters' uncertainty (`inf`
      outside the mask, where no light reaches a pixel, or where a global parameter it
      depends on is undetermined); `params` then holds its inverse-variance weighted mean.
    - `IL_scale`: with intensities known only relative to one another (`"IL_scale":
      "free"`), the fitted common RGB scale (each light's fitted IL over its given one;
      1 where a gauge fixed it); else None.
    - `devices`: how many devices the fit's pixels were split over.
    - `processes`: how many processes took part (`phongfit.initialize_distributed`).
    - `holdout`: with `fit(..., holdout=K)`, the held-out images and the error predicting
      them (`rmse`, `relative_rmse`, `psnr`, `values`); else None.
    """

    params: object
    model: str
    stderr: dict
    covariance: np.ndarray
    param_names: tuple[str, ...]
    rmse: float
    steps: int
    converged: bool
    result: str
    identifiability: Identifiability
    pixels: dict
    warnings: tuple[str, ...]
    start: object
    albedo: np.ndarray | None = None
    albedo_stderr: np.ndarray | None = None
    IL_scale: tuple[float, ...] | None = None
    holdout: dict | None = None
    devices: int = 1
    processes: int = 1

    @property
    def ok(self) -> bool:
        """Converged, and every parameter is determined (or gauged)."""
        return self.converged and self.identifiability.determined

    @property
    def undetermined(self) -> tuple[str, ...]:
        return self.identifiability.undetermined

    def stderr_of(self, name: str) -> float:
        """The standard error of the entry `name` of `param_names` (`"h"`, `"IL[2].b"`): 0
        for known and gauge-fixed values, `inf` for undetermined ones, NaN for a textured
        fit's rd (the albedo map has its own)."""
        if name not in self.param_names:
            raise KeyError(f"{name!r} is not one of {self.param_names}")
        i = self.param_names.index(name)
        if self.albedo is not None and name.split(".")[0] == get_model(self.model).texture:
            return float("nan")
        return float(np.sqrt(self.covariance[i, i]))

    def table(self) -> list[tuple[str, float, float]]:
        """`(name, value, stderr)` per parameter (stderr 0 for known values)."""
        values = np.asarray(get_model(self.model).to_vector(self.params))
        return [(n, float(v), self.stderr_of(n)) for n, v in zip(self.param_names, values)]

    def to_dict(self) -> dict:
        """The result JSON: `params` in the parameter format (with `"model"`), `stderr`
        alike, and the rest of the report."""
        texture = ({} if self.albedo is None else
                   {"texture": {get_model(self.model).texture:
                                "per-pixel albedo map; params holds its mean"}})
        return {"params": get_model(self.model).to_dict(self.params), **texture,
                "stderr": self.stderr, "rmse": self.rmse,
                "converged": self.converged, "steps": self.steps, "result": self.result,
                "identifiability": self.identifiability.to_dict(), "pixels": self.pixels,
                "warnings": list(self.warnings), "param_names": list(self.param_names),
                "covariance": [[json_float(v) for v in row] for row in self.covariance],
                **({} if self.IL_scale is None
                   else {"IL_scale": [json_float(v) for v in self.IL_scale]}),
                **({} if self.holdout is None else {"holdout": self.holdout}),
                "devices": self.devices, "processes": self.processes}
