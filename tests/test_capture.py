"""Real-capture features: near lights that fall off with distance, HDR input, relative light
calibration, held-out evaluation."""

import json

import numpy as np
import pytest
from helpers import MODEL_CASES, scene, single_pixel_scene, truth

import phongfit as pf


def test_inverse_square_falloff_divides_by_the_squared_distance():
    """One pixel at the origin, a light at distance 2 along its normal: the diffuse term is
    IL * rd / 4 with falloff and IL * rd without."""
    params = pf.PhongParams(ra=0.0, rd=[0.5, 0.6, 0.7], rs=0.0, h=10.0, Ia=0.0,
                            IL=[[0.8, 0.8, 0.8]])
    out = {}
    for falloff in ("none", "inverse-square"):
        sc = single_pixel_scene([0, 0, 1], [0, 0, 1], [pf.PointLight([0, 0, 2.0], falloff)])
        out[falloff] = np.asarray(pf.render(params, sc))[0, 0]
    np.testing.assert_allclose(out["none"], 0.8 * np.array([0.5, 0.6, 0.7]), rtol=1e-14)
    np.testing.assert_allclose(out["inverse-square"], out["none"] / 4, rtol=1e-14)


@pytest.mark.parametrize("case", MODEL_CASES, ids=[case[0] for case in MODEL_CASES])
def test_every_model_divides_each_light_by_its_squared_distance(case):
    """Three lights at distances 2, 3 and 0.5 from a pixel, each alone: without ambient
    light, the falloff divides each image by d^2."""
    name, params, _ = case
    spec = pf.get_model(name)
    params = spec.from_vector(spec.to_vector(params).at[spec.index("Ia", 3)].set(0.0), 3)
    where = ([0.3, 0, 2.0], [0, 0.4, 3.0], [0.1, 0.1, 0.5])
    for k, position in enumerate(where):
        out = {}
        for falloff in ("none", "inverse-square"):
            lights = [pf.PointLight(p, falloff) for p in where]
            sc = single_pixel_scene([0, 0, 1], [0.2, 0, 1], lights)
            out[falloff] = np.asarray(pf.render(params, sc, lights=[k], model=name))[0, 0]
        assert np.all(out["none"] > 0)
        np.testing.assert_allclose(out["inverse-square"],
                                   out["none"] / np.sum(np.square(position)), rtol=1e-13)


@pytest.mark.parametrize("model", ["phong", "ggx"])
def test_near_lights_with_falloff_fit_to_the_truth(model):
    """Lights within one radius of a unit sphere's surface: the intensity varies across the
    object by a factor of several, and the fit that knows the falloff recovers the truth."""
    base = scene(size=20)
    lights = [pf.PointLight(p, "inverse-square")
              for p in ([0.6, 0.5, 1.6], [-1.2, 0.3, 1.0], [0.2, -1.4, 1.1])]
    sc = pf.Scene(base.camera, lights, base.gbuffer)
    params = (truth() if model == "phong" else
              pf.GGXParams([0.8, 0.5, 0.3], 0.35, 0.4, [0.2, 0.15, 0.1], 0.3,
                           np.asarray(truth().IL) * 3))
    images = [np.asarray(pf.render(params, sc, lights=[k], model=model)) for k in range(3)]
    result = pf.fit(sc, images, lights=[[0], [1], [2]], model=model,
                    known={"Ia": 0.3, "IL": [np.asarray(params.IL[0]).tolist(), None, None]})
    spec = pf.get_model(model)
    np.testing.assert_allclose(spec.to_vector(result.params), spec.to_vector(params),
                               rtol=1e-6)


def test_falloff_round_trips_through_the_dataset(tmp_path):
    base = scene(size=12)
    sc = pf.Scene(base.camera, [pf.PointLight([0, 0, 3.0], "inverse-square"),
                                pf.PointLight([1.0, 0, 3.0])], base.gbuffer)
    image = np.asarray(pf.render(truth(2), sc))
    pf.save_dataset(tmp_path / "d", sc, [image], files=["a.npy"])
    doc = json.loads((tmp_path / "d" / "scene.json").read_text())
    assert doc["lights"][0]["falloff"] == "inverse-square"
    assert "falloff" not in doc["lights"][1]  # version-1 readers see nothing new
    loaded = pf.load_dataset(tmp_path / "d")
    assert [light.falloff for light in loaded.scene.lights] == ["inverse-square", "none"]


@pytest.mark.parametrize("light, field", [
    ({"type": "point", "position": [0, 0, 3], "falloff": "cubic"}, "lights[0].falloff"),
    ({"type": "directional", "direction": [0, 0, 1], "falloff": "inverse-square"},
     "lights[0].falloff"),
])
def test_a_bad_falloff_names_the_light(tmp_path, light, field):
    base = scene(size=12)
    pf.save_dataset(tmp_path / "d", base, [np.zeros((12, 12, 3))], files=["a.npy"])
    doc = json.loads((tmp_path / "d" / "scene.json").read_text())
    doc["lights"][0] = light
    (tmp_path / "d" / "scene.json").write_text(json.dumps(doc))
    with pytest.raises(pf.InputError) as error:
        pf.load_dataset(tmp_path / "d")
    assert error.value.field == field
