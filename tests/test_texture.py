"""Textured diffuse: a per-pixel albedo recovered with the global parameters."""

import numpy as np
import pytest
from helpers import scene

import phongfit as pf

LIGHTS = [[0], [1], [2], [0, 1, 2]]
KNOWN = {"Ia": 0.3, "IL": [0.7, None, None]}
GLOBAL = pf.PhongParams([0.2, 0.15, 0.1], 0.5, [0.4, 0.4, 0.45], 35.0, 0.3,
                        [0.7, [0.4, 0.5, 0.6], [0.5, 0.45, 0.4]])


def checkerboard(shape):
    rows, cols = np.mgrid[0 : shape[0], 0 : shape[1]]
    check = ((rows // 4 + cols // 4) % 2).astype(float)
    return np.stack([0.2 + 0.5 * check, 0.6 - 0.3 * check, 0.3 + 0.2 * check], -1)


def test_checkerboard_albedo_and_globals_are_recovered():
    sc = scene()
    albedo = checkerboard(sc.gbuffer.shape)
    clean = [np.asarray(pf.render(GLOBAL, sc, lights=on, albedo=albedo)) for on in LIGHTS]
    exact = pf.fit_textured(sc, clean, lights=LIGHTS, known=KNOWN)
    seen = np.isfinite(exact.albedo_stderr).all(-1) & np.asarray(sc.gbuffer.mask)
    assert exact.converged and seen.sum() > 0.8 * np.asarray(sc.gbuffer.mask).sum()
    np.testing.assert_allclose(exact.albedo[seen], albedo[seen], atol=1e-8)
    for name in ("h", "rs.r", "ra.g", "IL[2].b"):
        assert 0 < exact.stderr_of(name) < np.inf
    assert np.isnan(exact.stderr_of("rd.g"))  # the albedo map has its own
    np.testing.assert_allclose(float(exact.params.h), 35.0, rtol=1e-8)

    mask = np.asarray(sc.gbuffer.mask)[..., None]
    rng = np.random.default_rng(0)
    noisy = [im + mask * rng.normal(0, 0.005, im.shape) for im in clean]
    result = pf.fit_textured(sc, noisy, lights=LIGHTS, known=KNOWN)
    z = (result.albedo - albedo)[seen] / result.albedo_stderr[seen]
    assert abs(np.std(z) - 1) < 0.15 and np.mean(np.abs(z) > 4) < 0.001
    assert abs(float(result.params.h) - 35.0) <= 4 * result.stderr["h"]


def test_normal_equations_are_kaufmans_of_the_eliminated_problem():
    """J^T r, J^T J and |r|^2 against the dense Jacobian of the rendered images (an
    independent path): r(phi, A) = render(phi, albedo A) - observed. At A*(phi), B^T r = 0,
    J^T r is the gradient of the eliminated problem, and Kaufman's J^T J is
    J^T (I - B B^+) J, with J = dr/dphi and B = dr/dA."""
    import jax
    import jax.numpy as jnp

    from phongfit._params import from_vector, to_vector
    from phongfit.fitting import _texture

    sc = scene(size=8)
    albedo = checkerboard(sc.gbuffer.shape)
    rng = np.random.default_rng(1)
    images = [np.asarray(pf.render(GLOBAL, sc, lights=on, albedo=albedo))
              + rng.normal(0, 0.01, (*sc.gbuffer.shape, 3)) for on in LIGHTS]
    _, data, _, _, _ = _texture._problem(sc, images, LIGHTS, KNOWN, None)
    textured = _texture._textured_data(data)
    phi = jnp.asarray(to_vector(GLOBAL)) * (1 + 0.05 * jnp.sin(jnp.arange(22.0)))
    jtj, jtr, ssr = _texture.textured_normal_equations(phi, textured)
    found = _texture._terms(phi, textured).albedo

    index = np.asarray(data.geometry.index)[np.asarray(data.geometry.valid)]
    observed = np.stack([im.reshape(-1, 3)[index] for im in images])

    def residual(phi, values):
        image = jnp.zeros((sc.gbuffer.shape[0] * sc.gbuffer.shape[1], 3)).at[index].set(values)
        image = image.reshape(*sc.gbuffer.shape, 3)
        return jnp.stack([pf.render(from_vector(phi), sc, lights=on, albedo=image)
                          .reshape(-1, 3)[index] for on in LIGHTS]) - observed

    values = jnp.asarray(found.T[: index.size])
    r = residual(phi, values).reshape(-1)
    jac = jax.jacfwd(residual)(phi, values).reshape(r.size, -1)
    b = jax.jacfwd(residual, argnums=1)(phi, values).reshape(r.size, -1)
    np.testing.assert_allclose(b.T @ r, 0, atol=1e-13)
    projected = jac - b @ (np.linalg.pinv(b) @ jac)
    other = np.r_[0:3, 6:22]
    np.testing.assert_allclose(float(ssr), float(r @ r), rtol=1e-12)
    np.testing.assert_allclose(jtr[other], (jac.T @ r)[other], rtol=1e-10, atol=1e-13)
    np.testing.assert_allclose(jtj[np.ix_(other, other)],
                               (projected.T @ projected)[np.ix_(other, other)],
                               rtol=1e-10, atol=1e-12)


def test_with_nothing_known_the_gauges_fix_the_scales():
    sc = scene()
    albedo = checkerboard(sc.gbuffer.shape)
    clean = [np.asarray(pf.render(GLOBAL, sc, lights=on, albedo=albedo)) for on in LIGHTS]
    result = pf.fit_textured(sc, clean, lights=LIGHTS)
    assert result.ok and len(result.identifiability.gauges) == 6
    assert result.stderr_of("Ia.r") == 0 and result.stderr_of("IL[0].g") == 0  # gauge-fixed
    il0 = np.asarray(GLOBAL.IL[0])
    np.testing.assert_allclose(result.params.IL[0], 1.0)
    np.testing.assert_allclose(result.params.ra, GLOBAL.Ia * GLOBAL.ra, rtol=1e-8)
    np.testing.assert_allclose(result.params.rs, GLOBAL.rs * il0, rtol=1e-8)
    np.testing.assert_allclose(result.params.IL[2], GLOBAL.IL[2] / il0, rtol=1e-8)
    seen = np.isfinite(result.albedo_stderr).all(-1)
    np.testing.assert_allclose(result.albedo[seen], (albedo * il0)[seen], rtol=1e-8)

    free = pf.fit_textured(sc, clean, lights=LIGHTS, gauge=False)
    assert not free.ok and "Ia.r" in free.identifiability.undetermined
    assert not np.isfinite(free.stderr_of("Ia.r")) and not np.isfinite(free.albedo_stderr).any()
    assert any("make one of them known" in w for w in free.warnings)


def test_a_single_image_is_refused():
    sc = scene()
    with pytest.raises(pf.InputError, match="two or more images"):
        pf.fit_textured(sc, [np.zeros((*sc.gbuffer.shape, 3))], known=KNOWN)


def test_cli_texture_writes_the_albedo_map(tmp_path):
    import json

    from phongfit._cli import main

    sc = scene()
    albedo = checkerboard(sc.gbuffer.shape)
    images = [np.asarray(pf.render(GLOBAL, sc, lights=on, albedo=albedo)) for on in LIGHTS]
    data = pf.save_dataset(tmp_path / "d", sc, images, lights=LIGHTS,
                           files=[f"i{k}.exr" for k in range(len(LIGHTS))],
                           known={"Ia": [0.3] * 3, "IL": [[0.7] * 3, None, None]})
    out = tmp_path / "r.json"
    assert main(["fit", str(data), "--texture", "--quiet", "--out", str(out)]) == 0
    doc = json.loads(out.read_text())
    fitted = pf.read_image(tmp_path / doc["texture"]["albedo"])
    mask = np.asarray(sc.gbuffer.mask)
    lit = mask & (pf.read_image(tmp_path / doc["texture"]["albedo_stderr"])[..., 0] >= 0)
    np.testing.assert_allclose(fitted[lit], albedo[lit], atol=1e-6)  # EXR stores float32
    assert main(["fit", str(data), "--texture", "--quiet", "--out", str(out)]) == 0


def test_blinn_phong_texture_is_recovered_and_strauss_texture_is_refused(tmp_path, capsys):
    from phongfit._cli import main

    sc = scene()
    albedo = checkerboard(sc.gbuffer.shape)
    clean = [np.asarray(pf.render(GLOBAL, sc, lights=on, albedo=albedo, model="blinn-phong"))
             for on in LIGHTS]
    result = pf.fit_textured(sc, clean, lights=LIGHTS, known=KNOWN, model="blinn-phong")
    assert result.ok and result.to_dict()["params"]["model"] == "blinn-phong"
    np.testing.assert_allclose(float(result.params.h), 35.0, rtol=1e-8)
    seen = np.isfinite(result.albedo_stderr).all(-1)
    np.testing.assert_allclose(result.albedo[seen], albedo[seen], atol=1e-8)

    data = pf.save_dataset(tmp_path / "d", sc, clean, lights=LIGHTS,
                           files=[f"i{k}.npy" for k in range(len(LIGHTS))])
    assert main(["fit", str(data), "--texture", "--model", "strauss", "--quiet"]) == 2
    assert "--texture needs a model with a colour that can be a per-pixel map" in \
        capsys.readouterr().err


def test_a_textured_fit_predicts_held_out_images_with_its_albedo_map(tmp_path):
    """`fit(texture=True, holdout=K)`: the held-out images are rendered with the fitted
    albedo map (with its mean rd alone the checkerboard would leave percent errors)."""
    sc = scene()
    albedo = checkerboard(sc.gbuffer.shape)
    lights = [*LIGHTS, [0, 1], [1, 2]]
    clean = [np.asarray(pf.render(GLOBAL, sc, lights=on, albedo=albedo)) for on in lights]
    path = pf.save_dataset(tmp_path / "d", sc, clean, lights=lights,
                           files=[f"i{k}.npy" for k in range(len(lights))],
                           known={"Ia": [0.3] * 3, "IL": [[0.7] * 3, None, None]})
    result = pf.fit(pf.load_dataset(path), texture=True, holdout=3)
    assert result.holdout["images"] == ["i2.npy", "i5.npy"]
    assert result.holdout["relative_rmse"] < 1e-7
    mean_only = pf.evaluate(pf.load_dataset(path), result.params)
    assert mean_only.overall["relative_rmse"] > 1e-2
