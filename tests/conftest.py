"""Suite-wide JAX settings: float64, strict dtype promotion, seeded randomness; and one
fresh float32 process that fits every model (`float32_fits`), shared by the tests that need
one."""

import os
import random
import subprocess
import sys
import tempfile
import textwrap
from pathlib import Path

import jax
import numpy as np
import pytest

jax.config.update("jax_enable_x64", True)
jax.config.update("jax_numpy_dtype_promotion", "strict")


@pytest.fixture(autouse=True)
def _seed():
    random.seed(0)
    np.random.seed(0)


@pytest.fixture(autouse=True, scope="module")
def _release_compiled():
    """After a test module, let go of the compiled programs once the process holds half the
    memory mappings the kernel allows. XLA on CPU maps memory for each program's code, and a
    process past the limit (vm.max_map_count, 65530 by default) fails inside LLVM ("Cannot
    allocate memory", then an abort or a segmentation fault): the whole suite in one process
    reached it (test_protocol alone makes about 13000). Only past half, so that the modules
    before reuse each other's programs."""
    yield
    if _mappings() > _MAP_LIMIT // 2:
        from phongfit.fitting import _stored

        _stored._loaded.clear()
        jax.clear_caches()


def _mappings() -> int:
    maps = Path("/proc/self/maps")
    return len(maps.read_text().splitlines()) if maps.exists() else 0


_LIMIT_FILE = Path("/proc/sys/vm/max_map_count")
_MAP_LIMIT = int(_LIMIT_FILE.read_text()) if _LIMIT_FILE.exists() else 65530


# Every model of the protocol fitted in float32 in a fresh process, with every bind of a
# LAPACK decomposition or triangular solve recorded: a fresh process, so that no cache of
# traced functions hides a bind from the recorder. Each fit path is compiled once here for
# the two tests that read it (test_protocol's float32 recovery, test_many_images' no batched
# decomposition).
_FLOAT32_FITS = textwrap.dedent("""
    import jax
    import numpy as np
    from helpers import MODEL_CASES, MODEL_LIGHTS, scene
    import phongfit as pf
    from phongfit import _linalg

    shapes = []
    def recording(primitive):
        bind = primitive.bind
        def recording_bind(operand, *rest, **params):
            shapes.append((primitive.name, tuple(operand.shape)))
            return bind(operand, *rest, **params)
        primitive.bind = recording_bind
    for name in ("eigh_p", "cholesky_p", "triangular_solve_p"):
        recording(getattr(jax._src.lax.linalg, name))
    a = np.random.default_rng(0).normal(size=(2, 3, 5, 5)).astype(np.float32)
    a = a @ np.swapaxes(a, -1, -2) + np.eye(5, dtype=np.float32)
    b = a[..., 0]
    for helper in (_linalg.eigh, _linalg.cholesky):
        helper(a)
        jax.vmap(jax.vmap(helper))(a)
    _linalg.lower_solve(a, b)
    jax.vmap(jax.vmap(_linalg.lower_solve))(a, b)
    jax.vmap(_linalg.lower_solve, in_axes=(None, 0))(a[0, 0], b[0])
    print("helper", sorted(set(shapes)))
    shapes.clear()
    sc = scene(size=20)
    lights = list(MODEL_LIGHTS)
    for name, params, known in MODEL_CASES:
        spec = pf.get_model(name)
        params = spec.from_dict(spec.to_dict(params))
        images = [np.asarray(pf.render(params, sc, model=name, lights=on)) for on in lights]
        r = pf.fit(sc, images, model=name, lights=lights, known=known)
        a, b = (np.asarray(spec.to_vector(p), float) for p in (r.params, params))
        error = np.max(np.abs(a - b) / np.maximum(np.abs(b), 1e-3))
        print("fit", name, str(r.params.IL.dtype), r.ok, error)
        if name == "phong":
            pf.fit_textured(sc, images, lights=lights, known=known)
    print("fits", sorted(set(shapes)))
""")


def _start_float32_fits():
    """`(process, stdout, stderr)`: `_FLOAT32_FITS` running, its output going to files (a
    pipe nobody reads yet could fill and stall it)."""
    env = {**os.environ, "JAX_ENABLE_X64": "0", "PYTHONPATH": str(Path(__file__).parent)}
    out, err = tempfile.TemporaryFile("w+"), tempfile.TemporaryFile("w+")
    return subprocess.Popen([sys.executable, "-c", _FLOAT32_FITS], stdout=out, stderr=err,
                            env=env), out, err


_BACKGROUND: dict[str, tuple] = {}


def pytest_collection_finish(session):
    """Start `_FLOAT32_FITS` as soon as a selected test needs it: it compiles every fit path
    on one core (about a minute) while the tests before it run on the other."""
    if any("float32_fits" in getattr(item, "fixturenames", ()) for item in session.items):
        _BACKGROUND["float32_fits"] = _start_float32_fits()


def pytest_sessionfinish(session, exitstatus):
    for process, _, _ in _BACKGROUND.values():
        process.kill()


@pytest.fixture(scope="session")
def float32_fits() -> dict:
    """`{"helper": (primitive, shape) of each bind, "fits": the same, "rows": [(model,
    dtype, ok, error)]}` from `_FLOAT32_FITS` (started in the background once the tests
    were collected)."""
    process, out, err = _BACKGROUND.pop("float32_fits", None) or _start_float32_fits()
    try:
        process.wait(timeout=600)
    finally:
        process.kill()
    out.seek(0)
    err.seek(0)
    stdout, stderr = out.read(), err.read()
    assert process.returncode == 0, stderr[-3000:]
    out = {"rows": []}
    for line in stdout.strip().splitlines():
        tag, rest = line.split(" ", 1)
        if tag == "fit":
            out["rows"].append(rest.split())
        elif tag in ("helper", "fits"):
            out[tag] = eval(rest)
    return out
