"""A base colour map for GGX (`phongfit.fitting._texture_model`): GGX's shading is quadratic
in its base colour, so each pixel's colour is the best of the quartic's local minima."""

import json

import numpy as np
import pytest
from helpers import scene
from test_texture import LIGHTS, checkerboard

import phongfit as pf
from phongfit.fitting import _texture, _texture_model
from phongfit.models import GGX, GGXParams, get_model

KNOWN = {"Ia": 0.3, "IL": [[0.7] * 3, None, None]}
IL = [[0.7] * 3, [0.4, 0.5, 0.6], [0.5, 0.45, 0.4]]


def truth(metallic):
    return GGXParams([0.5] * 3, 0.35, metallic, [0.2, 0.15, 0.1], 0.3, IL)


def images(sc, params, noise=0.0, seed=0):
    albedo = checkerboard(sc.gbuffer.shape)
    mask = np.asarray(sc.gbuffer.mask)[..., None]
    rng = np.random.default_rng(seed)
    return albedo, [np.asarray(pf.render(params, sc, lights=on, albedo=albedo))
                    + mask * rng.normal(0, noise, (*sc.gbuffer.shape, 3)) for on in LIGHTS]


def test_base_colour_map_and_globals_are_recovered():
    sc = scene()
    albedo, clean = images(sc, truth(0.3))
    exact = pf.fit_textured(sc, clean, lights=LIGHTS, known=KNOWN, model="ggx")
    seen = np.isfinite(exact.albedo_stderr).all(-1)
    assert exact.ok and seen.sum() == np.asarray(sc.gbuffer.mask).sum()
    np.testing.assert_allclose(exact.albedo[seen], albedo[seen], atol=1e-9)
    np.testing.assert_allclose(GGX().to_vector(exact.params)[3:],
                               GGX().to_vector(truth(0.3))[3:], rtol=1e-9)
    assert np.isnan(exact.stderr_of("base_color.g"))  # the map has its own
    assert exact.to_dict()["texture"] == {"base_color": "per-pixel albedo map; params holds "
                                                        "its mean"}

    _, noisy = images(sc, truth(0.3), noise=0.005)
    result = pf.fit_textured(sc, noisy, lights=LIGHTS, known=KNOWN, model="ggx")
    z = (result.albedo - albedo)[seen] / result.albedo_stderr[seen]
    assert abs(np.std(z) - 1) < 0.1 and np.mean(np.abs(z) > 4) < 0.002
    for name, value in (("roughness", 0.35), ("metallic", 0.3)):
        assert abs(float(getattr(result.params, name)) - value) <= 4 * result.stderr[name]


def test_a_metal_colour_that_fits_two_ways_is_reported_not_guessed():
    """Metallic 0.9: (1 - F) c_diff peaks inside [0, 1], so where only one light's diffuse
    shading reaches a pixel two base colours fit it exactly; such values get an infinite
    error and a warning, the rest and the globals are exact."""
    sc = scene()
    albedo, clean = images(sc, truth(0.9))
    result = pf.fit_textured(sc, clean, lights=LIGHTS, known=KNOWN, model="ggx")
    assert result.converged
    np.testing.assert_allclose(GGX().to_vector(result.params)[3:],
                               GGX().to_vector(truth(0.9))[3:], rtol=1e-9)
    seen = np.isfinite(result.albedo_stderr)
    np.testing.assert_allclose(result.albedo[seen], albedo[seen], atol=1e-9)
    mask = np.asarray(sc.gbuffer.mask)
    ambiguous = int((~seen & mask[..., None]).sum())
    assert 0 < ambiguous < mask.sum() * 3 // 2
    assert any(f"{ambiguous} of " in w and "second base_color" in w for w in result.warnings)
    # Where it is ambiguous the colour found can differ from the truth, and still renders
    # every image exactly: the data cannot tell the two apart.
    assert np.abs(result.albedo - albedo)[~seen & mask[..., None]].max() > 1e-3
    for on, image in zip(LIGHTS, clean):
        rendered = pf.render(result.params, sc, lights=on, albedo=result.albedo)
        np.testing.assert_allclose(np.asarray(rendered)[mask], image[mask], atol=1e-12)


