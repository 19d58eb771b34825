"""GGX (glTF 2.0 metallic-roughness): shading pinned by the specification's formula written
here in NumPy, recovery across metalness, the ambient gauge, bad input and the CLI. What every
model shares (gradients, normal equations, no recompilation, float32) is in
test_protocol.py."""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import scene, single_pixel_scene

import data_synth as ds
import phongfit as pf
from phongfit.models import GGXParams, get_model, params_from_dict

GGX = get_model("ggx")


def _unit(v):
    v = np.asarray(v, float)
    return v / np.linalg.norm(v)


def reference(n, light, v, base_color, roughness, metallic, ra, Ia, IL):
    """Appendix B of the glTF 2.0 specification, with the ambient term, in NumPy."""
    n, light, v = _unit(n), _unit(light), _unit(v)
    base_color = np.asarray(base_color, float)
    colour = np.asarray(ra, float) * np.asarray(Ia, float)
    nl, nv = n @ light, n @ v
    if nl <= 0 or nv <= 0:
        return colour
    h = _unit(light + v)
    alpha = roughness**2
    f0 = 0.04 * (1 - metallic) + base_color * metallic
    fresnel = f0 + (1 - f0) * (1 - v @ h) ** 5
    c_diff = base_color * (1 - metallic)
    d = alpha**2 / (np.pi * ((n @ h) ** 2 * (alpha**2 - 1) + 1) ** 2)
    vis = 0.5 / (nl * np.sqrt(nv**2 * (1 - alpha**2) + alpha**2)
                 + nv * np.sqrt(nl**2 * (1 - alpha**2) + alpha**2))
    return colour + np.asarray(IL, float) * nl * ((1 - fresnel) * c_diff / np.pi
                                                  + fresnel * d * vis)


POINTS = {  # (N, L, V, roughness, metallic)
    "head-on, mirror direction": ((0, 0, 1), (0, 0, 1), (0, 0, 1), 0.3, 0.0),
    "off the mirror direction": ((0, 0, 1), (0.3, 0.1, 1), (-0.5, 0.2, 1), 0.5, 0.4),
    "grazing light": ((0, 0, 1), (1, 0, 0.05), (0, 0.2, 1), 0.2, 0.0),
    "grazing view, metal": ((0, 0, 1), (0, 0.3, 1), (1, 0, 0.03), 0.6, 1.0),
    "roughness 1": ((0, 1, 1), (1, 1, 1), (0, 0, 1), 1.0, 0.5),
    "light behind": ((0, 0, 1), (0.2, 0, -1), (0, 0, 1), 0.4, 0.0),
    "R.V <= 0": ((0, 0, 1), (1, 0, 0.5), (1, 0, 0.5), 0.25, 1.0),
    "smooth metal at the peak": ((0, 0, 1), (0.2, 0, 1), (-0.2, 0, 1), 0.05, 1.0),
}


@pytest.mark.parametrize("point", POINTS)
def test_shading_matches_the_specification(point):
    n, light, v, roughness, metallic = POINTS[point]
    values = dict(base_color=[0.8, 0.5, 0.2], roughness=roughness, metallic=metallic,
                  ra=[0.1, 0.2, 0.3], Ia=[0.5, 0.5, 0.5], IL=[[0.9, 0.8, 0.7]])
    sc = single_pixel_scene(_unit(n), _unit(v), [pf.DirectionalLight(_unit(light))])
    shaded = np.asarray(pf.render(GGXParams(**values), sc))[0, 0]
    expected = reference(n, light, v, **{k: (np.asarray(x)[0] if k == "IL" else x)
                                     for k, x in values.items()})
    # D's denominator 1 - (N.H)^2 (1 - alpha^2) cancels to about alpha^2 at the peak, so
    # either form loses about log10(1 / alpha^2) digits there.
    alpha = roughness**2
    np.testing.assert_allclose(shaded, expected, rtol=1e-12 + 1e-15 / alpha**2, atol=1e-15)


def _params(**changes):
    values = dict(base_color=[0.6, 0.35, 0.2], roughness=0.35, metallic=0.3,
                  ra=[0.2, 0.15, 0.1], Ia=[0.3, 0.3, 0.3],
                  IL=[[0.7, 0.7, 0.7], [0.4, 0.5, 0.6], [0.5, 0.45, 0.4]])
    return GGXParams(**{**values, **changes})


