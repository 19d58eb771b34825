"""Every model of the protocol, from one table (`helpers.MODEL_CASES`): finite-difference
gradients, its normal equations (its own path and the default blockwise one) against a dense
Jacobian, noise-free recovery from the default start, no recompilation, float32, the
identifiability report, and left-out pixels."""


import equinox as eqx
import jax
import jax.flatten_util
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import MODEL_CASES, MODEL_LIGHTS, scene

import phongfit as pf
from phongfit import _data, _stats
from phongfit.fitting import _observe
from phongfit.models._normal import blockwise_normal_equations

IDS = [case[0] for case in MODEL_CASES]
SIZE = 20


def _images(name, params, sc, lights=MODEL_LIGHTS):
    return [np.array(pf.render(params, sc, model=name, lights=on)) for on in lights]


def _relative(fitted, true, name):
    spec = pf.get_model(name)
    a, b = (np.asarray(spec.to_vector(p)) for p in (fitted, true))
    return np.max(np.abs(a - b) / np.maximum(np.abs(b), 1e-3))


def test_the_compressed_jacobian_has_one_tangent_per_rgb_parameter():
    """GGX with 2 lights in an image's slots: base_color, roughness, metallic, ra, Ia and
    two IL are 7 tangents, each RGB one standing for its three entries channel by channel;
    a model that is not channel-separable gets one tangent per entry (17)."""
    from phongfit.models._normal import tangent_groups

    spec = pf.get_model("ggx")
    groups = tangent_groups(spec, 3, 2)
    assert groups.shape == (7, 3)
    np.testing.assert_array_equal(groups[0], [0, 1, 2])  # base_color r, g, b
    np.testing.assert_array_equal(groups[1], [3, 3, 3])  # roughness, every channel
    np.testing.assert_array_equal(groups[-1], [14, 15, 16])  # the second slot's IL

    class Coupled(type(spec)):
        channel_separable = False

    plain = tangent_groups(Coupled(), 3, 2)
    np.testing.assert_array_equal(plain, np.stack([np.arange(17)] * 3, axis=1))


@pytest.mark.parametrize("case", MODEL_CASES, ids=IDS)
def test_gradients_match_finite_differences(case):
    name, params, _ = case
    spec = pf.get_model(name)
    sc = scene(size=12)
    terms = spec.terms(sc, jnp.arange(144), jnp.asarray(np.asarray(sc.gbuffer.mask)).ravel())
    on = jnp.asarray([[1.0, 0, 0], [0, 1, 1]])
    weights = jax.random.normal(jax.random.PRNGKey(1), (2, 144, 3), jnp.float64)
    loss = lambda v: jnp.sum(weights * spec.shade(spec.from_vector(v, 3), terms, on))  # noqa: E731
    phi = spec.to_vector(params)
    grad = np.asarray(jax.grad(loss)(phi))
    for i, label in enumerate(spec.names(3)):
        step = 1e-6 * max(1.0, abs(float(phi[i])))
        e = jnp.zeros_like(phi).at[i].set(step)
        numeric = float((loss(phi + e) - loss(phi - e)) / (2 * step))
        assert abs(grad[i] - numeric) <= 1e-6 * max(1.0, abs(numeric)), (label, grad[i],
                                                                        numeric)


@pytest.mark.parametrize("case", [c for c in MODEL_CASES if pf.get_model(c[0]).lights_linear],
                         ids=[c[0] for c in MODEL_CASES if pf.get_model(c[0]).lights_linear])
def test_a_lights_linear_model_shades_as_its_factors_say(case):
    """`light_response` does not depend on Ia or IL, and `shade` is Ia times its ambient
    factor plus each light's IL times its own: what the lights-linear normal equations
    assume."""
    name, params, _ = case
    spec = pf.get_model(name)
    sc = scene(size=12)
    terms = spec.terms(sc, jnp.arange(144), jnp.asarray(np.asarray(sc.gbuffer.mask)).ravel())
    other = eqx.tree_at(lambda p: (p.Ia, p.IL), params, (params.Ia * 1.7, params.IL[::-1]))
    ambient, per_light = map(np.asarray, spec.light_response(params, terms))
    for a, b in zip((ambient, per_light), spec.light_response(other, terms)):
        np.testing.assert_array_equal(a, np.asarray(b))
    on = np.array([[1.0, 0, 0], [0, 1, 1]])
    expected = (np.asarray(params.Ia) * ambient
                + np.einsum("pkc,ik,kc->ipc", per_light, on, np.asarray(params.IL)))
    np.testing.assert_allclose(np.asarray(spec.shade(params, terms, jnp.asarray(on))),
                               expected, rtol=1e-12, atol=1e-15)
    assert np.any(per_light > 0)


