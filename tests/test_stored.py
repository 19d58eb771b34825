"""Stored solves (`phongfit.fitting._stored`): a solve exported to disk is read back by a
later process (here: this one with its memory of loaded solves cleared) without tracing or
exporting again, and gives the same fit; anything that cannot be keyed exactly, and a damaged
file, take the ordinary path."""

import functools

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import scene

import phongfit as pf
from phongfit.fitting import _keys, _stored


@pytest.fixture(autouse=True)
def _nothing_left_reading():
    """Each test starts with no read ahead left by another (a read a fit did not call)."""
    yield
    for reading in list(_stored._reading.values()):
        reading.result()
    _stored._reading.clear()


@pytest.fixture
def problem():
    sc = scene(size=16)
    truth = pf.PhongParams(ra=0.1, rd=0.6, rs=0.3, h=20.0, Ia=1.0, IL=[0.8, 0.6, 0.4])
    images = np.asarray(pf.render(truth, sc))
    return sc, images, {"Ia": 1.0, "IL": [0.8, None, None]}


def _vector(result):
    return np.asarray(pf.get_model(result.model).to_vector(result.params))


def _fit_it(problem, **options):
    sc, images, known = problem
    return pf.fit(sc, images, known=known, compare=False, **options)


def test_a_stored_solve_is_read_back_and_gives_the_same_fit(problem, tmp_path, monkeypatch):
    plain = _fit_it(problem)
    with _stored.stored_solves(tmp_path):
        first = _fit_it(problem)
    files = list(tmp_path.glob("*.jaxexport"))
    assert len(files) == 1
    _stored._loaded.clear()  # as a new process would start

    def no_export(*args):
        raise AssertionError("the stored solve was exported again")

    monkeypatch.setattr(_stored, "_store", no_export)
    with _stored.stored_solves(tmp_path):
        second = _fit_it(problem)
    np.testing.assert_array_equal(_vector(first), _vector(second))
    np.testing.assert_array_equal(_vector(plain), _vector(second))
    assert second.steps == plain.steps and second.converged


@pytest.mark.slow  # about 45 s on 2 cores: GGX programs compiled, three exported
def test_the_solves_that_settle_a_bound_are_stored_too(tmp_path, monkeypatch):
    """A GGX dielectric: metallic heads for 0, so the fit solves again with metallic held
    there (`phongfit.fitting._bounds.polish`) and checks the bound there
    (`phongfit.fitting._bounds.inward`). Both are stored beside the solve, and a later
    process reads all three back (nothing exported again) to the same fit."""
    sc = scene(size=10)
    truth = pf.GGXParams([0.8, 0.5, 0.3], 0.4, 0.0, [0.1, 0.1, 0.1], 0.3,
                         [[1.0, 1.0, 1.0], [0.8, 0.8, 0.8], [0.6, 0.6, 0.6]])
    images = [np.nan_to_num(np.asarray(pf.render(truth, sc, lights=[k], model="ggx")))
              for k in range(3)]

    def fit():
        return pf.fit(sc, images, lights=[[0], [1], [2]], model="ggx", known={"Ia": 0.3})

    with _stored.stored_solves(tmp_path):
        first = fit()
    assert any(g.startswith("metallic = 0 (at the bound") for g in first.identifiability.gauges)
    assert len(list(tmp_path.glob("*.jaxexport"))) == 3
    _stored._loaded.clear()
    monkeypatch.setattr(_stored, "_store", lambda *args: pytest.fail("exported again"))
    with _stored.stored_solves(tmp_path):
        second = fit()
    np.testing.assert_array_equal(_vector(first), _vector(second))
    assert second.identifiability.gauges == first.identifiability.gauges
    # the first solve was recorded under the fit's arguments, the two after it beside it,
    # and all three were read ahead
    (after,) = tmp_path.glob("*.after")
    assert len(after.read_text().split()) == 2 and len(list(tmp_path.glob("*.first"))) == 1
    assert sum(isinstance(v, jax.stages.Compiled) for v in _stored._loaded.values()) == 3


@eqx.filter_jit
def _doubled(x):
    return 2 * x


@eqx.filter_jit
def _shifted(x, by: int):
    return x + by


