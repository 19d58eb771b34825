"""Parameter recovery, error bars, identifiability and compile-once behaviour of `fit`."""

import logging

import jax
import numpy as np
import pytest
from helpers import known_for, relative_error, scene, truth

import data_synth as ds
import phongfit as pf


def _fit_noise_free(sc, params, lights=None, known_lights=(0,)):
    per_image = lights or [None]
    images = [pf.render(params, sc, lights=on) for on in per_image]
    return pf.fit(sc, images, lights=per_image, known=known_for(params, known_lights))


CASES = {
    "sphere, point lights": dict(),
    "plane and sphere": dict(shape="plane-sphere"),
    "distant viewer, directional lights": dict(camera=ds.Orthographic((0.2, 0.3, 1.0)),
                                               light_kind="directional"),
    "cylinder": dict(shape="cylinder"),
}


@pytest.mark.parametrize("case", CASES)
def test_noise_free_recovery(case):
    sc = scene(**CASES[case])
    params = truth()
    result = _fit_noise_free(sc, params)
    assert result.converged and result.ok
    assert relative_error(result.params, params).max() < 1e-6


def test_several_images_with_different_lights():
    sc = scene()
    params = truth()
    result = _fit_noise_free(sc, params, lights=[[0], [1, 2], [0, 2]])
    assert result.ok
    assert relative_error(result.params, params).max() < 1e-6


def test_every_solver_recovers():
    sc = scene()
    params = truth()
    image = pf.render(params, sc)
    for solver in ("gauss-newton", "dogleg"):
        result = pf.fit(sc, image, known=known_for(params), solver=solver)
        assert result.converged, solver
        assert relative_error(result.params, params).max() < 1e-6, solver


def test_second_fit_of_the_same_shapes_does_not_compile_again():
    sc = scene()
    params = truth()
    known = known_for(params)
    pf.fit(sc, pf.render(params, sc), known=known)
    compiles = []
    listener = lambda event, *args, **kwargs: compiles.append(event)  # noqa: E731
    jax.monitoring.register_event_duration_secs_listener(listener)
    try:
        other = truth(rd=[0.3, 0.5, 0.6], h=12.0)
        result = pf.fit(sc, pf.render(other, sc), known=known_for(other))
    finally:
        jax.monitoring.unregister_event_duration_listener(listener)
    assert relative_error(result.params, other).max() < 1e-6
    assert not [e for e in compiles if "compile" in e and "backend" in e], compiles


class _Traced(logging.Handler):
    def __init__(self):
        super().__init__()
        self.names = []

    def emit(self, record):
        words = record.getMessage().split()
        if words[:2] == ["Finished", "tracing"]:
            self.names.append(words[2])


def test_a_fit_compiles_no_programs_to_move_or_cut_host_arrays():
    # jnp.asarray of a host array, and slicing a device array outside jit, each compile a
    # program per new shape (some 15 ms apiece at the start of every CLI run, where the solve
    # itself is stored); building the scene and the fit's data, and reading the result, use
    # device_put and host slices. The first fit compiles what any fit compiles once; the
    # second's G-buffer shapes (23², a size no other test uses) are new to the process.
    params = truth()
    pf.fit(scene(size=19), pf.render(params, scene(size=19)), known=known_for(params))
    image = pf.render(params, scene(size=23))
    traced, logger = _Traced(), logging.getLogger("jax")
    logger.addHandler(traced)
    try:
        with jax.log_compiles(True):
            result = pf.fit(scene(size=23), image, known=known_for(params))
    finally:
        logger.removeHandler(traced)
    assert relative_error(result.params, params).max() < 1e-6
    assert "_terms" in traced.names, traced.names  # the log was read
    assert not {"stage", "dynamic_slice", "reshape", "convert_element_type"} & set(
        traced.names), traced.names


DRAWS = 60
# Over DRAWS fits of P fitted parameters, the mean of the Mahalanobis distances
# (e - t)^T C^-1 (e - t) / P is 1 with a standard deviation of sqrt(2 / (DRAWS P)), 0.046
# here (P = 16); error bars off by 10% move it to 0.83 or 1.23. The bound sits between.
CALIBRATION = 0.12


def _mean_mahalanobis(errors, covariances) -> float:
    return float(np.mean([e @ np.linalg.solve(c, e) for e, c in zip(errors, covariances)])
                 / errors.shape[1])