def _recover(truth, known, lights=None):
    sc = scene()
    per_image = lights or [None]
    images = [pf.render(truth, sc, lights=on) for on in per_image]
    return pf.fit(sc, images, model="ggx", lights=per_image, known=known)


@pytest.mark.parametrize("metallic", [0.0, 0.3, 1.0])
def test_noise_free_recovery(metallic):
    truth = _params(metallic=metallic)
    result = _recover(truth, {"Ia": 0.3, "IL": [[0.7, 0.7, 0.7], None, None]})
    assert result.ok, result.warnings
    fitted, true = (np.asarray(GGX.to_vector(p)) for p in (result.params, truth))
    np.testing.assert_allclose(fitted, true, rtol=1e-6, atol=1e-9)
    fitted_err = np.sqrt(np.diag(result.covariance))[np.diag(result.covariance) > 0]
    assert fitted_err.size and np.all(np.isfinite(fitted_err))


def test_ambient_gauge_with_nothing_known_but_one_light():
    truth = _params()
    result = _recover(truth, {"IL": [[0.7, 0.7, 0.7], None, None]})
    gauges = result.identifiability.gauges
    assert result.ok and [g[:8] for g in gauges] == ["Ia.r = 1", "Ia.g = 1", "Ia.b = 1"], gauges
    np.testing.assert_allclose(result.params.Ia, 1.0)
    np.testing.assert_allclose(result.params.ra * result.params.Ia, truth.ra * truth.Ia,
                               rtol=1e-6)
    sc = scene()
    no_gauge = pf.fit(sc, pf.render(truth, sc), model="ggx", gauge=False,
                      known={"IL": [[0.7, 0.7, 0.7], None, None]})
    assert not no_gauge.identifiability.gauges and not no_gauge.ok
    assert {"Ia.r", "ra.r"} <= set(no_gauge.undetermined), no_gauge.undetermined


@pytest.mark.parametrize("known, field", [({"h": 3.0}, "known"),
                                          ({"metallic": 1.5}, "known.metallic"),
                                          ({"base_color": [0.2, 0.3]}, "known.base_color"),
                                          ({"IL": [0.5]}, "known.IL")])
def test_bad_known_values_are_input_errors(known, field):
    with pytest.raises(pf.InputError) as error:
        GGX.parse_known(known, 3)
    assert error.value.field == field


def test_parameter_json_round_trip():
    truth = _params()
    doc = GGX.to_dict(truth)
    assert doc["model"] == "ggx" and doc["roughness"] == pytest.approx(0.35)
    back = GGX.from_dict(doc)
    np.testing.assert_array_equal(GGX.to_vector(back), GGX.to_vector(truth))
    with pytest.raises(pf.InputError):
        GGX.from_dict({k: v for k, v in doc.items() if k != "metallic"})


def test_cli_fits_and_renders_ggx(tmp_path):
    import json

    from phongfit._cli import main

    sc, truth = scene(size=24), _params()
    lights = [[0], [1], [2]]
    images = [np.asarray(pf.render(truth, sc, lights=on)) for on in lights]
    path = pf.save_dataset(tmp_path / "d", sc, images, lights=lights, files=[
        f"image_{i}.exr" for i in range(3)], known={"Ia": 0.3, "IL": [[0.7] * 3, None, None]},
                           truth=truth)
    assert pf.load_dataset(path).truth.to_dict() == truth.to_dict()
    out = tmp_path / "r.json"
    assert main(["fit", str(path), "--model", "ggx", "--quiet", "--out", str(out)]) == 0
    doc = json.loads(out.read_text())
    assert doc["params"]["model"] == "ggx" and doc["converged"]
    fitted = params_from_dict(doc["params"])
    np.testing.assert_allclose(GGX.to_vector(fitted), GGX.to_vector(truth), rtol=1e-6)
    assert main(["render", str(path), "--params", str(out), "--out", str(tmp_path / "r"),
                 "--quiet"]) == 0
    rendered = pf.read_image(tmp_path / "r" / "image_1.exr")
    np.testing.assert_allclose(rendered, images[1], atol=1e-5)  # EXR stores float32