def test_the_solves_after_a_fits_first_are_read_ahead(tmp_path):
    """A fit's stored calls after its first are recorded beside the first's file; a later
    fit reads them while its first runs, and calls what it read."""
    x = jnp.arange(3.0)
    with _stored.stored_solves(tmp_path), _stored.one_fit():
        _stored.call(_doubled, (x,), x)
        _stored.call(_shifted, (x, 1), x)
        _stored.call(_doubled, (x,), x)  # the first again: not after itself
    (after,) = tmp_path.glob("*.after")
    (key,) = after.read_text().split()
    _stored._loaded.clear()  # as a new process would start
    with _stored.stored_solves(tmp_path), _stored.one_fit():
        np.testing.assert_array_equal(_stored.call(_doubled, (x,), x), 2 * x)
        assert set(_stored._reading) == {tmp_path / f"{key}.jaxexport"}
        np.testing.assert_array_equal(_stored.call(_shifted, (x, 1), x), x + 1)
    assert not _stored._reading
    assert isinstance(_stored._loaded[tmp_path / f"{key}.jaxexport"], jax.stages.Compiled)
    # outside a fit, nothing is recorded or read ahead
    _stored._loaded.clear()
    with _stored.stored_solves(tmp_path):
        _stored.call(_doubled, (x,), x)
    assert not _stored._reading


_SEEN = []  # what `_toy_fit` found read ahead before its first call


@_stored.in_one_fit
def _toy_fit(x, by: int):
    _SEEN.append(set(_stored._reading))
    _stored.call(_doubled, (x,), x)
    return _stored.call(_shifted, (x, by), x)


def test_a_fit_reads_ahead_what_a_fit_of_the_same_arguments_called(tmp_path):
    """The fit's first solve is recorded under its arguments' key (their shapes and values,
    not their contents), so that a later fit of the same record reads it and the ones after
    it before it calls any; one of other arguments reads nothing ahead."""
    x, seen = jnp.arange(3.0), _SEEN
    with _stored.stored_solves(tmp_path):
        _toy_fit(x, 1)
    keys = {p.stem for p in tmp_path.glob("*.jaxexport")}
    assert len(keys) == 2 and len(list(tmp_path.glob("*.first"))) == 1
    _stored._loaded.clear()
    with _stored.stored_solves(tmp_path):
        np.testing.assert_array_equal(_toy_fit(x + 1, 1), x + 2)  # other contents
    assert {p.stem for p in seen[-1]} == keys
    assert all(isinstance(_stored._loaded[tmp_path / f"{k}.jaxexport"], jax.stages.Compiled)
               for k in keys)
    _stored._loaded.clear()
    with _stored.stored_solves(tmp_path):
        _toy_fit(jnp.arange(4.0), 1)  # other shapes: another record
        _toy_fit(x, 2)  # another value
    assert seen[-2:] == [set(), set()]
    assert len(list(tmp_path.glob("*.first"))) == 3


def test_a_fit_of_large_arrays_reads_its_first_solve_when_it_calls_it(tmp_path, monkeypatch):
    """Where the fit's arrays hold more than `READ_AHEAD_BYTES`, nothing is read while it
    prepares its data (the programs' memory would add to that peak); its first solve is read
    when called, and the ones after it are read ahead beside it. The arguments' bytes are
    their arrays' (24 for three float64s)."""
    x, seen = jnp.arange(3.0, dtype=jnp.float64), _SEEN
    with _stored.stored_solves(tmp_path):
        _toy_fit(x, 1)
    assert _keys.arguments_key(_toy_fit, (x, 1), {})[1] == 24
    monkeypatch.setattr(_stored, "READ_AHEAD_BYTES", 23)
    _stored._loaded.clear()
    with _stored.stored_solves(tmp_path):
        np.testing.assert_array_equal(_toy_fit(x, 1), x + 1)
    assert seen[-1] == set()
    (after,) = tmp_path.glob("*.after")
    (key,) = after.read_text().split()
    assert isinstance(_stored._loaded[tmp_path / f"{key}.jaxexport"], jax.stages.Compiled)


