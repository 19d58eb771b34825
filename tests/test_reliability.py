"""Robust fits, saturation, failures as results, interrupted runs, and property-based tests."""

import json
import os
import signal
import subprocess
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import known_for, scene, truth
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import data_synth as ds
import phongfit as pf
from phongfit._cli import main
from phongfit._params import from_vector, to_vector


def _errors(result, params):
    value, true = np.asarray(to_vector(result.params)), np.asarray(to_vector(params))
    return np.abs(value - true), np.sqrt(np.diag(result.covariance))


def test_robust_loss_resists_five_percent_gross_outliers():
    sc, params = scene(), truth()
    clean = np.asarray(pf.render(params, sc))
    mask = np.asarray(sc.gbuffer.mask)
    rng = np.random.default_rng(3)
    noisy = clean + mask[..., None] * rng.normal(0, 0.005, clean.shape)
    reference = pf.fit(sc, noisy, known=known_for(params))
    _, sigma = _errors(reference, params)
    fitted = sigma > 0
    outliers = (rng.random(mask.shape) < 0.05) & mask
    corrupted = noisy.copy()
    corrupted[outliers] += rng.uniform(0.2, 0.5, (outliers.sum(), 1))
    plain = pf.fit(sc, corrupted, known=known_for(params))
    assert np.any(_errors(plain, params)[0][fitted] > 4 * sigma[fitted])
    for loss in ("huber", "cauchy"):
        robust = pf.fit(sc, corrupted, known=known_for(params), loss=loss)
        assert robust.converged and any(loss in w for w in robust.warnings)
        assert np.all(_errors(robust, params)[0][fitted] <= 4 * sigma[fitted]), loss


def test_fully_clipped_highlight_is_flagged_not_silently_biased():
    sc = scene()
    params = truth(rs=[0.9, 0.9, 0.9], h=80.0)
    image = np.asarray(pf.render(params, sc))
    rng = np.random.default_rng(0)
    observed = np.clip(image * 1.6 + rng.normal(0, 0.003, image.shape), 0, 1)
    known = {"Ia": (1.6 * np.asarray(params.Ia)).tolist(),
             "IL": [(1.6 * np.asarray(params.IL[0])).tolist(), None, None]}
    result = pf.fit(sc, observed, known=known)
    # Flagged: the clipped pixels are left out, and the warnings say how many and why.
    assert result.pixels["saturated"] > 0
    assert any(f"{result.pixels['saturated']} saturated pixel(s)" in w
               for w in result.warnings), result.warnings
    # Not biased: from what is left, rs and h are within four standard errors of the truth.
    value = np.asarray(to_vector(result.params))
    err = np.sqrt(np.diag(result.covariance))
    for i, name in ((6, "rs.r"), (9, "h")):
        true = np.asarray(to_vector(params))[i]
        assert abs(value[i] - true) <= 4 * err[i], (name, value[i], true, err[i])


def test_non_convergence_is_a_result_not_an_error(tmp_path):
    sc, params = scene(), truth()
    result = pf.fit(sc, pf.render(params, sc), known=known_for(params), max_steps=1)
    assert not result.converged and not result.ok
    assert any("did not converge" in w for w in result.warnings)
    assert np.all(np.isfinite(np.asarray(to_vector(result.params))))


def test_cli_exit_code_1_when_undetermined(tmp_path):
    path = ds.write_dataset(tmp_path / "d", "sphere", size=24, seed=1, known=())
    out = tmp_path / "r.json"
    assert main(["fit", str(path), "--out", str(out), "--quiet", "--no-gauge"]) == 1
    doc = json.loads(out.read_text())
    assert doc["identifiability"]["determined"] is False and doc["converged"] is True


def test_interrupted_fit_leaves_no_partial_result(tmp_path):
    path = ds.write_dataset(tmp_path / "d", "sphere", size=48, seed=1)
    out = tmp_path / "result.json"
    for sig in (signal.SIGINT, signal.SIGTERM):
        proc = subprocess.Popen([sys.executable, "-m", "phongfit", "fit", str(path), "--out",
                                 str(out)], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                text=True)
        announced = proc.stderr.readline()  # the fit has started once this is printed
        assert announced.startswith("fitting"), announced
        time.sleep(0.5)
        proc.send_signal(sig)
        _, err = proc.communicate(timeout=120)
        assert "Traceback" not in err
        if out.exists():  # finished before the signal: then the file is complete
            json.loads(out.read_text())
            out.unlink()
        else:
            assert proc.returncode != 0
        leftovers = [p.name for p in tmp_path.iterdir() if p.name.startswith(".")]
        assert not leftovers, leftovers
    assert sorted(p.name for p in path.iterdir()) == ["gbuffer.npz", "image_000.png",
                                                     "scene.json", "truth.json"]