def test_shading_and_its_derivatives_stay_finite_as_roughness_goes_to_0():
    """A fit can drive roughness toward 0 through the logistic map (1e-100 is reachable in
    float64); D grows as 1 / alpha^2 at its peak, and alpha^2 underflows to 0 there, so
    without a floor the shading at the mirror direction was 0/0."""
    sc = single_pixel_scene([0, 0, 1], [0, 0, 1], [pf.DirectionalLight([0, 0, 1])])
    terms = GGX.terms(sc, jnp.arange(1), jnp.ones(1, bool))
    on = jnp.ones((1, 1))
    values = dict(base_color=[0.8, 0.5, 0.2], roughness=1e-100, metallic=0.5,
                  ra=[0.1, 0.2, 0.3], Ia=[0.5, 0.5, 0.5], IL=[[0.9, 0.8, 0.7]])
    phi = GGX.to_vector(GGXParams(**{**values, "roughness": 1e-3}))
    phi = phi.at[GGX.index("roughness", 1)].set(1e-100)
    shade = lambda v: GGX.shade(GGX.from_vector(v, 1), terms, on).ravel()  # noqa: E731
    assert np.all(np.isfinite(np.asarray(shade(phi))))
    assert np.all(np.isfinite(np.asarray(jax.jacfwd(shade)(phi))))


# A planned design for a metal on a flat sample (experiment 14's): one light near the
# normal, two near the mirror direction of a view 30 degrees off it, three below the
# sample's horizon (ambient alone).
FLAT_LIGHTS = [(-0.0489, -0.0331, 0.9983), (0.3292, -0.9417, -0.0687), (0.1562, 0.1913, 0.969),
               (-0.4918, -0.8666, -0.0846), (0.0983, -0.2931, 0.951), (0.764, -0.6452, -0.0015)]


def test_a_metal_on_a_flat_sample_with_known_lights_is_found_under_every_noise_draw():
    """Directional lights on a plane give each light's start features a constant N.L, so a
    start with one column per light split the ambient among the lights arbitrarily: from
    it, 7 of 8 noisy fits ended (reported converged) with base_color.r at its bound 1 and
    metallic 0.70-0.80 or 1 for a truth of 0.9. With the intensities known the start sums
    the lights and searches the colour (`known_lights_fit`)."""
    size = 16
    y, x = np.mgrid[1:-1:size * 1j, -1:1:size * 1j]
    position = np.stack([x, y, np.zeros_like(x)], -1)
    gbuffer = pf.GBuffer(position, np.broadcast_to([0.0, 0, 1], position.shape),
                         np.ones((size, size), bool))
    lights = [pf.DirectionalLight(_unit(d)) for d in FLAT_LIGHTS]
    sc = pf.Scene(pf.EyeCamera([0, -1.25, 2.5 * np.cos(np.radians(30))]), lights, gbuffer)
    truth = GGXParams([0.9, 0.7, 0.4], 0.3, 0.9, [0.05] * 3, 0.3, [[1.0] * 3] * 6)
    on = [[k] for k in range(6)]
    clean = [np.asarray(pf.render(truth, sc, lights=o)) for o in on]
    rng = np.random.default_rng(0)
    for _ in range(4):
        images = [c + rng.normal(0, 0.01, c.shape) for c in clean]
        result = pf.fit(sc, images, lights=on, model="ggx", saturation=None, compare=False,
                        known={"Ia": [0.3] * 3, "IL": [[1.0] * 3] * 6})
        assert result.ok, result.warnings
        for field in ("base_color", "metallic", "roughness"):
            fitted, true = (np.asarray(getattr(p, field)) for p in (result.params, truth))
            stderr = np.asarray(result.stderr[field], float)
            assert np.all(np.abs(fitted - true) < 5 * stderr), (field, fitted, stderr)


def _random_problem(seed: int):
    """Experiment 10's random GGX problem `seed` (its recipe, drawn in the same order)."""
    rng = np.random.default_rng(seed)
    num_lights = int(rng.integers(1, 5))
    shape = str(rng.choice(["sphere", "plane-sphere", "cylinder"]))
    kind = str(rng.choice(["point", "directional"]))
    eye = ds._geometry._unit(rng.normal(size=3) * [0.3, 0.3, 0.1] + [0, 0.2, 1]) * 4
    sc = scene(shape, num_lights=num_lights, camera=ds.Pinhole(eye=tuple(eye)),
               seed=int(rng.integers(2**31)), light_kind=kind)
    intensities = rng.uniform(0.1, 2, 3), rng.uniform(0.1, 2, (num_lights, 3))
    metallic = float(rng.choice([0.0, 1.0])) if seed % 2 else float(rng.uniform(0, 1))
    truth = GGXParams(rng.uniform(0.02, 1, 3), float(rng.uniform(0.05, 1)), metallic,
                      rng.uniform(0.05, 1, 3), *intensities)
    return sc, truth


