"""The Phong family of models: Blinn-Phong and energy-normalised Phong beside Phong."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import known_for, relative_error, scene, single_pixel_scene, truth
from test_gradients import finite_difference

import phongfit as pf
from phongfit._params import from_vector, to_vector


def one_pixel(model, light, view):
    p = pf.PhongParams(0.0, 0.5, 0.4, 20.0, 0.0, [[1.0, 1.0, 1.0]])
    sc = single_pixel_scene([0, 0, 1], view, [pf.DirectionalLight(light)])
    return float(np.asarray(pf.render(p, sc, model=model))[0, 0, 0])


def test_blinn_phong_uses_the_half_vector():
    theta = np.radians(30)
    light = [np.sin(theta), 0, np.cos(theta)]
    view = [0.0, 0.0, 1.0]
    half = np.array(light) + view
    n_dot_h = half[2] / np.linalg.norm(half)
    expected = 0.5 * np.cos(theta) + 0.4 * n_dot_h**20
    assert one_pixel("blinn-phong", light, view) == pytest.approx(expected, rel=1e-12)
    r_dot_v = np.cos(theta)  # R is L mirrored about N: 30 degrees from V
    assert one_pixel("phong", light, view) == pytest.approx(
        0.5 * np.cos(theta) + 0.4 * r_dot_v**20, rel=1e-12)


def test_normalized_phong_scales_the_lobe_by_h_plus_2_over_2_pi():
    light, view = [0.3, 0, 1.0], [-0.3, 0, 1.0]
    diffuse = 0.5 * (1 / np.linalg.norm(light))
    plain = one_pixel("phong", light, view) - diffuse
    normalized = one_pixel("normalized-phong", light, view) - diffuse
    assert normalized == pytest.approx(plain * 22 / (2 * np.pi), rel=1e-12)


def test_unknown_model_is_refused():
    with pytest.raises(pf.InputError, match="unknown model"):
        pf.render(truth(), scene(), model="cook-torrance")


@pytest.mark.parametrize("model", ["blinn-phong", "normalized-phong"])
def test_gradients_match_finite_differences(model):
    sc = scene()
    base = to_vector(truth(h=12.0))
    weights = jax.random.normal(jax.random.PRNGKey(1), sc.gbuffer.shape + (3,),
                                dtype=jnp.float64)

    def loss(vector):
        return jnp.sum(weights * pf.render(from_vector(vector), sc, model=model))

    exact = np.asarray(jax.grad(loss)(base))
    numeric = np.asarray(finite_difference(loss, base))
    assert np.all(np.abs(exact - numeric) <= 1e-6 * np.maximum(1, np.abs(numeric)))


@pytest.mark.parametrize("model", ["blinn-phong", "normalized-phong"])
def test_noise_free_recovery(model):
    sc = scene()
    params = truth(rs=[0.1, 0.1, 0.12]) if model == "normalized-phong" else truth()
    result = pf.fit(sc, pf.render(params, sc, model=model), known=known_for(params),
                    model=model)
    assert result.ok and result.model == model
    assert relative_error(result.params, params).max() < 1e-6
    assert result.to_dict()["params"]["model"] == model


def test_fitting_the_wrong_model_leaves_a_larger_residual():
    sc = scene()
    params = truth(h=20.0)
    image = pf.render(params, sc, model="blinn-phong")
    right = pf.fit(sc, image, known=known_for(params), model="blinn-phong")
    wrong = pf.fit(sc, image, known=known_for(params), model="phong")
    assert wrong.rmse > 1e6 * max(right.rmse, 1e-18)


def test_cli_fits_and_renders_with_the_model_named(tmp_path):
    import json

    from phongfit._cli import main

    data = tmp_path / "d"
    assert main(["synth", "sphere", "--size", "24", "--model", "blinn-phong", "--format",
                 "npy", "--out", str(data)]) == 0
    assert json.loads((data / "truth.json").read_text())["model"] == "blinn-phong"
    out = tmp_path / "r.json"
    assert main(["fit", str(data), "--model", "blinn-phong", "--quiet", "--out",
                 str(out)]) == 0
    doc = json.loads(out.read_text())
    assert doc["params"]["model"] == "blinn-phong" and doc["rmse"] < 1e-10
    assert main(["render", str(data), "--params", str(out), "--out", str(tmp_path / "r"),
                 "--quiet"]) == 0
    rendered = np.load(tmp_path / "r" / "image_000.npy")
    observed = np.load(data / "image_000.npy")
    unclipped = observed < 1  # the synthetic sensor clips at 1
    np.testing.assert_allclose(rendered[unclipped], observed[unclipped], atol=1e-9)


def test_model_auto_picks_the_model_the_images_were_made_with():
    """Among the Phong family (whose lobes differ least), by held-out error and by BIC (all
    five models: the slow test below, and test_strauss's `--model auto`)."""
    sc = scene()
    params = truth(h=20.0)
    lights = [[0, 1], [1, 2], [0, 2]]
    family = ("phong", "blinn-phong", "normalized-phong")
    for model in ("blinn-phong", "phong"):
        images = [pf.render(params, sc, lights=on, model=model) for on in lights]
        choice = pf.select_model(sc, images, lights=lights, known=known_for(params),
                                 candidates=family)
        assert choice.criterion == "held-out rmse" and choice.best.model == model
        assert [s["model"] for s in choice.scores][0] == model
        single = pf.select_model(sc, images[0], lights=[lights[0]], known=known_for(params),
                                 candidates=family)
        assert single.criterion == "bic" and single.best.model == model


@pytest.mark.slow
def test_model_auto_among_all_five_models():
    params = truth(h=20.0)
    lights = [[0, 1], [1, 2], [0, 2]]
    small = scene(size=16)
    images = [pf.render(params, small, lights=on, model="blinn-phong") for on in lights]
    choice = pf.select_model(small, images, lights=lights, known=known_for(params))
    assert sorted(s["model"] for s in choice.scores) == sorted(pf.MODELS)
    assert choice.best.model == "blinn-phong"
