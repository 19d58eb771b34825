"""Shared scenes and problems for the tests (small images: JAX compile time dominates)."""

import functools

import numpy as np

import data_synth as ds
import phongfit as pf

SIZE = 32

TRUTH3 = dict(ra=[0.2, 0.15, 0.1], rd=[0.6, 0.35, 0.2], rs=[0.4, 0.4, 0.45], h=35.0,
              Ia=[0.3, 0.3, 0.3], IL=[[0.7, 0.7, 0.7], [0.4, 0.5, 0.6], [0.5, 0.45, 0.4]])


def truth(num_lights=3, **changes):
    values = {**TRUTH3, **changes}
    values["IL"] = values["IL"][:num_lights]
    return pf.PhongParams(**values)


@functools.cache
def synth_scene(shape="sphere", num_lights=3, camera=None, light_kind="point", seed=1,
                size=SIZE, shadows=False):
    return ds.make_scene(shape, size=size, num_lights=num_lights, camera=camera, seed=seed,
                         light_kind=light_kind, shadows=shadows)


def scene(*args, **kwargs) -> pf.Scene:
    return synth_scene(*args, **kwargs).phongfit_scene()


def known_for(params, lights=(0,)):
    num = params.num_lights
    return {"Ia": np.asarray(params.Ia).tolist(),
            "IL": [np.asarray(params.IL[k]).tolist() if k in lights else None
                   for k in range(num)]}


def single_pixel_scene(normal, view_dir, lights, visibility=None):
    gbuffer = pf.GBuffer(np.zeros((1, 1, 3)), np.asarray(normal, float).reshape(1, 1, 3),
                         np.ones((1, 1), bool), visibility)
    return pf.Scene(pf.DistantCamera(view_dir), lights, gbuffer)


def relative_error(fitted, true):
    a, b = (np.asarray(pf._params.to_vector(p)) for p in (fitted, true))
    return np.abs(a - b) / np.abs(b)


# One problem per model of the protocol (optimistix's helpers.py pattern): the truth, the
# known values that leave every other parameter determined, and the lights on per image.
# Every test of test_protocol.py runs over this table, so a new model gets them all by one
# entry here.
def _phong_case(name):
    return (name, truth(), {"Ia": 0.3, "IL": [[0.7, 0.7, 0.7], None, None]})


MODEL_CASES = (
    _phong_case("phong"),
    _phong_case("blinn-phong"),
    _phong_case("normalized-phong"),
    ("strauss", pf.StraussParams([0.9, 0.6, 0.2], 0.8, 0.6, 0.0, 0.2, [1.0, 0.6, 0.5]),
     {"Ia": 0.2, "IL": [1.0, None, None]}),
    ("ggx", pf.GGXParams([0.8, 0.5, 0.3], 0.35, 0.4, [0.2, 0.15, 0.1], 0.3,
                         [[0.7, 0.7, 0.7], [0.4, 0.5, 0.6], [0.5, 0.45, 0.4]]),
     {"Ia": 0.3, "IL": [[0.7, 0.7, 0.7], None, None]}),
)
MODEL_LIGHTS = ([0], [1, 2], [0, 1, 2])