def test_the_colour_is_the_global_minimum_of_each_pixels_quartic():
    """Against a fine grid of colours (an independent search): random coefficients, some
    with two local minima; and the rival is the gap to the other local minimum."""
    import jax.numpy as jnp

    rng = np.random.default_rng(3)
    a = rng.uniform(0, 0.5, (4, 100, 3))
    t = rng.uniform(-0.3, 1, (4, 100, 3))
    q = rng.uniform(-1, 0.3, (4, 100, 3))
    observed = a + rng.uniform(0, 1, (1, 100, 3)) * t + rng.uniform(0, 1, (1, 100, 3))**2 * q
    observed = observed + rng.normal(0, 0.02, observed.shape)
    weight = np.ones((4, 100, 1))
    colour, rival = _texture_model.best_colour(get_model("ggx"), *map(jnp.asarray, (
        a, t, q, observed, weight)))
    grid = np.linspace(0, 1, 20001)[:, None, None, None]
    f = np.sum((a + grid * t + grid**2 * q - observed) ** 2, axis=1)  # grid, pixels, 3
    found = np.sum((a + colour * t + colour**2 * q - observed) ** 2, axis=0)
    assert np.all(found <= f.min(axis=0) + 1e-12)
    np.testing.assert_allclose(colour, grid[np.argmin(f, axis=0), 0, 0, 0], atol=1e-4)
    padded = np.concatenate([f[:1] + 1, f, f[-1:] + 1])
    local = (f < padded[:-2]) & (f < padded[2:])
    two = local.sum(axis=0) == 2
    assert 10 < two.sum() < two.size  # both kinds are tried
    second = np.sort(np.where(local, f, np.inf), axis=0)[1] - f.min(axis=0)
    np.testing.assert_allclose(np.asarray(rival)[two], second[two], rtol=1e-3, atol=1e-9)
    assert np.all(np.isinf(np.asarray(rival)[local.sum(axis=0) == 1]))


def test_normal_equations_are_kaufmans_of_the_eliminated_problem():
    """Against the dense Jacobian of the rendered images (an independent path), with the
    colours at their optimum for phi: B^T r = 0 (B over the colours inside their range),
    J^T r is the eliminated problem's
    gradient and J^T J is Kaufman's, J^T (I - B B^+) J, with J = dr/dphi and B = dr/db."""
    import jax
    import jax.numpy as jnp

    sc = scene(size=8)
    _, noisy = images(sc, truth(0.3), noise=0.01, seed=1)
    spec, data, _, _, _ = _texture._problem(sc, noisy, LIGHTS, KNOWN, None, "ggx")
    fixed = _texture_model.textured(spec, data)
    phi = GGX().to_vector(truth(0.3)) * (1 + 0.05 * jnp.sin(jnp.arange(20.0)))
    jtj, jtr, ssr = _texture_model.TexturedNormalEquations(spec)(phi, fixed)
    found = _texture_model.at(spec, phi, fixed)[2]
    index = np.flatnonzero(np.asarray(sc.gbuffer.mask).reshape(-1))
    observed = np.stack([im.reshape(-1, 3)[index] for im in noisy])

    def residual(phi, values):
        image = jnp.zeros((64, 3)).at[index].set(values).reshape(8, 8, 3)
        return jnp.stack([pf.render(GGX().from_vector(phi, 3), sc, lights=on, albedo=image)
                          .reshape(-1, 3)[index] for on in LIGHTS]) - observed

    values = jnp.asarray(found[: index.size])
    # Colours at a bound of [0, 1] stay there under small changes: only those inside are
    # projected out (both kinds occur here).
    inside = np.asarray((values > 0) & (values < 1)).reshape(-1)
    assert 0 < inside.sum() < inside.size
    r = residual(phi, values).reshape(-1)
    jac = jax.jacfwd(residual)(phi, values).reshape(r.size, -1)
    b = jax.jacfwd(residual, argnums=1)(phi, values).reshape(r.size, -1)[:, inside]
    np.testing.assert_allclose(b.T @ r, 0, atol=1e-12)
    projected = jac - b @ (np.linalg.pinv(b) @ jac)
    other = np.flatnonzero(np.asarray(fixed.free))
    np.testing.assert_allclose(float(ssr), float(r @ r), rtol=1e-12)
    np.testing.assert_allclose(jtr[other], (jac.T @ r)[other], rtol=1e-9, atol=1e-13)
    np.testing.assert_allclose(jtj[np.ix_(other, other)],
                               (projected.T @ projected)[np.ix_(other, other)],
                               rtol=1e-9, atol=1e-12)


def test_the_report_holds_one_block_of_the_shadings_jacobian(monkeypatch):
    """`_texture_model.at` (the colours, their derivatives and the rival minima, for the
    report) block by block: the values of every pixel at once, and XLA temporaries that
    shrink with the block (every pixel's Jacobian of the shading at once made them 3x its
    size here)."""
    import equinox as eqx

    from phongfit import _data

    sc = scene(size=32)
    _, noisy = images(sc, truth(0.3), noise=0.01, seed=2)
    spec, data, _, _, _ = _texture._problem(sc, noisy, LIGHTS, KNOWN, None, "ggx")
    fixed = _texture_model.textured(spec, data)
    phi = GGX().to_vector(truth(0.3))
    pixels = fixed.observed.shape[1]

    def traced():  # traced anew under the CHUNK of the moment
        jitted = eqx.filter_jit(lambda p, d: _texture_model.at.__wrapped__(spec, p, d))
        compiled = jitted.lower(phi, fixed).compile()
        temp = getattr(compiled, "compiled", compiled).memory_analysis().temp_size_in_bytes
        return jitted(phi, fixed), temp

    assert _data.block_count(pixels) == 1
    whole, whole_temp = traced()
    monkeypatch.setattr(_data, "CHUNK", 128)
    assert _data.block_count(pixels) >= 4
    blocked, blocked_temp = traced()
    assert blocked_temp < whole_temp / 2, (blocked_temp, whole_temp)
    for a, b in zip(whole, blocked):
        np.testing.assert_allclose(np.asarray(b), np.asarray(a), rtol=1e-12, atol=1e-14)
    assert np.asarray(whole[4]).shape == (pixels, 3, phi.size)


