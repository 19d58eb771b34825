"""The Cramer-Rao bound: the covariance no unbiased estimator beats under Gaussian noise."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from .._render import render
from ..models import get_model, model_of
from ._observe import as_images, lights_per_image
from ._report import normal_matrix
from ._views import checked_views, fit_data


def cramer_rao_bound(scene, params, *, sigma: float, lights=None, known=None, mask=None,
                     model: str | None = None, views=None) -> np.ndarray:
    """`sigma^2 (J^T J)^-1` at `params`, over the flat parameter vector (the model's
    `param_names`), for any model of `phongfit.MODELS`.

    **Arguments:** the scene and true parameters; `sigma` the Gaussian noise per value;
    `lights` the lights on per image (default: one image, all on); `known` the known values
    (their rows are 0); `mask` optional usable pixels; `model` the reflectance model (by
    default the one the parameters belong to); `views`: for a multi-view scene, per image
    the view it is taken from (as `fit`'s), each image then rendered and read at its own
    view only.
    """
    spec = model_of(params) if model is None else get_model(model)
    per_image = lights or [None]
    if views is None:
        images = as_images([np.asarray(render(params, scene, lights=on, model=spec.name))
                            for on in per_image], scene.gbuffer.shape)
    else:
        views = checked_views(views, len(per_image), scene)
        images = [np.asarray(render(params, scene.single_view(v), lights=on, model=spec.name))
                  for on, v in zip(per_image, views)]
    lights_on = lights_per_image(per_image, len(images), scene.num_lights)
    values, free = spec.parse_known(known, scene.num_lights)
    usable = None if mask is None else np.asarray(mask, bool)
    data, _, _, _ = fit_data(spec, scene, images, lights_on, values, free, usable, None,
                             spec.ties(known, scene.num_lights), views)
    phi = jnp.asarray(spec.to_vector(params), data.observed.dtype)
    jtj, _ = normal_matrix(spec, phi, data)
    jtj = np.asarray(jtj, float)[np.ix_(free, free)]
    bound = np.zeros((free.size, free.size))
    bound[np.ix_(free, free)] = sigma**2 * np.linalg.pinv(jtj, hermitian=True)
    return bound
