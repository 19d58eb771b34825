"""Model choice: fit every candidate model and keep the one the data prefers."""

from __future__ import annotations

import dataclasses

import numpy as np

from .._known import merge_known
from .._render import render
from ..models import MODELS, get_model
from ._fit import fit
from ._observe import saturation_levels
from ._result import FitResult
from ._views import checked_views


@dataclasses.dataclass(frozen=True)
class ModelChoice:
    """The outcome of `select_model`.

    - `best`: the chosen model's `FitResult`, fitted on every image.
    - `criterion`: `"held-out rmse"` (several images: each candidate is fitted without the last
      image and scored on it) or `"bic"` (one image: n log(SSR/n) + p log n).
    - `scores`: per candidate, `{"model", "score", "rmse", "converged"}`, best first.
    """

    best: FitResult
    criterion: str
    scores: tuple[dict, ...]

    def to_dict(self) -> dict:
        return {"criterion": self.criterion, "chosen": self.best.model,
                "candidates": list(self.scores)}


def select_model(scene, images=None, *, lights=None, candidates=MODELS, **options) -> ModelChoice:
    """Fit each of `candidates` and choose by held-out error, or BIC with one image.

    Takes the arguments of `fit` (a `Scene` with images, or a `Dataset`); `candidates` are
    names from `phongfit.MODELS` (default: all). Each is given the known values that are its
    own parameters (the light intensities mean the same in every model; a Phong `rd` says
    nothing of a GGX `base_color`). Ties keep the earlier candidate (Phong and normalised
    Phong are the same family up to rs's scale, so they tie)."""
    views = options.pop("views", None)
    if images is None and hasattr(scene, "images"):
        dataset = scene
        scene = dataset.scene
        if scene.views:
            views = [entry.view for entry in dataset.images]
        images = [entry.pixels for entry in dataset.images]
        lights = [entry.lights for entry in dataset.images]
        options["known"] = merge_known(dataset.known, options.get("known"))
        if options.get("saturation", "auto") == "auto":
            options["saturation"] = dataset.saturation
    if not isinstance(images, list | tuple):
        images = [images]
    lights = list(lights) if lights is not None else [None] * len(images)
    # Each image at its own view (None: the whole frame, a single-view scene's).
    at = [None] * len(images) if views is None else checked_views(views, len(images), scene)
    frame = [_view(scene, v, np.asarray(im)) for im, v in zip(images, at)]
    masks = [_view(scene, v, np.asarray(scene.gbuffer.mask)) for v in at]
    # Residuals below 1e-9 of the data's scale are rounding noise: floored, they tie.
    floor = 1e-9 * float(np.mean([np.nanmean(np.abs(im[mask]))
                                  for im, mask in zip(frame, masks)]))
    levels = saturation_levels(1.0 if options.get("saturation", "auto") == "auto"
                               else options["saturation"], len(images))
    scores = []
    by_view = {} if views is None else {"views": at}
    for model in candidates:
        full = _fit(model, scene, images, lights, {**options, **by_view,
                                                   "saturation": list(levels)})
        if len(images) > 1:
            train = _fit(model, scene, images[:-1], lights[:-1],
                         {**options, **{k: v[:-1] for k, v in by_view.items()},
                          "saturation": list(levels[:-1])})
            own = scene if at[-1] is None else scene.single_view(at[-1])
            predicted = np.asarray(render(train.params, own, lights=lights[-1], model=model))
            observed = frame[-1]
            usable = masks[-1] & np.all(np.isfinite(observed) & (observed < levels[-1]),
                                        axis=-1)
            score = max(float(np.sqrt(np.mean((predicted - observed)[usable] ** 2))), floor)
        else:
            n, free = _counts(full)
            ssr = max(full.rmse, floor) ** 2 * n
            score = float(n * np.log(ssr / n) + free * np.log(n))
        scores.append((score, model, full))
    order = sorted(range(len(scores)), key=lambda i: (_rounded(scores[i][0]), i))
    table = tuple({"model": scores[i][1], "score": scores[i][0], "rmse": scores[i][2].rmse,
                   "converged": scores[i][2].converged} for i in order)
    return ModelChoice(scores[order[0]][2], "held-out rmse" if len(images) > 1 else "bic",
                       table)


def _view(scene, view, array):
    """`array` of the stacked frame (or of the view) at view `view`; None: as it is."""
    return array if view is None else scene.crop(array, view)


def _fit(model, scene, images, lights, options):
    fields = {*get_model(model).fields(), "IL_scale"}
    known = {k: v for k, v in (options.get("known") or {}).items() if k in fields}
    return fit(scene, images, lights=lights, model=model, **{**options, "known": known},
               compare=False)


def _counts(result) -> tuple[int, int]:
    """(values used, parameters fitted) of a fit."""
    return result.pixels["values_used"], int(np.sum(np.diag(result.covariance) > 0))


def _rounded(score: float) -> float:
    # Scores equal to six digits are ties, and keep the candidates' order.
    return float(f"{score:.6g}")