def test_error_bars_and_the_cramer_rao_bound_match_the_monte_carlo_spread():
    """60 noisy fits: every estimate is within four of its standard errors; the reported
    covariances, and the Cramér–Rao bound of the design, each give a mean Mahalanobis
    distance of the errors within CALIBRATION of 1 — which error bars 10% too small or
    too large would fail, as the same draws show."""
    sc = scene()
    params = truth()
    sigma = 0.01
    clean = np.asarray(pf.render(params, sc))
    mask = np.asarray(sc.gbuffer.mask)[..., None]
    rng = np.random.default_rng(1)
    known = known_for(params)
    estimates, covariances = [], []
    for _ in range(DRAWS):
        noisy = clean + mask * rng.normal(0, sigma, clean.shape)
        # saturation None: every masked value is used, as the bound assumes.
        result = pf.fit(sc, noisy, known=known, saturation=None)
        assert result.ok
        estimates.append(np.asarray(pf._params.to_vector(result.params)))
        covariances.append(np.asarray(result.covariance))
    fitted = np.diag(covariances[0]) > 0
    assert fitted.sum() == 16
    true = np.asarray(pf._params.to_vector(params))
    errors = (np.array(estimates) - true)[:, fitted]
    reported = [c[np.ix_(fitted, fitted)] for c in covariances]
    assert np.all(np.abs(errors) <= 4 * np.sqrt([np.diag(c) for c in reported]))
    bound = pf.cramer_rao_bound(sc, params, sigma=sigma, known=known)[np.ix_(fitted,
                                                                             fitted)]
    assert abs(_mean_mahalanobis(errors, reported) - 1) < CALIBRATION
    assert abs(_mean_mahalanobis(errors, [bound] * DRAWS) - 1) < CALIBRATION
    for scale in (0.9, 1.1):  # error bars off by 10%: the test's power, on the same draws
        off = [c * scale**2 for c in reported]
        assert abs(_mean_mahalanobis(errors, off) - 1) > CALIBRATION


def test_nothing_known_names_the_products_and_applies_gauges():
    sc = scene()
    params = truth()
    result = pf.fit(sc, pf.render(params, sc))
    report = result.identifiability
    assert result.converged and report.determined
    text = " ".join(report.gauges)
    assert "Ia*ra" in text and "IL*rd" in text and len(report.gauges) == 6
    fitted = result.params
    # The gauge is exact: the same images, Ia = 1 and IL[0] = 1.
    np.testing.assert_allclose(np.asarray(fitted.Ia), 1.0)
    np.testing.assert_allclose(np.asarray(fitted.IL[0]), 1.0)
    np.testing.assert_allclose(np.asarray(fitted.ra), np.asarray(params.Ia * params.ra),
                               rtol=1e-6)
    np.testing.assert_allclose(np.asarray(fitted.rd), np.asarray(params.IL[0] * params.rd),
                               rtol=1e-6)
    np.testing.assert_allclose(np.asarray(pf.render(fitted, sc)),
                               np.asarray(pf.render(params, sc)), atol=1e-10)


def test_without_gauges_the_products_are_reported_undetermined():
    sc = scene()
    params = truth()
    result = pf.fit(sc, pf.render(params, sc), gauge=False)
    report = result.identifiability
    assert not report.determined and not result.ok
    assert {"Ia.r", "ra.r", "IL[0].r", "rd.r"} <= set(report.undetermined)
    assert result.stderr["Ia"][0] is None


def test_ia_and_one_intensity_known_determine_everything():
    sc = scene()
    params = truth()
    result = _fit_noise_free(sc, params)
    assert result.identifiability.determined and not result.identifiability.gauges
    assert all(v is not None for v in np.ravel(result.stderr["IL"]))


def test_unseen_highlight_leaves_rs_and_h_undetermined():
    sc = scene()
    params = truth(h=35.0)
    # A mask that removes every pixel with a visible highlight.
    geometry = pf.shading_geometry(sc)
    spec = np.zeros(sc.gbuffer.shape[0] * sc.gbuffer.shape[1])
    spec[np.asarray(geometry.index)[np.asarray(geometry.valid)]] = np.asarray(
        geometry.specular(35.0)).max(1)[np.asarray(geometry.valid)]
    usable = (spec == 0).reshape(sc.gbuffer.shape)
    result = pf.fit(sc, pf.render(params, sc), known=known_for(params), mask=usable)
    report = result.identifiability
    assert not report.determined
    assert {"rs.r", "h"} & set(report.undetermined)
    assert any("highlight" in m for m in report.messages)