@pytest.mark.parametrize("seed", [413, 54])
def test_some_intensities_known_and_some_free_reach_the_optimum(seed):
    """Experiment 10's problems 413 (a smooth metal, two directional lights) and 54 (metallic
    0.77, two point lights): one image, Ia and IL[0] known, IL[1] free, noise-free. From the
    factored linear start alone they ended at rmse 4e-5 and 4e-2 of the data's (metallic
    0.906 for 1 and 0.649 for 0.769); the alternated start reaches the optimum."""
    sc, truth = _random_problem(seed)
    image = np.asarray(pf.render(truth, sc))
    known = {"Ia": np.asarray(truth.Ia).tolist(),
             "IL": [np.asarray(truth.IL[0]).tolist(), None]}
    result = pf.fit(sc, image, model="ggx", known=known, saturation=None)
    mask = np.asarray(sc.gbuffer.mask)
    assert result.rmse < 1e-6 * np.sqrt(np.mean(image[mask] ** 2)), result.params
    np.testing.assert_allclose(result.params.metallic, truth.metallic, atol=1e-5)


def _start_problem(truth, known, noise=0.0):
    """GGX model data of three images of `truth` (one light each; noise-free unless a
    `noise` standard deviation is given)."""
    from phongfit.fitting import _observe

    sc, rng = scene(), np.random.default_rng(0)
    images = [np.asarray(pf.render(truth, sc, lights=[k])) for k in range(3)]
    images = [image + noise * rng.standard_normal(image.shape) for image in images]
    values, free = GGX.parse_known(known, 3)
    return _observe.model_data(GGX, sc, images, np.eye(3), values, free, None, None)[0]