def test_a_stored_solve_compiles_once_for_arguments_committed_to_the_device_or_not(tmp_path):
    """The store's call is compiled for the export's own argument types, once: a solve's
    output (committed to its device) and an array made on the host (not committed) take
    the same program. A `jax.jit` of the export's call compiled it again for the other."""
    compiles, outs = [], []
    listener = lambda event, *args, **kwargs: compiles.append(event)  # noqa: E731
    free, committed = jnp.arange(7.0), jax.device_put(jnp.arange(7.0), jax.devices()[0])
    assert committed.committed and not free.committed
    jax.monitoring.register_event_duration_secs_listener(listener)
    try:
        with _stored.stored_solves(tmp_path):
            outs = [_stored.call(_doubled, (x,), x) for x in (free, committed, free)]
    finally:
        jax.monitoring.unregister_event_duration_listener(listener)
    assert len([e for e in compiles if "compile" in e and "backend" in e]) == 1, compiles
    for out in outs:
        np.testing.assert_array_equal(out, 2 * np.arange(7.0))


def test_a_stored_solve_that_does_not_compile_takes_the_ordinary_path(tmp_path, monkeypatch):
    x = jnp.arange(3.0)

    def fails(exported):
        raise RuntimeError("XLA could not compile it")

    monkeypatch.setattr(_stored, "_compiled", fails)
    with _stored.stored_solves(tmp_path):
        np.testing.assert_array_equal(_stored.call(_doubled, (x,), x), 2 * x)
    assert not _stored._loaded.get(next(tmp_path.glob("*.jaxexport")))


def test_a_read_ahead_that_does_not_fit_the_call_takes_the_ordinary_path(tmp_path,
                                                                           monkeypatch):
    """A read-ahead compiled for other argument types (or devices) than the call's: the
    call takes the ordinary path and gives its result."""
    x = jnp.arange(3.0)
    with _stored.stored_solves(tmp_path), _stored.one_fit():
        _stored.call(_doubled, (x,), x)
        _stored.call(_shifted, (x, 1), x)
    _stored._loaded.clear()
    other = jax.jit(lambda y: y).lower(jnp.ones(5)).compile()
    monkeypatch.setattr(_stored, "_read_compiled", lambda path: other)
    with _stored.stored_solves(tmp_path), _stored.one_fit():
        np.testing.assert_array_equal(_stored.call(_doubled, (x,), x), 2 * x)
        np.testing.assert_array_equal(_stored.call(_shifted, (x, 1), x), x + 1)


def test_a_damaged_record_reads_nothing_ahead(tmp_path):
    x = jnp.arange(3.0)
    with _stored.stored_solves(tmp_path), _stored.one_fit():
        _stored.call(_doubled, (x,), x)
        _stored.call(_shifted, (x, 1), x)
    (after,) = tmp_path.glob("*.after")
    after.write_bytes(b"\xff\xfe not keys")
    _stored._loaded.clear()
    with _stored.stored_solves(tmp_path), _stored.one_fit():
        _stored.call(_doubled, (x,), x)
        assert not _stored._reading
        np.testing.assert_array_equal(_stored.call(_shifted, (x, 1), x), x + 1)
    assert len(after.read_text().split()) == 1  # recorded again


def test_new_static_options_are_a_new_key(problem, tmp_path):
    with _stored.stored_solves(tmp_path):
        _fit_it(problem)
        _fit_it(problem, max_steps=512)
        _fit_it(problem, max_steps=512)
    assert len(list(tmp_path.glob("*.jaxexport"))) == 2


def test_a_damaged_file_is_built_again(problem, tmp_path):
    with _stored.stored_solves(tmp_path):
        expected = _vector(_fit_it(problem))
    (path,) = tmp_path.glob("*.jaxexport")
    path.write_bytes(b"not an export")
    _stored._loaded.clear()
    with _stored.stored_solves(tmp_path):
        again = _vector(_fit_it(problem))
    np.testing.assert_array_equal(expected, again)
    jax.export.deserialize(bytearray(path.read_bytes()))  # a good file took its place


def test_a_progress_callback_takes_the_ordinary_path(problem, tmp_path):
    losses = []
    with _stored.stored_solves(tmp_path):
        _fit_it(problem, callback=losses.append)
    assert losses and not list(tmp_path.glob("*.jaxexport"))


def _module_function(x):
    return x