# Known material parameters, for the lights-linear path's tangents of free entries only
# (GGX's roughness and ra known; Strauss's s known and t, which is known by default, freed).
_GGX, _STRAUSS = (next(c for c in MODEL_CASES if c[0] == n) for n in ("ggx", "strauss"))
KNOWN_MATERIAL = (
    ("ggx", _GGX[1], {**_GGX[2], "roughness": 0.35, "ra": [0.2, 0.15, 0.1]}),
    ("strauss", pf.StraussParams([0.9, 0.6, 0.2], 0.8, 0.6, 0.1, 0.2, [1.0, 0.6, 0.5]),
     {**_STRAUSS[2], "s": 0.8, "t": None}),
)


@pytest.mark.parametrize("case", MODEL_CASES + KNOWN_MATERIAL,
                         ids=IDS + [f"{c[0]}-known-material" for c in KNOWN_MATERIAL])
def test_normal_equations_match_the_dense_jacobian(case, monkeypatch):
    """The model's own path (the Phong family's sufficient statistics) and the default
    forward-mode blocks (both forced small here, so that several are summed) against
    `jax.jacfwd` of the whole weighted residual, away from the solution."""
    monkeypatch.setattr(_data, "CHUNK", 128)
    monkeypatch.setattr(_observe, "CHUNK", 128)
    monkeypatch.setattr(_stats, "BLOCK_VALUES", 128)
    name, params, known = case
    spec = pf.get_model(name)
    sc = scene(size=24)
    rng = np.random.default_rng(0)
    images = [im + rng.normal(0, 0.01, im.shape) for im in _images(name, params, sc)]
    values, free = spec.parse_known(known, 3)
    lights_on = np.array([[1, 0, 0], [0, 1, 1], [1, 1, 1]], float)
    data, _, _, _ = _observe.model_data(spec, sc, images, lights_on, values, free, None, None)
    assert data.observed.shape[1] >= 3 * 128
    truth = np.asarray(spec.to_vector(params))
    phi = jnp.asarray(np.where(free, truth * np.where(spec.bounds(3).unit, 0.9, 1.1),
                               values))

    def residual(v):
        shaded = spec.shade(spec.from_vector(v, 3), data.terms, data.lights_on)
        return ((shaded - data.observed) * jnp.sqrt(data.weight)).ravel()

    jac = np.asarray(jax.jacfwd(residual)(phi))[:, free]
    r = np.asarray(residual(phi))
    blockwise = lambda p, d: blockwise_normal_equations(spec, p, d)  # noqa: E731
    for path in (spec.normal_equations, blockwise):
        jtj, jtr, ssr = map(np.asarray, path(phi, data))
        np.testing.assert_allclose(jtj[np.ix_(free, free)], jac.T @ jac, rtol=1e-9,
                                   atol=1e-12 * np.abs(jac.T @ jac).max())
        np.testing.assert_allclose(jtr[free], jac.T @ r, rtol=1e-9,
                                   atol=1e-12 * np.abs(jac.T @ r).max())
        np.testing.assert_allclose(float(ssr), float(r @ r), rtol=1e-12)
    # The blocks differentiate only along the free entries (the sufficient statistics form
    # every entry; the solver reads only the free ones).
    assert not np.any(jtj[~free]) and not np.any(jtr[~free])


