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
        assert name in exact.stderr
    np.testing.assert_allclose(float(exact.params.h), 35.0, rtol=1e-8)

    mask = np.asarray(sc.gbuffer.mask)[..., None]
    rng = np.random.default_rng(0)
    noisy = [im + mask * rng.normal(0, 0.005, im.shape) for im in clean]
    result = pf.fit_textured(sc, noisy, lights=LIGHTS, known=KNOWN)
    z = (result.albedo - albedo)[seen] / result.albedo_stderr[seen]
    assert abs(np.std(z) - 1) < 0.15 and np.mean(np.abs(z) > 4) < 0.001
    assert abs(float(result.params.h) - 35.0) <= 4 * result.stderr["h"]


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
