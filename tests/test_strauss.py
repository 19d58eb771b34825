"""The Strauss model: analytic cases, gradients, recovery, and telling a metal from plastic."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import scene, single_pixel_scene
from test_gradients import finite_difference

import phongfit as pf
from phongfit._strauss import _fresnel, _shadow

STRAUSS = pf.get_model("strauss")
_to_vector = STRAUSS.to_vector

KNOWN = {"Ia": 0.2, "IL": [1.0, None, None]}


def metal(m=0.95, s=0.8):
    return pf.StraussParams([0.9, 0.6, 0.2], s, m, 0.0, 0.2, [1.0, 0.6, 0.5])


def test_fresnel_and_shadow_end_points():
    assert _fresnel(0.0) == pytest.approx(0.0, abs=1e-15)
    assert _fresnel(1.0) == pytest.approx(1.0)
    assert _shadow(0.0) == pytest.approx(1.0)
    assert _shadow(1.0) == pytest.approx(0.0, abs=1e-15)


def _strauss_by_hand(c, s, m, Ia, IL, n, to_light, v):
    """Strauss (1990), written out from the paper for one pixel and one light: independent
    of phongfit's code, with his constants kf = 1.12, ks = 1.01, kj = 0.1 and the exponent
    3 / (1 - s)."""
    import math

    def fresnel(x, k=1.12):
        return (1 / (x - k) ** 2 - 1 / k**2) / (1 / (1 - k) ** 2 - 1 / k**2)

    def shadow(x, k=1.01):
        return (1 / (1 - k) ** 2 - 1 / (x - k) ** 2) / (1 / (1 - k) ** 2 - 1 / k**2)

    n, to_light, v = (np.asarray(x, float) / np.linalg.norm(x) for x in (n, to_light, v))
    n_dot_l, n_dot_v = float(n @ to_light), float(n @ v)
    r = 2 * n_dot_l * n - to_light
    rd = 1 - s**3
    d = 1 - m * s
    rn = 1 - rd
    alpha = math.acos(min(max(n_dot_l, 0), 1)) / (math.pi / 2)
    beta = math.acos(min(max(n_dot_v, 0), 1)) / (math.pi / 2)
    j = fresnel(alpha) * shadow(alpha) * shadow(beta)
    rj = min(1.0, rn + (rn + 0.1) * j)
    spec_colour = 1 + m * (1 - fresnel(alpha)) * (np.asarray(c) - 1)
    colour = Ia * rd * np.asarray(c)
    if n_dot_l > 0:
        colour = colour + IL * n_dot_l * d * rd * np.asarray(c)
        if r @ v > 0:
            colour = colour + IL * (r @ v) ** (3 / (1 - s)) * rj * spec_colour
    return colour


@pytest.mark.parametrize("s, m, light_deg, off_deg", [
    (0.5, 0.0, 20, 0), (0.8, 0.9, 35, 4), (0.3, 0.5, 60, 10), (0.9, 1.0, 10, 2),
    (0.6, 0.3, 100, 0)])  # the last: a light behind the surface
def test_strauss_matches_the_paper_written_out_by_hand(s, m, light_deg, off_deg):
    c = [0.9, 0.6, 0.2]
    light = np.radians(light_deg)
    view = np.radians(light_deg + off_deg)
    to_light = [np.sin(light), 0, np.cos(light)]
    v = [-np.sin(view), 0, np.cos(view)]
    p = pf.StraussParams(c, s, m, 0.0, 0.2, [[0.8, 0.7, 0.6]])
    sc = single_pixel_scene([0, 0, 1], v, [pf.DirectionalLight(to_light)])
    out = np.asarray(pf.render(p, sc))[0, 0]
    expected = _strauss_by_hand(c, s, m, 0.2, np.array([0.8, 0.7, 0.6]), [0, 0, 1], to_light,
                                v)
    np.testing.assert_allclose(out, expected, rtol=1e-12)


def test_rough_dielectric_at_normal_incidence_is_lambertian():
    # s = m = t = 0: rd = 1, d = 1, rn = 0 and F(0) = 0, so rj = 0: ambient + diffuse only.
    p = pf.StraussParams([0.5, 0.4, 0.3], 0.0, 0.0, 0.0, 0.2, [[0.8, 0.8, 0.8]])
    sc = single_pixel_scene([0, 0, 1], [0, 0, 1], [pf.DirectionalLight([0, 0, 1])])
    out = np.asarray(pf.render(p, sc))[0, 0]
    np.testing.assert_allclose(out, np.multiply([0.5, 0.4, 0.3], 0.2 + 0.8), rtol=1e-12)


def test_metal_highlight_takes_the_surface_colour_plastic_stays_white():
    theta = np.radians(10)
    sc = single_pixel_scene([0, 0, 1], [-np.sin(theta), 0, np.cos(theta)],
                            [pf.DirectionalLight([np.sin(theta), 0, np.cos(theta)])])
    colour = [0.9, 0.5, 0.1]

    def specular(m):
        lit = pf.StraussParams(colour, 0.7, m, 0.0, 0.0, [[1.0, 1.0, 1.0]])
        out = np.asarray(pf.render(lit, sc))[0, 0]
        diffuse = (1 - 0.7**3) * (1 - 0.7 * m) * np.cos(theta) * np.asarray(colour)
        return out - diffuse

    metal_spec, plastic_spec = specular(1.0), specular(0.0)
    np.testing.assert_allclose(plastic_spec / plastic_spec[0], 1.0, rtol=1e-12)
    ratio = metal_spec / metal_spec[0]
    assert ratio[2] < 0.2 and abs(ratio[1] - 0.5 / 0.9) < 0.05


def test_gradients_match_finite_differences():
    sc = scene()
    base = _to_vector(pf.StraussParams([0.9, 0.6, 0.2], 0.5, 0.6, 0.2, 0.2, [1.0, 0.6, 0.5]))
    weights = jax.random.normal(jax.random.PRNGKey(2), sc.gbuffer.shape + (3,),
                                dtype=jnp.float64)

    def loss(v):
        return jnp.sum(weights * pf.render(STRAUSS.from_vector(v, 3), sc))

    exact = np.asarray(jax.grad(loss)(base))
    numeric = np.asarray(finite_difference(loss, base, step=1e-7))
    assert np.all(np.isfinite(exact))
    assert np.all(np.abs(exact - numeric) <= 1e-5 * np.maximum(1, np.abs(numeric)))


def test_noise_free_recovery_and_phong_cannot_make_a_metal():
    sc = scene()
    truth = metal()
    image = np.asarray(pf.render(truth, sc))
    result = pf.fit(sc, image, model="strauss", known=KNOWN)
    assert result.converged and not result.undetermined
    np.testing.assert_allclose(np.asarray(_to_vector(result.params)),
                               np.asarray(_to_vector(truth)), rtol=1e-6, atol=1e-9)
    noisy = image + np.asarray(sc.gbuffer.mask)[..., None] * np.random.default_rng(0).normal(
        0, 1e-4, image.shape)
    strauss = pf.fit(sc, noisy, model="strauss", known=KNOWN)
    phong = pf.fit(sc, noisy, known=KNOWN)
    assert phong.rmse > 3 * strauss.rmse
    choice = pf.select_model(sc, noisy, known=KNOWN, candidates=("phong", "strauss"))
    assert choice.best.model == "strauss"


def test_cli_fits_renders_and_chooses_strauss(tmp_path):
    import json

    from phongfit._cli import main

    sc = scene()
    truth = metal()
    image = np.asarray(pf.render(truth, sc))
    data = pf.save_dataset(tmp_path / "d", sc, [image], files=["metal.npy"],
                           known={"Ia": [0.2] * 3, "IL": [[1.0] * 3, None, None]}, truth=truth)
    assert pf.load_dataset(data).truth.to_dict()["model"] == "strauss"
    out = tmp_path / "r.json"
    assert main(["fit", str(data), "--model", "strauss", "--quiet", "--out", str(out)]) == 0
    doc = json.loads(out.read_text())
    assert doc["params"]["model"] == "strauss" and abs(doc["params"]["m"] - 0.95) < 1e-6
    assert main(["render", str(data), "--params", str(out), "--out", str(tmp_path / "r"),
                 "--quiet"]) == 0
    np.testing.assert_allclose(np.load(tmp_path / "r" / "metal.npy"), image, atol=1e-8)
    auto = tmp_path / "auto.json"
    assert main(["fit", str(data), "--model", "auto", "--quiet", "--out", str(auto)]) == 0
    assert json.loads(auto.read_text())["model_selection"]["chosen"] == "strauss"


def test_with_nothing_known_every_parameter_is_recovered():
    # No gauge is needed: the white part of the specular colour separates IL from c.
    sc = scene()
    truth = metal()
    result = pf.fit(sc, np.asarray(pf.render(truth, sc)), model="strauss")
    assert result.ok and int(np.sum(np.diag(result.covariance) > 0)) == 17
    np.testing.assert_allclose(np.asarray(_to_vector(result.params)),
                               np.asarray(_to_vector(truth)), rtol=1e-7, atol=1e-9)


def test_without_a_highlight_smoothness_and_metalness_are_reported_undetermined():
    # Normals tilted 45-55 degrees from the view, light 20 degrees the other way: lit, but R.V
    # < 0 everywhere, so only the product of the diffuse factors shows.
    tilt = np.radians(np.linspace(45, 55, 16)).reshape(4, 4)
    normals = np.stack([np.sin(tilt), np.zeros_like(tilt), np.cos(tilt)], -1)
    light = pf.DirectionalLight([-np.sin(np.radians(20)), 0, np.cos(np.radians(20))])
    sc = pf.Scene(pf.DistantCamera([0, 0, 1]), [light],
                  pf.GBuffer(np.zeros((4, 4, 3)), normals, np.ones((4, 4), bool)))
    truth = pf.StraussParams([0.9, 0.6, 0.2], 0.8, 0.95, 0.0, 0.2, [1.0])
    result = pf.fit(sc, np.asarray(pf.render(truth, sc)), model="strauss",
                            known={"Ia": 0.2, "IL": [1.0]})
    assert not result.ok and {"s", "m"} <= set(result.undetermined)
    assert result.stderr["s"] is None
    assert any("highlight" in message for message in result.identifiability.messages)


@pytest.mark.slow  # heavy; the pin by absolute intensities is in test_capture
def test_a_fit_pinned_by_known_intensities_says_a_simpler_model_fits_far_better():
    """A bright plastic given with absolute intensities half their true value: Phong's rd
    doubles to match, but Strauss's c and rd are at most 1, so its colour ends at the bound
    c = 1 with a large residual; the result says both, and names the cause."""
    sc = scene(size=24)
    plastic = pf.PhongParams(0.1, [0.9, 0.8, 0.7], 0.3, 20.0, 0.3, [1.0, 1.0, 1.0])
    image = np.asarray(pf.render(plastic, sc))
    known = {"Ia": 0.3, "IL": [0.5, 0.5, 0.5]}
    phong = pf.fit(sc, image, known=known)
    assert phong.rmse < 1e-9
    result = pf.fit(sc, image, model="strauss", known=known)
    assert result.rmse > 1e-3
    assert any("ended at the bound 1" in w or "c.r = 1" in g for w in result.warnings
               for g in (*result.identifiability.gauges, ""))
    assert any("simpler phong model" in w and "known value" in w for w in result.warnings)
    quiet = pf.fit(sc, image, model="strauss", known=known, compare=False)
    assert not any("simpler" in w for w in quiet.warnings)


def test_the_start_reads_each_light_through_its_prediction_not_its_coefficients():
    """Two lights, each with a tinted and a white feature that are nearly proportional (a
    metal's lobe is in both): noise moves their coefficients far along the direction that
    leaves the prediction almost as it is. The colour and the free intensity read through
    the predictions stay at the truth; read from the coefficients, the colour does not."""
    from types import SimpleNamespace

    from phongfit.models._linear_start import lights_and_colour

    rng = np.random.default_rng(0)
    tinted_feature = rng.uniform(0.1, 1.0, 200)
    white_feature = 0.3 * tinted_feature + 1e-3 * rng.standard_normal(200)
    colour = np.array([0.8, 0.2, 0.7])
    lights = np.array([[1.0, 1.0, 1.0], [0.5, 1.5, 0.25]])  # the first known
    gram = np.zeros((3, 5, 5))
    block = np.array([[tinted_feature @ tinted_feature, tinted_feature @ white_feature],
                      [tinted_feature @ white_feature, white_feature @ white_feature]])
    for k in range(2):
        pair = np.array([1 + k, 3 + k])
        gram[:, pair[:, None], pair[None, :]] = block
    gram[:, 0, 0] = 200.0
    # (tinted, white) moved by s (0.3, -1): the prediction moves by s 1e-3 noise only
    step = np.array([[0.9, -0.6, 0.4], [-0.7, 0.8, 0.5]])
    x = np.zeros((3, 5))
    x[:, 0] = 0.1
    x[:, 1:3] = (lights * colour + 0.3 * step).T
    x[:, 3:5] = (lights - step).T
    data = SimpleNamespace(lights_on=np.eye(2))
    free, known = np.array([[False] * 3, [True] * 3]), lights * np.array([[1], [0]])
    got_lights, got_colour = lights_and_colour(jnp.asarray(x), data, free, jnp.asarray(known),
                                               jnp.asarray(gram))
    np.testing.assert_allclose(got_colour, colour, atol=2e-2)
    np.testing.assert_allclose(got_lights[1], lights[1], rtol=2e-2)
    _, by_coefficients = lights_and_colour(jnp.asarray(x), data, free, jnp.asarray(known))
    assert np.max(np.abs(np.asarray(by_coefficients) - colour)) > 0.1