@pytest.mark.parametrize("case", MODEL_CASES, ids=IDS)
def test_tied_intensities_move_with_their_anchor_in_the_normal_equations(case):
    """Intensities known relative to one another (`"IL_scale": "free"`): the fitted vector
    is each channel's anchor (light 0's entry) and the material, every other intensity its
    ratio times the anchor (`tie_up`). `NormalEquations` over those entries against
    `jax.jacfwd` of the weighted residual through the ties, away from the solution: a tied
    light's pixels count in its anchor's row."""
    from phongfit.models import NormalEquations

    name, params, known = case
    spec = pf.get_model(name)
    sc = scene(size=16)
    rng = np.random.default_rng(0)
    images = [im + rng.normal(0, 0.01, im.shape) for im in _images(name, params, sc)]
    intensities = np.asarray(params.IL, float).reshape(3, -1) * np.ones((1, 3))
    tied = {**known, "IL": (intensities / 2).tolist(), "IL_scale": "free"}
    values, free = spec.parse_known(tied, 3)
    lights_on = np.array([[1, 0, 0], [0, 1, 1], [1, 1, 1]], float)
    data = _observe.model_data(spec, sc, images, lights_on, values, free, None, None,
                               spec.ties(tied, 3))[0]
    assert data.tie
    truth = np.asarray(spec.to_vector(params))
    moving = np.flatnonzero(free)
    start = jnp.asarray(np.where(free, truth * np.where(spec.bounds(3).unit, 0.9, 1.1),
                                 data.known))[moving]

    def vector(v):
        return _data.tie_up(data.known.at[moving].set(v), data)

    def residual(v):
        shaded = spec.shade(spec.from_vector(vector(v), 3), data.terms, data.lights_on)
        return ((shaded - data.observed) * jnp.sqrt(data.weight)).ravel()

    jac, r = np.asarray(jax.jacfwd(residual)(start)), np.asarray(residual(start))
    jtj, jtr, ssr = map(np.asarray, NormalEquations(spec)(vector(start), data))
    np.testing.assert_allclose(jtj[np.ix_(moving, moving)], jac.T @ jac, rtol=1e-9,
                               atol=1e-12 * np.abs(jac.T @ jac).max())
    np.testing.assert_allclose(jtr[moving], jac.T @ r, rtol=1e-9,
                               atol=1e-12 * np.abs(jac.T @ r).max())
    np.testing.assert_allclose(float(ssr), float(r @ r), rtol=1e-12)


@pytest.mark.parametrize("case", MODEL_CASES, ids=IDS)
def test_noise_free_recovery_from_the_default_start(case):
    name, params, known = case
    sc = scene(size=SIZE)
    result = pf.fit(sc, _images(name, params, sc), model=name, lights=list(MODEL_LIGHTS),
                    known=known)
    assert result.ok and result.model == name, result.warnings
    assert _relative(result.params, params, name) < 1e-6
    assert result.rmse < 1e-9


@pytest.mark.parametrize("case", MODEL_CASES, ids=IDS)
def test_a_second_fit_of_the_same_shapes_does_not_compile_again(case):
    name, params, known = case
    sc = scene(size=SIZE)
    lights = list(MODEL_LIGHTS)
    pf.fit(sc, _images(name, params, sc), model=name, lights=lights, known=known)
    spec = pf.get_model(name)
    _, free = spec.parse_known(known, 3)
    other = spec.from_vector(jnp.where(free, spec.to_vector(params) * 0.9,
                                       spec.to_vector(params)), 3)
    images = _images(name, other, sc)
    compiles = []
    listener = lambda event, *args, **kwargs: compiles.append(event)  # noqa: E731
    jax.monitoring.register_event_duration_secs_listener(listener)
    try:
        pf.fit(sc, images, model=name, lights=lights, known=known)
    finally:
        jax.monitoring.unregister_event_duration_listener(listener)
    assert not [e for e in compiles if "compil" in e and "backend" in e], compiles


@pytest.mark.parametrize("case", MODEL_CASES, ids=IDS)
def test_saturated_and_non_finite_pixels_are_left_out(case):
    name, params, known = case
    sc = scene(size=SIZE)
    images = _images(name, params, sc)
    rows, cols = np.nonzero(np.asarray(sc.gbuffer.mask))
    images[0][rows[:5], cols[:5]] = np.nan
    images[1][rows[5:12], cols[5:12], 1] = 1.5  # one channel over the saturation level
    mask = np.asarray(sc.gbuffer.mask)
    saturated = sum(int(np.sum(mask & np.any(np.nan_to_num(im) >= 1, axis=-1)))
                    for im in images)
    assert saturated >= 7
    result = pf.fit(sc, images, model=name, lights=list(MODEL_LIGHTS), known=known)
    assert result.pixels["nonfinite"] == 5 and result.pixels["saturated"] == saturated
    assert result.ok and _relative(result.params, params, name) < 1e-6