BLOCKED_IN_XLA = """
import signal, sys
import jax
from phongfit._cli._common import Interrupts as _Interrupts
from phongfit._cli._common import interruptible as _interruptible

for sig in (signal.SIGINT, signal.SIGTERM):
    signal.signal(sig, _Interrupts.handle)
inner = lambda j, v: jax.lax.fori_loop(0, 10**9, lambda i, w: w * 0.5 + 1.0, v)
spin = jax.jit(lambda x: jax.lax.fori_loop(0, 1000, inner, x))
spin.lower(1.0).compile()

def run(_):
    print("inside XLA", flush=True)
    return int(spin(1.0))  # an hour of native code, no Python in between

sys.exit(_interruptible(run, None))
"""


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_a_signal_ends_the_run_within_a_second_while_xla_runs(sig):
    """The CLI runs each command through `_interruptible`; here the command waits inside a
    long XLA computation (as a fit does), where a handler on the main thread never ran."""
    proc = subprocess.Popen([sys.executable, "-c", BLOCKED_IN_XLA], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    assert proc.stdout.readline().strip() == "inside XLA"
    time.sleep(1.0)
    assert proc.poll() is None
    sent = time.perf_counter()
    proc.send_signal(sig)
    try:
        _, err = proc.communicate(timeout=10)
    finally:
        proc.kill()
    assert time.perf_counter() - sent < 1.0
    assert proc.returncode == 130 and "interrupted; no result was written" in err, err


FLOAT32_SCRIPT = """
import numpy as np, data_synth as ds, phongfit as pf
sc = ds.make_scene("sphere", size=48, num_lights=2, seed=5).phongfit_scene()
for h in (200.0, 1000.0):
    p = pf.PhongParams([0.1] * 3, [0.5] * 3, [0.6] * 3, h, [0.3] * 3, [[0.8] * 3, [0.5] * 3])
    image = pf.render(p, sc)
    assert str(image.dtype) == "float32"
    lit = int((np.asarray(pf.shading_geometry(sc).specular(h)) > 0.01).sum())
    r = pf.fit(sc, image, known={"Ia": 0.3, "IL": [0.8, None]})
    v = np.asarray(pf._params.to_vector(r.params))
    assert np.all(np.isfinite(v)) and r.converged, (h, r.result)
    print(h, lit, float(r.params.h), r.rmse)
"""


def test_float32_fits_stay_finite_for_sharp_highlights_on_few_pixels():
    env = {**os.environ, "JAX_ENABLE_X64": "0"}
    proc = subprocess.run([sys.executable, "-c", FLOAT32_SCRIPT], capture_output=True,
                          text=True, timeout=300, env=env)
    assert proc.returncode == 0, proc.stderr[-2000:]
    lines = [line.split() for line in proc.stdout.strip().splitlines()]
    assert int(lines[-1][1]) < 40  # the h = 1000 highlight covers a handful of pixels
    for h, _, fitted, _ in lines:
        assert abs(float(fitted) / float(h) - 1) < 1e-3


PROPERTY_SCENE = None


def _property_scene(normals, lights_dirs, eye):
    gbuffer = pf.GBuffer(np.zeros((2, 2, 3)), normals.reshape(2, 2, 3), np.ones((2, 2), bool))
    lights = [pf.DirectionalLight(lights_dirs[0]), pf.PointLight(lights_dirs[1] * 3)]
    return pf.Scene(pf.EyeCamera(eye), lights, gbuffer)


unit = st.lists(st.floats(-1, 1), min_size=3, max_size=3).filter(
    lambda v: np.linalg.norm(v) > 0.1).map(lambda v: np.asarray(v) / np.linalg.norm(v))


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(normals=st.lists(unit, min_size=4, max_size=4), lights=st.lists(unit, min_size=2,
       max_size=2), eye=unit, coefficients=st.lists(st.floats(0, 1), min_size=9, max_size=9),
       h=st.floats(1, 1000), intensities=st.lists(st.floats(0, 2), min_size=9, max_size=9))
def test_random_valid_scenes_give_finite_images_and_gradients(normals, lights, eye,
                                                              coefficients, h, intensities):
    sc = _property_scene(np.stack(normals), lights, eye * 4)
    c, i = np.asarray(coefficients), np.asarray(intensities)
    params = pf.PhongParams(c[:3], c[3:6], c[6:9], h, i[:3], i[3:].reshape(2, 3))
    image = pf.render(params, sc)
    assert np.all(np.isfinite(np.asarray(image)))
    grad = jax.grad(lambda v: jnp.sum(pf.render(from_vector(v), sc)))(to_vector(params))
    assert np.all(np.isfinite(np.asarray(grad)))


@pytest.fixture(scope="module")
def good_dataset(tmp_path_factory):
    return ds.write_dataset(tmp_path_factory.mktemp("p") / "d", "sphere", size=24, seed=2)


CORRUPTIONS = ["truncate", "json", "shape", "nan", "bytes"]


@settings(max_examples=25, deadline=None,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
@given(kind=st.sampled_from(CORRUPTIONS), fraction=st.floats(0, 0.95), seed=st.integers(0, 999))
def test_randomly_corrupted_datasets_exit_2_with_a_message(good_dataset, tmp_path, capsys,
                                                           kind, fraction, seed):
    import shutil

    rng = np.random.default_rng(seed)
    bad = tmp_path / f"bad{seed}{kind}"
    shutil.rmtree(bad, ignore_errors=True)
    shutil.copytree(good_dataset, bad)
    target = bad / str(rng.choice(["scene.json", "gbuffer.npz", "image_000.png"]))
    data = target.read_bytes()
    if kind == "truncate":
        target.write_bytes(data[: int(len(data) * fraction)])
    elif kind == "bytes":
        garbled = bytearray(data)
        for i in rng.integers(0, len(data), 1 + int(20 * fraction)):
            garbled[i] = int(rng.integers(256))
        target.write_bytes(bytes(garbled))
    elif kind == "json":
        doc = json.loads((bad / "scene.json").read_text())
        key = str(rng.choice(list(doc)))
        doc[key] = [None, "x", -1, {}, 3.5][int(rng.integers(5))]
        (bad / "scene.json").write_text(json.dumps(doc))
    else:
        arrays = dict(np.load(bad / "gbuffer.npz"))
        if kind == "shape":
            arrays["position"] = arrays["position"][: max(1, int(24 * fraction))]
        else:
            rows, cols = np.nonzero(arrays["mask"])
            arrays["normal"][rows[0], cols[0], 0] = np.nan
        np.savez(bad / "gbuffer.npz", **arrays)
    start = time.perf_counter()
    code = main(["fit", str(bad), "--out", str(tmp_path / "r.json"), "--quiet"])
    err = capsys.readouterr().err
    assert time.perf_counter() - start < 60
    assert "Traceback" not in err
    if kind in ("truncate", "shape", "nan") and (kind != "truncate" or fraction < 0.9):
        assert code == 2, (kind, target.name, err)
    assert code in (0, 1, 2)
    if code == 2:
        assert err.startswith("phongfit: error:") and len(err) > 30


FLOAT32_MODELS_SCRIPT = """
import numpy as np
import data_synth as ds, phongfit as pf
sc = ds.make_scene("sphere", size=32, num_lights=3, seed=1).phongfit_scene()
truth = pf.StraussParams([0.9, 0.6, 0.2], 0.8, 0.95, 0.0, 0.2, [1.0, 0.6, 0.5])
r = pf.fit(sc, np.asarray(pf.render(truth, sc)), model="strauss",
         known={"Ia": 0.2, "IL": [1.0, None, None]})
assert str(r.params.c.dtype) == "float32" and r.ok
print(float(r.params.s), float(r.params.m))
lights = [[0], [1], [2], [0, 1, 2]]
rows, cols = np.mgrid[0:32, 0:32]
check = ((rows // 4 + cols // 4) % 2).astype(float)
albedo = np.stack([0.2 + 0.5 * check, 0.6 - 0.3 * check, 0.3 + 0.2 * check], -1)
g = pf.PhongParams([0.2, 0.15, 0.1], 0.5, [0.4, 0.4, 0.45], 35.0, 0.3,
                   [0.7, [0.4, 0.5, 0.6], [0.5, 0.45, 0.4]])
images = [np.asarray(pf.render(g, sc, lights=on, albedo=albedo)) for on in lights]
t = pf.fit_textured(sc, images, lights=lights, known={"Ia": 0.3, "IL": [0.7, None, None]})
seen = np.isfinite(t.albedo_stderr).all(-1)
assert t.ok and seen.sum() > 300
print(float(t.params.h), float(np.abs(t.albedo - albedo)[seen].max()))
"""


# Heavy; float32 of every model is in test_protocol, the textured fit in test_texture.
@pytest.mark.slow
def test_float32_strauss_and_textured_fits_recover_the_truth():
    env = {**os.environ, "JAX_ENABLE_X64": "0"}
    proc = subprocess.run([sys.executable, "-c", FLOAT32_MODELS_SCRIPT], capture_output=True,
                          text=True, timeout=300, env=env)
    assert proc.returncode == 0, proc.stderr[-2000:]
    (s, m), (h, albedo_error) = (map(float, line.split())
                                 for line in proc.stdout.strip().splitlines())
    assert abs(s - 0.8) < 1e-5 and abs(m - 0.95) < 1e-4
    assert abs(h / 35 - 1) < 1e-4 and albedo_error < 1e-5