def test_the_starts_race_on_the_coarse_subsample_and_the_winner_ends_at_the_full_optimum():
    """With noise, every start is refined on every k-th pixel (here k = 4) and the best is
    refined on the whole subsample: it ends at that subsample's optimum, the one the race on
    the whole subsample (as before the coarse stage) reaches, not at the coarse one (which
    the noise of its fewer pixels moves)."""
    import equinox as eqx

    from phongfit._data import flat_views
    from phongfit._solve import make_solver, solve_from
    from phongfit.fitting import _starts
    from phongfit.models import NormalEquations

    truth = _params(metallic=0.6)
    data = _start_problem(truth, {"Ia": 0.3, "IL": [np.asarray(truth.IL[0]).tolist(), None,
                                                    None]}, noise=1e-3)
    solver, normal_fn = make_solver("lm", 1e-10, 1e-12), NormalEquations(GGX)
    starts = GGX.starts(flat_views(data))
    loss = eqx.filter_jit(lambda phi, d: normal_fn(phi, d)[2])

    def polished(phi):
        return solve_from(phi, data, solver, max_steps=256, normal_fn=normal_fn,
                          bounds=GGX.bounds(3))[0]

    race, most = eqx.filter_jit(_starts.best_start), _starts.values(data) // 4
    whole, _ = race(starts, data, solver, 64, normal_fn, GGX.bounds(3),
                    coarse_values=_starts.values(data))
    staged, refined = race(starts, data, solver, 64, normal_fn, GGX.bounds(3),
                           coarse_values=most)
    thin = _starts.coarse(data, most)
    assert thin.observed.shape[1] == -(-data.observed.shape[1] // 4)
    assert int(refined) == starts.shape[0]
    raced, _ = eqx.filter_jit(_starts._race)(starts, thin, solver, 256, normal_fn,
                                             GGX.bounds(3))
    # the coarse optimum is not the whole subsample's; the staged one is, and is the race's
    assert float(loss(raced, data)) > float(loss(staged, data)) * (1 + 1e-6)
    np.testing.assert_allclose(loss(staged, data), loss(polished(staged), data), rtol=1e-10)
    np.testing.assert_allclose(staged, whole, rtol=1e-6, atol=1e-9)
    # without the refinement (`refine=False`: where the subsample is most of the pixels,
    # the solve on every pixel goes on from the winner), the race's own winner
    unrefined, _ = race(starts, data, solver, 64, normal_fn, GGX.bounds(3),
                        coarse_values=most, refine=False)
    np.testing.assert_allclose(unrefined, raced, rtol=1e-12, atol=1e-14)


def test_the_race_winner_is_refined_on_the_start_subsample_only_where_it_is_a_small_part():
    """`refines` (from the shapes alone): the start's subsample is refined on where every
    pixel holds more than `REFINE_OVER` times its pixel-images; `fit`'s solve asks it (the
    refinement's solve is traced into `_solve` exactly where it says so)."""
    import equinox as eqx

    from phongfit._solve import make_solver
    from phongfit.fitting import _fit, _starts

    truth = _params(metallic=0.6)
    data = _start_problem(truth, {"Ia": 0.3, "IL": [np.asarray(truth.IL[0]).tolist(), None,
                                                    None]}, noise=1e-3)
    pixels = data.observed.shape[1]
    part = eqx.tree_at(lambda d: (d.observed, d.weight), data,
                       (data.observed[:, : pixels // 4], data.weight[:, : pixels // 4]))
    most = eqx.tree_at(lambda d: (d.observed, d.weight), data,
                       (data.observed[:, : pixels // 2 + 1], data.weight[:, : pixels // 2 + 1]))
    assert _starts.REFINE_OVER == 2
    assert _starts.refines(data, part) and not _starts.refines(data, most)
    assert not _starts.refines(data, data)

    calls = []
    solve_from = _starts.solve_from

    def counted(*args, **kwargs):
        calls.append(args[1].observed.shape)
        return solve_from(*args, **kwargs)

    solver = make_solver("lm", 1e-10, 1e-12)
    for over, refined in ((2, False), (0, True)):
        calls.clear()
        with pytest.MonkeyPatch.context() as patch:
            patch.setattr(_starts, "solve_from", counted)
            patch.setattr(_starts, "REFINE_OVER", over)
            # the race's subsample coarser than the start's, so that there is a refinement
            patch.setattr(_fit, "best_start", functools.partial(
                _starts.best_start, coarse_values=_starts.values(data) // 4))
            jax.eval_shape(lambda d, s: _fit._solve.__wrapped__(GGX, d, s, solver, solver, 64),
                           data, data)
        assert calls == ([data.observed.shape] if refined else []), over


def test_the_colour_search_with_every_intensity_known_recovers_the_truth():
    """At the true roughness and metallic, noise-free: Ia ra in closed form and the colour
    searched in [0, 1] per channel (a 33-value grid, then 12 golden-section steps, which
    narrow the bracket of width 1/16 to 2e-4)."""
    from phongfit.models._ggx import _start_features
    from phongfit.models._linear_start import known_lights_fit

    truth = _params(metallic=0.6)
    data = _start_problem(truth, {"Ia": 0.3, "IL": np.asarray(truth.IL).tolist()})
    u = _start_features(data.terms, truth.roughness, truth.metallic)
    (ambient, colour), ssr = known_lights_fit(data, u, jnp.asarray(truth.IL))
    np.testing.assert_allclose(colour, truth.base_color, atol=2e-4)
    np.testing.assert_allclose(ambient, np.asarray(truth.Ia) * np.asarray(truth.ra),
                               atol=2e-4)
    assert float(ssr) < 1e-6 * float(jnp.sum(data.weight * data.observed**2))


def test_the_free_intensities_given_the_colour_are_the_least_squares_ones():
    """Given the true colour and Ia ra, the free intensities (IL[1], IL[2]) come out exact and
    the known one (IL[0]) stays as given, whatever the free ones held before."""
    from phongfit.models._ggx import _start_features
    from phongfit.models._linear_start import _lights_given_colour

    truth = _params(metallic=0.6)
    data = _start_problem(truth, {"Ia": 0.3, "IL": [np.asarray(truth.IL[0]).tolist(), None,
                                                   None]})
    free = GGX.split(np.asarray(data.free), 3)
    known = GGX.split(data.known, 3)
    u = _start_features(data.terms, truth.roughness, truth.metallic)
    lights = _lights_given_colour(data, u, jnp.asarray(truth.base_color),
                                  jnp.asarray(truth.Ia) * jnp.asarray(truth.ra), free["IL"],
                                  known["IL"])
    np.testing.assert_allclose(lights, truth.IL, rtol=1e-9)


@pytest.mark.parametrize("metallic", [0.0, 0.3, 0.82, 1.0])
def test_the_fresnel_start_is_the_truth_on_noise_free_data(metallic):
    """Noise-free, with the roughness searched and metallic between the grid's values (or
    at its ends): metallic and the base colour come out of one linear fit in closed form,
    and the free intensities and Ia ra with them. Experiment 20's GGX seed 12 (metallic
    0.823) failed from the grid's starts, which left its blue at 0.015 for 0.744."""
    from phongfit.models._ggx import DIELECTRIC_F0, ROUGHNESS_GRID, _start_features, lobes
    from phongfit.models._ggx_start import fresnel_start

    truth = _params(metallic=metallic, roughness=0.42, base_color=[0.65, 0.56, 0.74])
    data = _start_problem(truth, {"Ia": 0.3, "IL": [np.asarray(truth.IL[0]).tolist(), None,
                                                   None]})
    start = fresnel_start(GGX, data, lobes, _start_features, (*ROUGHNESS_GRID, 1.0),
                          DIELECTRIC_F0)
    got = GGX.from_vector(start[0], 3)
    # The roughness from 12 golden-section steps in log roughness between 0.3 and 0.65:
    # about 2e-3 of it; the rest follow from it.
    np.testing.assert_allclose(got.roughness, truth.roughness, rtol=3e-3)
    # A start keeps unit-range values in [0.02, 0.98], where the logistic map is not flat.
    np.testing.assert_allclose(got.metallic, np.clip(metallic, 0.02, 0.98), atol=5e-3)
    np.testing.assert_allclose(got.base_color, truth.base_color, atol=1e-2)
    np.testing.assert_allclose(got.IL, truth.IL, rtol=2e-2)


def test_the_fresnel_start_at_the_true_roughness_is_exact():
    """The closed form itself: at the true roughness (known) metallic, the base colour and
    the intensities are the truth to rounding."""
    from phongfit.models._ggx import DIELECTRIC_F0, _start_features, lobes
    from phongfit.models._ggx_start import fresnel_start

    truth = _params(metallic=0.823, roughness=0.455, base_color=[0.65, 0.56, 0.74])
    data = _start_problem(truth, {"Ia": 0.3, "roughness": 0.455,
                                  "IL": [np.asarray(truth.IL[0]).tolist(), None, None]})
    got = GGX.from_vector(fresnel_start(GGX, data, lobes, _start_features, (0.5,),
                                        DIELECTRIC_F0)[0], 3)
    np.testing.assert_allclose(got.metallic, 0.823, rtol=1e-8)
    np.testing.assert_allclose(got.base_color, truth.base_color, rtol=1e-8)
    np.testing.assert_allclose(got.IL, truth.IL, rtol=1e-8)
    np.testing.assert_allclose(np.asarray(got.Ia) * np.asarray(got.ra),
                               np.asarray(truth.Ia) * np.asarray(truth.ra), rtol=1e-8)


def test_once_a_refined_start_is_exact_no_other_is_refined():
    """Noise-free, the Fresnel start has the least loss of GGX's starts, is refined first
    and fits exactly, so no other start is refined (on experiment 11's 8 images each of the
    grid's crawled hundreds of steps into a poorer basin); with noise no start is exact and
    every one is refined."""
    import equinox as eqx

    from phongfit._data import flat_views
    from phongfit._solve import make_solver
    from phongfit.fitting._starts import best_start
    from phongfit.models import NormalEquations

    truth = _params(metallic=0.6)
    known = {"Ia": 0.3, "IL": [np.asarray(truth.IL[0]).tolist(), None, None]}
    choose = eqx.filter_jit(best_start)
    for noise in (0.0, 1e-3):
        data = _start_problem(truth, known, noise)
        starts = GGX.starts(flat_views(data))
        phi, refined = choose(starts, data, make_solver("lm", 1e-6, 1e-8), 64,
                              NormalEquations(GGX), GGX.bounds(3))
        assert int(refined) == (1 if noise == 0 else starts.shape[0]), noise
        got = GGX.from_vector(phi, 3)
        np.testing.assert_allclose(got.metallic, 0.6, atol=1e-6 if noise == 0 else 1e-2)
        np.testing.assert_allclose(got.base_color, truth.base_color,
                                   atol=1e-6 if noise == 0 else 1e-2)