@pytest.mark.parametrize("case", MODEL_CASES, ids=IDS)
def test_identifiability_report_names_what_one_image_with_nothing_known_leaves_open(case):
    """With nothing known, the model's structural gauges are applied (and named), or with
    gauge=False their parameters are reported undetermined; a light that no image turns on
    leaves its IL undetermined, with the reason."""
    name, params, _ = case
    spec = pf.get_model(name)
    sc = scene(size=SIZE)
    lights = [[0], [1]]  # light 2 is never on
    images = _images(name, params, sc, lights)
    gauged = pf.fit(sc, images, model=name, lights=lights)
    candidates = spec.gauge_candidates(np.ones(spec.size(3), bool), 3, np.array([1, 1, 0]))
    assert len(gauged.identifiability.gauges) == len(candidates)
    assert {"IL[2].r", "IL[2].g", "IL[2].b"} <= set(gauged.undetermined)
    assert any("light(s) [2]" in m for m in gauged.identifiability.messages)
    free = pf.fit(sc, images, model=name, lights=lights, gauge=False)
    names = np.asarray(spec.names(3))
    fixed = {str(names[c.fixes]) for c in candidates}
    assert fixed <= set(free.undetermined), (fixed, free.undetermined)
    assert not free.identifiability.gauges


def test_gauged_null_directions_leave_nothing_undetermined_at_float32_rounding():
    """The computed null space of a float32 normal matrix is the gauges' span only up to
    rounding (seen: a 96-image relative-intensity capture had every parameter reported
    undetermined in float32): what the gauges span, rotated by rounding, stays gauged; a
    direction genuinely outside them is still reported."""
    from phongfit.fitting._identify import analyse
    from phongfit.models import Gauge
    rng = np.random.default_rng(0)
    names = ["a", "b", "c", "d", "e"]
    gauge = np.array([1.0, -1.0, 0, 0, 0])  # a*b shows, not a and b apart
    a = rng.normal(size=(40, 5))
    a -= np.outer(a @ gauge, gauge) / (gauge @ gauge)
    a[:, 3] *= 0.05  # a weakly seen parameter: a small gap above the null eigenvalue
    noise = rng.normal(size=(5, 5)) * 1e-5
    jtj = a.T @ a + noise + noise.T  # the null eigenvalue lifted and turned by rounding
    phi, free = np.ones(5), np.ones(5, bool)
    candidates = [Gauge(direction=gauge, fixes=0, sentence="a = 1")]
    report, applied = analyse(jtj, phi, free, names=names, candidates=candidates,
                              lights_used=[True], tol=1e-3, gauge=True)
    assert len(applied) == 1 and report.determined, report
    jtj_e = jtj.copy()
    jtj_e[4, :] = jtj_e[:, 4] = 0  # e shows in no pixel
    report, _ = analyse(jtj_e, phi, free, names=names, candidates=candidates,
                        lights_used=[True], tol=1e-3, gauge=True)
    assert report.undetermined == ("e",), report


def test_a_weak_direction_below_float32_resolution_is_said_to_be_unresolved():
    """A direction the data pin weakly (singular value 1e-5 of the largest: above float64's
    tolerance, below float32's) is reported in float32 as one float32 cannot resolve, not
    as a structural cause such as an unseen highlight (seen: a 128-image, 3-lights float32
    fit named 'no pixel shows a highlight' for a colour channel's intensity scale, which
    float64 determines). A parameter that shows in no pixel keeps its structural message."""
    from phongfit.fitting._identify import analyse
    rng = np.random.default_rng(0)
    names = ["rd", "rs", "h", "e"]
    rotation, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    jtj = np.zeros((4, 4))  # e (the last) shows in no pixel
    # Singular values 1, 0.5 and 1e-5: the last direction, weak, mixes rd, rs and h.
    jtj[:3, :3] = rotation @ np.diag([1.0, 0.25, 1e-10]) @ rotation.T
    phi, free = np.ones(4), np.ones(4, bool)
    common = dict(names=names, candidates=[], lights_used=[True], highlight_fields=("rs", "h"),
                  gauge=True)
    report, _ = analyse(jtj, phi, free, tol=1e-3, **common)
    text = " ".join(report.messages)
    assert "float32 cannot tell" in text and "fit in float64" in text
    assert "no pixel shows one" not in text
    assert "not determined by the data: e" in text
    report, _ = analyse(jtj, phi, free, tol=1e-7, **common)  # float64 resolves it
    assert report.undetermined == ("e",)
    assert "float32" not in " ".join(report.messages)