def test_only_exactly_named_static_values_are_keyed():
    local = lambda x: x  # noqa: E731
    offset = 1.0

    def closure(x):
        return x + offset

    assert _keys.name(_module_function) == f"{__name__}._module_function"
    assert _keys.name(np.sum) is not None and _keys.name(3.5) == "3.5"
    assert _keys.name(np.dtype("float32")) == "dtype(<f4)"
    assert _keys.name(functools.partial(_module_function, 2)) is not None
    for unnamed in (local, closure, functools.partial(local, 1), object()):
        assert _keys.name(unnamed) is None


_KEPT = """
import sys
import jax
import jax.numpy as jnp
import numpy as np
import data_synth as ds
import phongfit as pf
from phongfit.fitting import _keys, _stored

jax.config.update("jax_enable_x64", True)
# a cache of the user's own that this process has compiled into before the call
jax.config.update("jax_compilation_cache_dir", sys.argv[2])
jax.jit(lambda x: x * 2)(jnp.ones(3)).block_until_ready()
hits = []
jax.monitoring.register_event_listener(
    lambda event, **kw: hits.append(1) if event == "/jax/compilation_cache/cache_hits" else None)
folder = pf.keep_compiled(sys.argv[1])
sc = ds.make_scene("sphere", size=12, num_lights=2, seed=1).phongfit_scene()
truth = pf.PhongParams(ra=0.1, rd=0.6, rs=0.3, h=20.0, Ia=1.0, IL=[0.8, 0.6])
images = np.asarray(pf.render(truth, sc))
fit = lambda: pf.fit(sc, images, known={"Ia": 1.0, "IL": [0.8, None]}, compare=False)
first = fit()
assert list((folder / "phongfit-solves").glob("*.jaxexport")), "no solve stored"
assert len([p for p in folder.iterdir() if p.is_file()]) > 1, "no compiled program kept"
before = len(hits)
_stored._loaded.clear()
jax.clear_caches()  # as a new process would start


def no_export(*args):
    raise AssertionError("the stored solve was exported again")


_stored._store = no_export
second = fit()
assert len(hits) > before, "no compiled program was read back"
vector = lambda r: np.asarray(pf.get_model("phong").to_vector(r.params))
np.testing.assert_array_equal(vector(first), vector(second))
"""


def test_keep_compiled_keeps_the_solves_and_programs_for_a_later_process(tmp_path):
    """`phongfit.keep_compiled` (for notebooks and scripts): a fit stores its solve and
    XLA's compiled programs in the folder, also in a process that had compiled into a cache
    folder of its own before the call, and a later fit there (the process's memory of both
    cleared, as a new process starts) reads them back, to the same result, without
    exporting again. In a process of its own: the cache is JAX's global set-up. The folder
    starts over its limit with an old entry, which the process removes as it ends, keeping
    its own."""
    import os
    import subprocess
    import sys

    old = tmp_path / "kept" / "jit_old-0123-cache"
    old.parent.mkdir()
    with open(old, "wb") as handle:
        handle.truncate(64 * 2**20)  # sparse: a size, no disk
    os.utime(old, (1e9, 1e9))
    done = subprocess.run([sys.executable, "-c", _KEPT, str(tmp_path / "kept"),
                           str(tmp_path / "own")], capture_output=True, text=True,
                          timeout=300, env={**os.environ, "PHONGFIT_CACHE_MAX_MB": "48"})
    assert done.returncode == 0, done.stderr[-3000:]
    assert not old.exists()
    assert list((tmp_path / "kept" / "phongfit-solves").glob("*.jaxexport"))


def test_a_stored_solve_names_no_source_frames(problem, tmp_path):
    """The export's locations hold its operations' names, not the Python frames that made
    them, which a later process would parse to lower its call (`_stored._no_locations`); the
    fit is the same (the first test). Other programs of the process keep their frames."""
    with _stored.stored_solves(tmp_path):
        _fit_it(problem)
    (path,) = tmp_path.glob("*.jaxexport")
    text = jax.export.deserialize(bytearray(path.read_bytes())).mlir_module()
    assert "_solve" in text  # the operations' names
    assert ".py" not in text, text[text.index(".py") - 200:][:400]
    assert ".py" in jax.jit(lambda x: x + 1).lower(1.0).as_text(debug_info=True)
