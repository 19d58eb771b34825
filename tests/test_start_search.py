"""The starts search their shape parameter (Phong's h, GGX's roughness, Strauss's
smoothness) on the coarse subsample the race reads (`phongfit.fitting._starts._search`), and
factor each start from a linear fit on the whole start's subsample: checked by the pixels
each linear fit of the starts reads, as they are traced (nothing is compiled)."""

import jax
import numpy as np
import pytest
from helpers import MODEL_CASES, scene

import phongfit as pf
import phongfit._start as phong_start
import phongfit.models._linear_start as linear_start
import phongfit.models._strauss as strauss
from phongfit.fitting import _observe, _starts

# where each model's starts make their linear fits
LINEAR_FITS = {"phong": (phong_start, "linear_fit"), "ggx": (linear_start, "_linear_fit"),
               "strauss": (strauss, "linear_fit")}


def _start_data(name, params, count=4, size=48):
    """The start's subsample of `count` images of one light each on a `size`² sphere
    (more pixel-images than the coarse subsample holds), Ia and IL[0] known."""
    sc = scene(size=size, num_lights=count, light_kind="directional")
    spec = pf.get_model(name)
    fields = {field: getattr(params, field) for field in spec.fields()}
    truth = spec.params_type(**{**fields, "IL": np.linspace(0.4, 0.8, count)[:, None]
                                * np.ones(3)})
    images = [np.asarray(pf.render(truth, sc, lights=[k])) for k in range(count)]
    known = {"Ia": np.asarray(truth.Ia).tolist(),
             "IL": [np.asarray(truth.IL[0]).tolist()] + [None] * (count - 1)}
    values, free = spec.parse_known(known, count)
    return _observe.model_data(spec, sc, images, np.eye(count), values, free, None, None)[1]


@pytest.mark.parametrize("name", ["phong", "ggx", "strauss"])
def test_the_shape_search_reads_the_coarse_subsample_and_the_factoring_the_whole(
        name, monkeypatch):
    params = next(case[1] for case in MODEL_CASES if case[0] == name)
    data = _start_data(name, params)
    full = int(np.prod(data.observed.shape[:-1]))
    assert full > _starts.COARSE_VALUES
    seen = []
    module, attribute = LINEAR_FITS[name]
    original = getattr(module, attribute)

    def recorded(fit_data, *args, **kwargs):
        seen.append(int(np.prod(fit_data.observed.shape[:-1])))
        return original(fit_data, *args, **kwargs)

    monkeypatch.setattr(module, attribute, recorded)
    spec = pf.get_model(name)
    starts = jax.eval_shape(lambda d: _starts.starts_of(spec, d, None, None), data)
    assert starts.shape[1] == spec.size(4)
    coarse = [v for v in seen if v != full]
    # each start's factoring fit on the whole subsample (traced once per loop body: Phong's
    # one, GGX's grid and Fresnel start, Strauss's grid), every search trial on the coarse
    assert seen.count(full) == {"phong": 1, "ggx": 2, "strauss": 1}[name], seen
    assert coarse and all(v <= _starts.COARSE_VALUES for v in coarse), seen