def test_float32_fits_of_every_model_recover_the_truth(float32_fits):
    """In a fresh float32 process (`conftest.float32_fits`)."""
    rows = float32_fits["rows"]
    assert [row[0] for row in rows] == IDS
    for name, dtype, ok, error in rows:
        assert dtype == "float32" and ok == "True", (name, ok)
        assert float(error) < 2e-3, (name, error)


@pytest.mark.parametrize("case", MODEL_CASES, ids=IDS)
def test_the_cramer_rao_bound_is_sigma_squared_over_the_dense_fisher_information(case):
    """`cramer_rao_bound` against sigma^2 (J^T J)^-1 with J from `jax.jacfwd` of the rendered
    pixels (an independent path: no normal equations, no blocks)."""
    name, params, known = case
    spec = pf.get_model(name)
    sc = scene(size=12)
    lights = list(MODEL_LIGHTS)
    bound = pf.cramer_rao_bound(sc, params, sigma=0.01, lights=lights, known=known,
                                model=name)
    values, free = spec.parse_known(known, 3)
    mask = np.asarray(sc.gbuffer.mask)

    def pixels(v):
        p = spec.from_vector(v, 3)
        return jnp.concatenate([pf.render(p, sc, model=name, lights=on)[mask].ravel()
                                for on in lights])

    jac = np.asarray(jax.jacfwd(pixels)(spec.to_vector(params)))[:, free]
    expected = 0.01**2 * np.linalg.inv(jac.T @ jac)
    np.testing.assert_allclose(bound[np.ix_(free, free)], expected, rtol=1e-8,
                               atol=1e-12 * np.abs(expected).max())
    assert not np.any(bound[~free])


def test_the_phong_statistics_hold_one_block_of_features(monkeypatch):
    """The Phong family's pass over the pixels (`_stats.normal_equations`) is cut into blocks
    of `BLOCK_VALUES` pixel-images: the sums of one block to rounding, and XLA temporaries
    that shrink with the block."""
    spec = pf.get_model("phong")
    sc = scene(size=64)
    params = next(case[1] for case in MODEL_CASES if case[0] == "phong")
    images = _images("phong", params, sc, lights=[[0], [1], [2]])
    values, free = spec.parse_known({}, 3)
    data, _, _, _ = _observe.model_data(spec, sc, images, np.eye(3), values, free, None, None)
    phi = jnp.asarray(spec.to_vector(params)) * 1.01

    def traced():  # traced anew under the BLOCK_VALUES of the moment
        jitted = eqx.filter_jit(lambda p, d: _stats.normal_equations(p, d))
        compiled = jitted.lower(phi, data).compile()
        temp = getattr(compiled, "compiled", compiled).memory_analysis().temp_size_in_bytes
        return jitted(phi, data), temp

    assert data.observed.shape[0] * data.observed.shape[1] < _stats.BLOCK_VALUES
    whole, whole_temp = traced()
    monkeypatch.setattr(_stats, "BLOCK_VALUES", 512)
    blocked, blocked_temp = traced()
    assert blocked_temp < whole_temp / 2, (blocked_temp, whole_temp)
    for a, b in zip(whole, blocked):
        np.testing.assert_allclose(np.asarray(b), np.asarray(a), rtol=1e-10,
                                   atol=1e-12 * float(np.max(np.abs(np.asarray(a)))))