@pytest.mark.parametrize("shape", [(5, 5), (2, 5, 5), "images+1"])
def test_a_mask_of_the_wrong_shape_is_refused_with_the_shapes_it_takes(shape):
    """Not the G-buffer's (H, W), nor one per image: an InputError that names both shapes
    (before: an IndexError from deep in the fit, or a second image's mask taken as the
    first's)."""
    sc = scene(size=8)
    image = np.nan_to_num(np.asarray(pf.render(truth(), sc)))
    if shape == "images+1":
        shape = (2, *sc.gbuffer.shape)
    with pytest.raises(pf.InputError) as error:
        pf.fit(sc, image, mask=np.ones(shape, bool))
    assert error.value.field == "mask"
    assert f"{tuple(sc.gbuffer.shape)}" in error.value.message
    assert f"{(1, *sc.gbuffer.shape)}" in error.value.message


def test_saturated_and_nonfinite_pixels_are_left_out_and_counted():
    sc = scene()
    params = truth()
    image = np.array(pf.render(params, sc))
    rows, cols = np.nonzero(np.asarray(sc.gbuffer.mask))
    image[rows[0], cols[0]] = np.nan
    image[rows[1], cols[1], 0] = 1.5
    result = pf.fit(sc, image, known=known_for(params))
    assert result.pixels["nonfinite"] == 1 and result.pixels["saturated"] == 1
    assert any("non-finite" in w for w in result.warnings)
    assert any("saturated" in w for w in result.warnings)
    assert relative_error(result.params, params).max() < 1e-6


# Random problems are linear float (HDR) data in the ranges, with values above 1 that
# are not saturated, so the saturation rule is switched off for them.
def _reached_optimum(problem) -> bool:
    """Noise-free, so the global optimum is a zero residual; and where the report says every
    parameter is determined, they must be the truth."""
    result = pf.fit(problem.scene, problem.images, known=problem.known, saturation=None)
    if not (result.converged and result.rmse < 1e-9):
        return False
    return (not result.identifiability.determined
            or relative_error(result.params, problem.truth).max() < 1e-5)


def test_random_problems_reach_the_global_optimum():
    failures = [seed for seed in range(12)
                if not _reached_optimum(ds.random_problem(seed, num_lights=3, shape="sphere"))]
    assert not failures


@pytest.mark.slow
def test_random_problems_reach_the_global_optimum_99_percent():
    total = 200
    ok = sum(_reached_optimum(ds.random_problem(1000 + seed)) for seed in range(total))
    assert ok >= 0.99 * total, ok


def test_result_json_round_trips():
    sc = scene()
    params = truth()
    result = _fit_noise_free(sc, params)
    doc = result.to_dict()
    back = pf.PhongParams.from_dict(doc["params"])
    np.testing.assert_array_equal(np.asarray(pf._params.to_vector(back)),
                                  np.asarray(pf._params.to_vector(result.params)))


def test_padded_pixel_lists_are_at_most_a_fifth_padding():
    """Bucketed sizes (so that masks of similar size share a compiled fit): never shorter
    than the list, never more than a fifth padding, and few distinct sizes."""
    from phongfit._geometry import padded_size

    sizes = {padded_size(count) for count in range(1, 5001)}
    for count in range(1, 5001):
        size = padded_size(count)
        assert size >= count
        assert count <= 64 and size == 64 or (size - count) / size <= 0.2, (count, size)
    assert len(sizes) <= 40


def test_a_matte_fit_with_no_intensity_known_still_gets_the_il_gauge():
    """rs known to be 0 (a matte material; h then known too): only IL * rd shows, and the
    IL-against-(rd, rs) gauge applies with rd the only one of the two that is free."""
    sc = scene()
    params = truth(rs=[0.0, 0.0, 0.0])
    result = pf.fit(sc, pf.render(params, sc),
                    known={"Ia": np.asarray(params.Ia).tolist(), "rs": [0.0, 0.0, 0.0],
                           "h": float(params.h)})
    report = result.identifiability
    assert report.determined, report
    assert sum("IL[0]" in g and "= 1" in g for g in report.gauges) == 3
    np.testing.assert_allclose(np.asarray(result.params.rd),
                               np.asarray(params.IL[0]) * np.asarray(params.rd), rtol=1e-6)
