"""The Cramer-Rao bound: the covariance no unbiased estimator beats under Gaussian noise."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from ._fit import _as_images, _fit_data, _lights_per_image
from ._known import parse_known
from ._params import PhongParams, to_vector
from ._render import render
from ._solve import normal_matrix


def cramer_rao_bound(scene, params: PhongParams, *, sigma: float, lights=None, known=None,
                     mask=None, model: str = "phong") -> np.ndarray:
    """`sigma^2 (J^T J)^-1` at `params`, over the flat parameter vector (`param_names`).

    **Arguments:** the scene and true parameters; `sigma` the Gaussian noise per value;
    `lights` the lights on per image (default: one image, all on); `known` the known values
    (their rows are 0); `mask` optional usable pixels; `model` the reflectance model.
    """
    per_image = lights or [None]
    images = _as_images([np.asarray(render(params, scene, lights=on, model=model))
                         for on in per_image],
                        scene.gbuffer.shape)
    lights_on = _lights_per_image(per_image, len(images), scene.num_lights)
    values, free = parse_known(known, scene.num_lights)
    data, _, _, _ = _fit_data(scene, images, lights_on, values, free, mask, None, model)
    jtj, _ = normal_matrix(jnp.asarray(to_vector(params), data.observed.dtype), data)
    jtj = np.asarray(jtj, float)[np.ix_(free, free)]
    bound = np.zeros((free.size, free.size))
    bound[np.ix_(free, free)] = sigma**2 * np.linalg.pinv(jtj, hermitian=True)
    return bound