@pytest.mark.parametrize("name", ["ggx", "strauss"])
def test_a_solve_holds_no_copy_of_the_terms(name, monkeypatch):
    """Linearizing the compressed residual (what optimistix does at every step) needs XLA
    temporaries of one block of pixels, not of every term: with the images as the outer loop
    of the blockwise normal equations, JAX hoisted the cutting of the terms into blocks out of
    it, a copy of every pixel's terms (GGX, 48 images of 512²: 263 MB), so the temporaries
    were at least the terms' size (here 1.8x and 1.6x; under 0.7x now, at 96², where the
    terms, whose light weights are bool, still outweigh one block's temporaries)."""
    from phongfit._solve import compressed_residual, to_unconstrained
    from phongfit.models import NormalEquations
    from phongfit.models._normal import LINEAR_SHARE

    spec = pf.get_model(name)
    # blocks of 128 pixels in the normal equations (the lights-linear path's are a share)
    monkeypatch.setattr(_data, "CHUNK", 128 * (LINEAR_SHARE if spec.lights_linear else 1))
    monkeypatch.setattr(_observe, "CHUNK", 128)
    sc = scene(size=96)
    params = next(case[1] for case in MODEL_CASES if case[0] == name)
    images = _images(name, params, sc, lights=[[0], [1], [2]])
    values, free = spec.parse_known({}, 3)
    data, _, _, _ = _observe.model_data(spec, sc, images, np.eye(3), values, free, None, None)
    terms = sum(a.nbytes for a in jax.tree_util.tree_leaves(data.terms))
    assert data.observed.shape[1] >= 16 * 128 and terms > 100_000
    bounds, normal_fn = spec.bounds(3), NormalEquations(spec)
    theta = to_unconstrained(spec.to_vector(params), data, bounds)

    def linearized(t, d):
        out, tangent = jax.linearize(lambda x: compressed_residual(x, d, normal_fn, bounds), t)
        return out, tangent(t)

    compiled = eqx.filter_jit(linearized).lower(theta, data).compile()
    temp = getattr(compiled, "compiled", compiled).memory_analysis().temp_size_in_bytes
    assert temp < terms, (temp, terms)


def test_weighted_energy_equals_the_sum_by_hand():
    """Per value and per pixel (last axis 1) weights, against NumPy."""
    rng = np.random.default_rng(3)
    observed = rng.normal(size=(2, 5, 3))
    for weight in (rng.uniform(size=(2, 5, 1)), rng.uniform(size=(2, 5, 3))):
        data = _data.ModelData(None, jnp.asarray(observed), jnp.asarray(weight),
                               jnp.ones((2, 1)), jnp.zeros((2, 1), jnp.int32),
                               jnp.ones((2, 1)), jnp.zeros(1), (True,))
        energy, total = map(float, _data.weighted_energy(data))
        full = np.broadcast_to(weight, observed.shape)
        np.testing.assert_allclose(energy, np.sum(full * observed**2), rtol=1e-12)
        np.testing.assert_allclose(total, full.sum(), rtol=1e-12)


@pytest.mark.parametrize("case", MODEL_CASES, ids=IDS)
def test_the_flat_layout_is_the_pytrees_and_its_indices_cannot_be_changed(case):
    name, params = case[0], case[1]
    spec = pf.get_model(name)
    num_lights = params.IL.shape[0]
    vector = np.asarray(spec.to_vector(params))
    flat, _ = jax.flatten_util.ravel_pytree(params)
    np.testing.assert_array_equal(vector, np.asarray(flat))
    rebuilt = spec.from_vector(vector, num_lights)
    for field in spec.fields():
        np.testing.assert_array_equal(np.asarray(getattr(rebuilt, field)),
                                      np.asarray(getattr(params, field)))
        index = spec.index(field, num_lights)
        np.testing.assert_array_equal(vector[index], np.asarray(getattr(params, field)))
        with pytest.raises(ValueError):
            index[...] = 0  # a shared, cached array: a caller's write would move every fit's
    assert len(spec.names(num_lights)) == spec.size(num_lights) == vector.size
    assert spec.names(num_lights + 1)[-1] == f"IL[{num_lights}].b"
    bounds = spec.bounds(num_lights)
    assert len(bounds.lower) == len(bounds.unit) == vector.size
