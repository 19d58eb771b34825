"""Fits of many images: no batched LAPACK call that can deadlock XLA's CPU pool, and a
128-image fit that ends (run in a subprocess under a timeout, so a hang fails the test
instead of stalling the suite)."""

import os
import subprocess
import sys
import textwrap

import jax
import numpy as np

import phongfit as pf
from phongfit import _linalg


def test_eigh_helper_matches_numpy():
    rng = np.random.default_rng(0)
    a = rng.normal(size=(2, 3, 5, 5))
    a = a + np.swapaxes(a, -1, -2)
    values, vectors = _linalg.eigh(a)
    nested_values, _ = jax.vmap(jax.vmap(_linalg.eigh))(a)
    np.testing.assert_allclose(values, np.linalg.eigh(a)[0], rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(nested_values, values, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(vectors @ (values[..., None] * np.swapaxes(vectors, -1, -2)),
                               a, atol=1e-10)


def test_no_fit_binds_a_batched_decomposition(float32_fits):
    """The helpers, alone and under nested vmap, and then every fit path (every model, and
    the textured fit), traced in a fresh process (`conftest.float32_fits`: nothing comes
    from a cache of traced functions, which would leave the recorder nothing to see): every
    eigen-decomposition, Cholesky factorisation and triangular solve is of one matrix."""
    for binds in (float32_fits["helper"], float32_fits["fits"]):
        names = {name for name, _ in binds}
        assert names == {"eigh", "cholesky", "triangular_solve"}, (
            f"the recorder saw only {names}: it is not hooked in")
        assert all(len(shape) == 2 for _, shape in binds), f"batched bind: {binds}"


_MANY_IMAGES = textwrap.dedent("""
    import jax
    jax.config.update("jax_enable_x64", True)
    import data_synth as ds, phongfit as pf
    n = 128
    sc = ds.make_scene("sphere", size=16, num_lights=n, light_kind="directional", seed=1)
    truth = ds.make_params(ds.MATERIALS["satin"], n)
    lights = [[k] for k in range(n)]
    images = ds.render_images(sc, truth, lights, ds.Sensor(clip=False))
    result = pf.fit(sc.phongfit_scene(), images, lights=lights,
                    known={"Ia": truth.Ia.tolist()})
    print("rmse", result.rmse, "converged", result.converged)
""")


def test_a_128_image_fit_ends():
    """Before `phongfit._linalg`, this fit hung on a 2-core machine: two batched `eigh`s of
    the start's golden-section pair ran at once and wedged XLA's intra-op pool."""
    env = {**os.environ, "JAX_PLATFORMS": "cpu"}
    done = subprocess.run([sys.executable, "-c", _MANY_IMAGES], capture_output=True,
                          text=True, timeout=300, env=env)
    assert done.returncode == 0, done.stderr[-2000:]
    words = done.stdout.split()
    assert words[0] == "rmse" and float(words[1]) < 1e-8 and words[3] == "True", done.stdout


def test_a_64_image_fit_equals_the_one_from_before_the_light_slots():
    """The same noisy 64-image problem fitted by the code before per-image light slots
    (commit 3470db9, the whole-scene Gram matrices; its result is in tests/data) and now: the
    same parameters to 1e-10 relative in float64."""
    import json
    from pathlib import Path

    import data_synth as ds

    before = json.loads((Path(__file__).parent / "data" / "sixty_four_images_before.json")
                        .read_text())
    n = 64
    sc = ds.make_scene("sphere", size=16, num_lights=n, light_kind="directional", seed=1)
    truth = ds.make_params(ds.MATERIALS["satin"], n)
    lights = [[k] for k in range(n)]
    images = ds.render_images(sc, truth, lights, ds.Sensor(read_noise=0.002, clip=False),
                              seed=7)
    known = {"Ia": np.asarray(truth.Ia).tolist(),
             "IL": [np.asarray(truth.IL[0]).tolist()] + [None] * (n - 1)}
    result = pf.fit(sc.phongfit_scene(), images, lights=lights, known=known)
    assert result.converged and before["converged"]
    now = np.asarray(pf.get_model("phong").to_vector(result.params))
    np.testing.assert_allclose(now, before["params"], rtol=1e-10)


_COMPILE_COUNTS = textwrap.dedent("""
    import jax
    jax.config.update("jax_enable_x64", True)
    import numpy as np
    import data_synth as ds, phongfit as pf
    counts = []
    for n in (4, 8, 64):
        sc = ds.make_scene("sphere", size=20, num_lights=n, light_kind="directional", seed=1)
        truth = ds.make_params(ds.MATERIALS["satin"], n)
        lights = [[k] for k in range(n)]
        images = ds.render_images(sc, truth, lights, ds.Sensor(clip=False))
        known = {"Ia": np.asarray(truth.Ia).tolist(),
                 "IL": [np.asarray(truth.IL[0]).tolist()] + [None] * (n - 1)}
        events = []
        listener = lambda event, *a, **k: events.append(event)
        jax.monitoring.register_event_duration_secs_listener(listener)
        pf.fit(sc.phongfit_scene(), images, lights=lights, known=known)
        jax.monitoring.unregister_event_duration_listener(listener)
        counts.append(sum("backend_compile" in e for e in events))
    print(*counts)
""")


def test_compiles_do_not_grow_from_8_to_64_images():
    """No traced loop over images or lights: a fit of 64 images compiles as many programs as
    one of 8, in a fresh process (after a fit of 4, which compiles what does not depend on
    the shapes; other tests' compiled programs would blur the count in this one)."""
    env = {**os.environ, "PHONGFIT_CACHE": ""}
    proc = subprocess.run([sys.executable, "-c", _COMPILE_COUNTS], capture_output=True,
                          text=True, timeout=300, env=env)
    assert proc.returncode == 0, proc.stderr[-2000:]
    counts = [int(c) for c in proc.stdout.split()]
    assert counts[1] > 0 and counts[2] == counts[1], counts


def test_the_start_subsample_holds_at_most_eight_images_of_pixels():
    """One image keeps up to START_PIXELS rows (its brightest highlights among them); 96 images
    keep a twelfth as many, still with the brightest; few pixels are kept whole."""
    from phongfit.fitting._observe import (
        START_PIXELS,
        START_VALUES,
        highlight_score,
        start_rows,
    )

    rng = np.random.default_rng(0)
    pixels = 50_000
    used = np.ones(pixels, bool)
    score = rng.uniform(-1, 0, (pixels, 2))
    weight = np.ones((pixels, 2))
    brightest = np.argsort(-score.max(axis=1))[:100]
    for images, expected in ((1, START_PIXELS), (8, START_PIXELS),
                             (96, START_VALUES // 96)):
        take, valid = start_rows(used, np.asarray(highlight_score(weight, score)), images)
        kept = take[valid]
        assert 0.95 * expected <= kept.size <= expected, (images, kept.size, expected)
        assert set(brightest) <= set(kept.tolist()), images
    assert start_rows(np.ones(600, bool), None, 96) is None


def test_the_refine_limit_bounds_the_work_of_a_start_on_many_images():
    """A small subsample gets 4x max_steps (as many as a rough near-metal can need); a large
    one at most REFINE_WORK pixel-image-steps, never under REFINE_STEPS."""
    from types import SimpleNamespace

    from phongfit.fitting._starts import REFINE_STEPS, REFINE_WORK, refine_steps

    def limit(images, pixels, max_steps=1024):
        return refine_steps(SimpleNamespace(observed=np.zeros((images, pixels, 3))),
                            max_steps)

    assert limit(1, 800) == 4 * 1024 and limit(1, 800, max_steps=10) == 40
    assert limit(4, 8192) == REFINE_WORK // (4 * 8192) < 4 * 1024
    assert limit(96, 768) == REFINE_STEPS
