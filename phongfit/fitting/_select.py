"""Model choice: fit every candidate model and keep the one the data prefers."""

from __future__ import annotations

import dataclasses

import numpy as np

from .._errors import InputError
from .._known import merge_known
from .._render import render
from ..models import MODELS, get_model
from ._fit import fit
from ._observe import saturation_levels
from ._result import FitResult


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
    seen = None
    if images is None and hasattr(scene, "images"):
        dataset = scene
        scene, seen = dataset.scene, dataset.usable()
        if scene.views:
            options["views"] = [entry.view for entry in dataset.images]
        images = [entry.pixels for entry in dataset.images]
        lights = [entry.lights for entry in dataset.images]
        options["known"] = merge_known(dataset.known, options.get("known"))
        if options.get("saturation", "auto") == "auto":
            options["saturation"] = dataset.saturation
    if "views" in options and seen is None:
        raise InputError("select_model fits a multi-view capture as a Dataset "
                         "(phongfit.load_dataset), whose images say their view; leave out "
                         "views", field="views")
    if not isinstance(images, list | tuple):
        images = [images]
    lights = list(lights) if lights is not None else [None] * len(images)
    mask = np.asarray(scene.gbuffer.mask)
    # Residuals below 1e-9 of the data's scale are rounding noise: floored, they tie.
    floor = 1e-9 * float(np.mean([np.nanmean(np.abs(np.asarray(im)[mask])) for im in images]))
    levels = saturation_levels(1.0 if options.get("saturation", "auto") == "auto"
                               else options["saturation"], len(images))
    scores = []
    views = {"views": options.pop("views")} if "views" in options else {}
    for model in candidates:
        full = _fit(model, scene, images, lights, {**options, **views,
                                                   "saturation": list(levels)})
        if len(images) > 1:
            train = _fit(model, scene, images[:-1], lights[:-1],
                         {**options, **{k: v[:-1] for k, v in views.items()},
                          "saturation": list(levels[:-1])})
            predicted = np.asarray(render(train.params, scene, lights=lights[-1],
                                          model=model))
            observed = np.asarray(images[-1])
            usable = mask & np.all(np.isfinite(observed) & (observed < levels[-1]), axis=-1)
            if seen is not None:
                usable &= seen[-1]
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