@pytest.mark.slow  # a cross-check: the Kaufman test above checks the general path itself
def test_the_general_path_agrees_with_the_phong_closed_form():
    """The same textured Phong problem by both paths: the same optimum."""
    from test_texture import GLOBAL
    from test_texture import KNOWN as PHONG_KNOWN

    from phongfit._solve import make_solver
    from phongfit.fitting._observe import lights_per_image, model_data

    sc = scene()
    albedo = checkerboard(sc.gbuffer.shape)
    mask = np.asarray(sc.gbuffer.mask)[..., None]
    rng = np.random.default_rng(5)
    noisy = [np.asarray(pf.render(GLOBAL, sc, lights=on, albedo=albedo))
             + mask * rng.normal(0, 0.005, mask.shape[:2] + (3,)) for on in LIGHTS]
    closed = pf.fit_textured(sc, noisy, lights=LIGHTS, known=PHONG_KNOWN)
    spec = get_model("phong")
    values, free = spec.parse_known(PHONG_KNOWN, 3)
    data, start_data, _, _ = model_data(spec, sc, noisy, lights_per_image(LIGHTS, 4, 3),
                                        values, free, None, 1.0)
    solver = make_solver("lm", 1e-10, 1e-12)
    solved, fixed = _texture_model.solve(spec, data, start_data, solver, solver, 100)
    general = np.asarray(solved.phi)
    where = np.flatnonzero(np.asarray(fixed.free))
    np.testing.assert_allclose(general[where], np.asarray(spec.to_vector(closed.params))[where],
                               rtol=1e-7)
    colour = np.asarray(_texture_model.at(spec, solved.phi, fixed)[2])
    seen = np.isfinite(closed.albedo_stderr)
    np.testing.assert_allclose(_texture._image(colour, sc)[seen], closed.albedo[seen],
                               atol=1e-7)


def test_cli_ggx_texture_and_the_commands_that_read_its_map(tmp_path):
    """fit --texture writes the map; render and evaluate --params RESULT use it (with the
    mean base colour alone, the clean images would not be predicted)."""
    from phongfit._cli import main

    sc = scene()
    albedo, clean = images(sc, truth(0.3))
    data = pf.save_dataset(tmp_path / "d", sc, clean, lights=LIGHTS,
                           files=[f"i{k}.exr" for k in range(len(LIGHTS))], known=KNOWN)
    out = tmp_path / "r.json"
    assert main(["fit", str(data), "--model", "ggx", "--texture", "--quiet", "--out",
                 str(out)]) == 0
    doc = json.loads(out.read_text())
    assert doc["params"]["model"] == "ggx"
    seen = pf.read_image(tmp_path / doc["texture"]["albedo_stderr"]) >= 0
    fitted = pf.read_image(tmp_path / doc["texture"]["albedo"])
    np.testing.assert_allclose(fitted[seen], albedo[seen], atol=1e-6)  # EXR stores float32
    metrics = tmp_path / "m.json"
    assert main(["evaluate", str(data), "--params", str(out), "--out", str(metrics),
                 "--quiet"]) == 0
    assert json.loads(metrics.read_text())["overall"]["relative_rmse"] < 1e-5
    assert main(["render", str(data), "--params", str(out), "--out", str(tmp_path / "r"),
                 "--quiet"]) == 0
    np.testing.assert_allclose(pf.read_image(tmp_path / "r" / "i1.exr"), clean[1], atol=1e-5)

    (tmp_path / doc["texture"]["albedo"]).unlink()
    assert main(["evaluate", str(data), "--params", str(out), "--quiet"]) == 2


@pytest.mark.parametrize("known", [{"base_color": 0.5, **KNOWN}, {**KNOWN, "IL_scale": "free"}])
def test_what_a_ggx_texture_cannot_take_is_refused(known):
    sc = scene(size=8)
    _, clean = images(sc, truth(0.3))
    with pytest.raises(pf.InputError, match="base_color is the texture|absolute light"):
        pf.fit_textured(sc, clean, lights=LIGHTS, known=known, model="ggx")
