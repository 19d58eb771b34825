"""`evaluate`: how well fitted parameters predict a dataset's images (held-out ones above all).

The material comes from the fit; each light's intensity from the dataset's own known values
(scaled by the fit's common scale where the dataset gives them relative to one another), or
else from the fit, where the fit determined it. Metrics are over the masked pixels that are
usable (not saturated, finite):

    rmse = sqrt(mean (predicted - observed)^2),
    relative rmse = sqrt(sum (predicted - observed)^2 / sum observed^2),
    psnr = 10 log10(peak^2 / mean (predicted - observed)^2), peak the largest observed value.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from .._errors import InputError
from .._known import _known_rgb, _light_entries
from .._render import render
from ..models import get_model, model_of
from ..models._base import relative_intensities
from ._observe import saturation_levels


@dataclasses.dataclass(frozen=True)
class Evaluation:
    """What `evaluate` measures.

    - `images`: per image, `{"file", "lights", "values", "rmse", "relative_rmse", "psnr"}`.
    - `overall`: the same metrics over every image's usable values together.
    - `predicted`, `residuals`: per image, the rendered `(H, W, 3)` image and predicted -
      observed (NaN where a value is not used: outside the mask, saturated, non-finite).
    - `intensities`: per light used, where its intensity came from.
    """

    images: tuple[dict, ...]
    overall: dict
    predicted: tuple[np.ndarray, ...]
    residuals: tuple[np.ndarray, ...]
    intensities: dict

    def to_dict(self) -> dict:
        return {"images": list(self.images), "overall": self.overall,
                "intensities": {str(k): v for k, v in self.intensities.items()}}


def _metrics(difference: np.ndarray, observed: np.ndarray) -> dict:
    count = int(difference.size)
    if count == 0:
        return {"values": 0, "rmse": None, "relative_rmse": None, "psnr": None}
    squared = float(np.sum(difference**2))
    mse = squared / count
    energy = float(np.sum(observed**2))
    peak = float(np.max(observed))
    return {"values": count, "rmse": float(np.sqrt(mse)),
            "relative_rmse": float(np.sqrt(squared / energy)) if energy > 0 else None,
            # None where the prediction is exact (rmse 0) or nothing is lit (peak 0).
            "psnr": float(10 * np.log10(peak**2 / mse)) if mse > 0 and peak > 0 else None}


def light_intensities(dataset, params, *, model: str, IL_scale=None, stderr=None):
    """`(params, sources)`: `params` with each light's intensity as the dataset's images
    need it, and per light where it came from. A light that an image of `dataset` turns
    on must be known in the dataset or determined by the fit (`stderr` not None there);
    else `InputError` names it."""
    spec = get_model(model)
    num_lights = dataset.scene.num_lights
    known = dataset.known or {}
    relative = relative_intensities(known)
    given = dict(_light_entries(known.get("IL"), num_lights, str(dataset.path)))
    fitted = np.asarray(params.IL, float)
    same_lights = fitted.shape[0] == num_lights
    used = sorted({k for entry in dataset.images
                   for k in (entry.lights if entry.lights is not None else range(num_lights))})
    if relative and given and IL_scale is None:
        raise InputError("the dataset gives its intensities relative to one another "
                         "(IL_scale free), and the result has no fitted IL_scale to scale "
                         "them by", field="IL_scale")
    scale = None if IL_scale is None else np.asarray(IL_scale, float)
    out, sources = np.zeros((num_lights, 3)), {}
    for k in used:
        if k in given:
            value = np.broadcast_to(_known_rgb(given[k], f"known.IL[{k}]", None), (3,))
            out[k] = value * scale if relative else value
            sources[k] = "dataset (relative) x result IL_scale" if relative else "dataset"
        elif same_lights and (stderr is None or _determined(stderr, k)):
            out[k] = fitted[k]
            sources[k] = "result"
        else:
            raise InputError(f"the intensity of light {k} is known neither in the dataset "
                             "nor by the result (the fit did not determine it): make "
                             f"known.IL[{k}] known in the dataset", field=f"IL[{k}]")
    fields = {f: getattr(params, f) for f in spec.fields()}
    return spec.params_type(**{**fields, "IL": out}), sources


def _determined(stderr: dict, k: int) -> bool:
    rows = stderr.get("IL") if isinstance(stderr, dict) else None
    return rows is None or (k < len(rows) and all(v is not None and np.isfinite(v)
                                                  for v in np.ravel(rows[k])))


def evaluate(dataset, params, *, model: str | None = None, IL_scale=None,
             stderr=None, albedo=None) -> Evaluation:
    """Render every image of `dataset` with fitted parameters and measure the error.

    **Arguments:**

    - `dataset`: a loaded `Dataset` (often held out from the fit).
    - `params`: a `FitResult` (then its model, `IL_scale`, `stderr` and, for a textured
      fit, its albedo map are used) or a parameter pytree.
    - `model`, `IL_scale`, `stderr`: for a parameter pytree, its model (default: the one the
      parameters belong to), the fit's common intensity scale, its standard errors (a light
      it left undetermined is not taken from it) and, for a textured fit, its `(H, W, 3)`
      albedo map (in place of the global colour, as in `render`).
    """
    if hasattr(params, "params") and hasattr(params, "model"):
        model, IL_scale, stderr = params.model, params.IL_scale, params.stderr
        albedo = getattr(params, "albedo", None)
        params = params.params
    spec = model_of(params) if model is None else get_model(model)
    if spec is None:
        raise InputError(f"{type(params).__name__} are not parameters of any model",
                         field="params")
    params, sources = light_intensities(dataset, params, model=spec.name, IL_scale=IL_scale,
                                        stderr=stderr)
    scene = dataset.scene
    levels = saturation_levels(dataset.saturation, len(dataset.images))
    rows, predicted, residuals, differences, observations = [], [], [], [], []
    for entry, level in zip(dataset.images, levels):
        # Each image rendered at its own view only (the whole G-buffer, for a single-view
        # dataset).
        image = np.asarray(render(params, scene.single_view(entry.view), lights=entry.lights,
                                  model=spec.name, albedo=albedo), float)
        observed = scene.crop(entry.pixels, entry.view)
        mask = scene.crop(np.asarray(scene.gbuffer.mask), entry.view)
        usable = mask & np.all(np.isfinite(observed) & (observed < level), axis=-1)
        difference = image - observed
        rows.append({"file": entry.file, "lights": None if entry.lights is None
                     else list(entry.lights), **_metrics(difference[usable],
                                                         observed[usable])})
        predicted.append(image)
        residuals.append(np.where(usable[..., None], difference, np.nan))
        differences.append(difference[usable])
        observations.append(observed[usable])
    overall = _metrics(np.concatenate(differences), np.concatenate(observations))
    return Evaluation(tuple(rows), overall, tuple(predicted), tuple(residuals), sources)
