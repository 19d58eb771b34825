"""Compiled solves kept on disk between processes (`jax.export`), so that a second
`phongfit fit` of data of the same shapes neither traces nor lowers the fit again.

JAX's persistent compilation cache saves only XLA's compile: every new process still traces
the solve and lowers it to StableHLO before it can look the compiled program up, about two
seconds for one fit. Here the lowered solve is serialised with `jax.export` under a key of
everything it was built from: the phongfit sources, the versions of JAX and the solver
libraries, the precision and the device, the static parts of the arguments and the shapes and
dtypes of the arrays. A later process with the same key deserialises it and calls it (the
compile itself then comes from the compilation cache).

Within one `fit` (`one_fit`), the stored solves it calls are recorded: its first one under
the fit's arguments (their shapes and values, not their pixels), the others (the polishes at
a bound, the simpler model's fit) beside the first one's file. A later fit with arguments
of the same record reads them back ahead of their calls, on threads of their own, while it
prepares its data and then runs: XLA's deserialising of a program takes one core, and on
GGX's warm `phongfit fit` it was most of what the run added to the import (experiment 05). A
record that no longer holds costs a read that is not used, never a wrong solve: each call
still finds its solve by its own key.

Only a plain solve is stored: one device, one process, no host callback, and static arguments
that can be named exactly (numbers, strings, enumerations, module-level functions). Anything
else, and any failure to store or to read a stored file, takes the ordinary `jax.jit` path;
a stored solve computes exactly what that path computes.
"""

from __future__ import annotations

import concurrent.futures
import contextlib
import functools
import os
import re
import tempfile
import threading
from pathlib import Path

import equinox as eqx
import jax

from ._keys import arguments_key, solve_key

_lock = threading.Lock()
_state = {"folder": None}
_loaded: dict[Path, object] = {}  # stored file -> its jitted call, in this process
_reading: dict[Path, concurrent.futures.Future] = {}  # stored file -> its read ahead
_local = threading.local()  # this thread's fit (`one_fit`): its first key, the ones after
_ahead = concurrent.futures.ThreadPoolExecutor(max_workers=2,
                                               thread_name_prefix="phongfit-read-ahead")

_KEY = re.compile(r"[0-9a-f]{32}")  # what `_key` gives
EXPORT_TRIES = 8  # rounds of naming the custom calls (LAPACK) that the check refuses


def keep_in(folder) -> None:
    """From now on, solves are stored in and read from `folder` (None: not at all)."""
    _state["folder"] = None if folder is None else Path(folder)


@contextlib.contextmanager
def stored_solves(folder):
    """Within the block, solves are stored in and read from `folder` (None: not at all)."""
    previous = _state["folder"]
    _state["folder"] = None if folder is None else Path(folder)
    try:
        yield
    finally:
        _state["folder"] = previous


# A fit whose arrays hold more than this reads its first stored solve when it calls it, not
# while it prepares its data, where the programs read (XLA holds some 250 MB for Strauss's
# solve) add to the preparation's peak: Strauss at 4096², 3 lights, float64, 2280 MB with it,
# 1919 MB without (by hand; experiment 16). The solves after the first are read beside it.
READ_AHEAD_BYTES = 256 * 2**20


@contextlib.contextmanager
def one_fit(arguments=None, size: int = 0):
    """Within the block, one fit (with the fits it makes inside it, such as the simpler
    model's): the stored solves it calls are recorded when it ends (its first under
    `arguments`, a key of the fit's arguments, `_arguments_key`; the rest beside the first's
    file), and those recorded before for the same `arguments`, and after its first, are
    read ahead of their calls, on threads of their own (the first only where the fit's
    arrays hold `size` bytes, at most `READ_AHEAD_BYTES`)."""
    if getattr(_local, "fit", None) is not None:  # a fit inside a fit: part of the outer one
        yield
        return
    folder = _state["folder"]
    _local.fit = {"first": None, "after": [], "arguments": arguments, "folder": folder}
    if folder is not None and arguments is not None and size <= READ_AHEAD_BYTES:
        with contextlib.suppress(OSError, UnicodeDecodeError):
            _read_ahead(folder, (folder / f"{arguments}.first").read_text().strip(),
                        itself=True)
    try:
        yield
    finally:
        fit, _local.fit = _local.fit, None
        _record(fit)


def in_one_fit(fn):
    """`fn`, each call of it one fit (`one_fit`) under its arguments' key."""

    @functools.wraps(fn)
    def wrapped(*args, **kwargs):
        arguments, size = None, 0
        if _state["folder"] is not None:
            arguments, size = arguments_key(fn, args, kwargs)
        with one_fit(arguments, size):
            return fn(*args, **kwargs)

    return wrapped


def call(fn, args: tuple, template):
    """`fn(*args)`, from the disk store where it can be. `fn` is an `eqx.filter_jit`ted
    function; `template` is any output of its structure (its leaves are not used)."""
    folder = _state["folder"]
    if folder is None:
        return fn(*args)
    dynamic, static = eqx.partition(args, eqx.is_array)
    leaves, treedef = jax.tree_util.tree_flatten(dynamic)
    key = solve_key(fn, treedef, static, leaves)
    if key is None:
        return fn(*args)
    _note(folder, key)
    out_tree = jax.tree_util.tree_structure(template)
    stored = _load(folder, key) or _store(folder, key, fn, treedef, static, leaves)
    if stored is None:
        return fn(*args)
    try:
        out = stored(*leaves)
    except (TypeError, ValueError):  # compiled for other devices (the key holds the types)
        return fn(*args)
    return jax.tree_util.tree_unflatten(out_tree, out)


def _note(folder: Path, key: str) -> None:
    """In a fit (`one_fit`): the first key reads ahead what was recorded after it (where
    the fit's arguments did not already); the others are recorded."""
    fit = getattr(_local, "fit", None)
    if fit is None or fit["folder"] != folder:
        return
    if fit["first"] is None:
        fit["first"] = key
        _read_ahead(folder, key)
    elif key != fit["first"] and key not in fit["after"]:
        fit["after"].append(key)


def _record(fit) -> None:
    """A fit's first key under its arguments' key, and the keys it called after its first
    beside the first's file (each where it differs from what is there)."""
    if fit["first"] is None:
        return
    records = [(fit["folder"] / f"{fit['first']}.after",
                "".join(f"{key}\n" for key in fit["after"]))]
    if fit["arguments"] is not None:
        records.append((fit["folder"] / f"{fit['arguments']}.first", f"{fit['first']}\n"))
    for path, text in records:
        with contextlib.suppress(OSError, UnicodeDecodeError):
            if path.is_file() and path.read_text() == text:
                continue
        _write(path, text.encode())


def _read_ahead(folder: Path, key: str, itself: bool = False) -> None:
    """Read the stored solves recorded after the solve `key` (with `itself`, that solve
    too) that are on disk and not read yet, on the read-ahead threads."""
    if not _KEY.fullmatch(key):  # a damaged record
        return
    try:
        keys = (folder / f"{key}.after").read_text().split()
    except (OSError, UnicodeDecodeError):
        keys = []
    for each in [key] * itself + keys:
        if not _KEY.fullmatch(each):
            continue
        path = folder / f"{each}.jaxexport"
        with _lock:
            if path in _loaded or path in _reading or not path.is_file():
                continue
            _reading[path] = _ahead.submit(_read_compiled, path)


def _read_compiled(path: Path):
    """The stored solve at `path` compiled (`_compiled`), or None where that fails."""
    try:
        return _compiled(jax.export.deserialize(bytearray(path.read_bytes())))
    except Exception:  # the call then reads it itself
        return None


def _load(folder: Path, key: str):
    path = folder / f"{key}.jaxexport"
    with _lock:
        if path in _loaded:
            return _loaded[path]
        reading = _reading.pop(path, None)
    if reading is not None and (compiled := reading.result()) is not None:
        with _lock:
            _loaded[path] = compiled
        return compiled
    if not path.is_file():
        return None
    try:
        exported = jax.export.deserialize(bytearray(path.read_bytes()))
    except Exception:  # a damaged or foreign file: build it again
        with contextlib.suppress(OSError):
            path.unlink()
        return None
    return _remember(path, exported)


# Keeping the compiled executable too (jax.experimental.serialize_executable, JAX 0.10.2) gave
# the same fit in the process that wrote it, and died with SIGSEGV in a new one: not kept.
def _remember(path: Path, exported):
    try:
        stored = _compiled(exported)
    except Exception:  # the call takes the ordinary path, as where nothing is stored
        return None
    with _lock:
        _loaded[path] = stored
    return stored


def _compiled(exported) -> jax.stages.Compiled:
    """`exported`'s call compiled for its own argument types: what a later process's
    read-ahead compiles (one key of the compilation cache), taking arguments committed to
    the device or not. A `jax.jit` of the call compiled anew for each, under keys a later
    process did not look up (GGX's second `phongfit fit` compiled three programs again)."""
    types = [jax.ShapeDtypeStruct(a.shape, a.dtype, weak_type=a.weak_type)
             for a in exported.in_avals]
    return jax.jit(exported.call).lower(*types).compile()


def _store(folder: Path, key: str, fn, treedef, static, leaves):
    """Export `fn` at these arguments, write it to the store, and return its call (None if
    it cannot be exported)."""
    inner = getattr(fn, "__wrapped__", None)
    if inner is None:
        return None

    def flat(*arrays):
        args = eqx.combine(jax.tree_util.tree_unflatten(treedef, list(arrays)), static)
        return jax.tree_util.tree_leaves(inner(*args))

    checks = []
    for _ in range(EXPORT_TRIES):
        try:
            with _no_locations():
                exported = jax.export.export(jax.jit(flat), disabled_checks=checks)(*leaves)
            break
        except ValueError as error:
            # A local store has no use for the cross-version guarantee that LAPACK's custom
            # calls lack; name them and export again.
            names = set(re.findall(r"custom_call @(\w+)", str(error)))
            if not names:
                return None
            checks += [jax.export.DisabledSafetyCheck.custom_call(n) for n in names]
    else:
        return None
    path = folder / f"{key}.jaxexport"
    with contextlib.suppress(Exception):  # no flatbuffers: this process uses it all the same
        _write(path, exported.serialize())
    return _remember(path, exported)


def _no_locations():
    """Within the block (this thread only), lowered programs name their operations but no
    Python frames (by default up to 100 each): the stored solves of experiment 39's three
    fits take 665 kB on disk against 935 kB. Lowering them in a later process, and its warm
    fits, take the same time either way (0.40 s; by hand on a loaded machine it had seemed
    a third less)."""
    try:
        from jax._src import config  # the thread-local form of a config flag
    except ImportError:
        return contextlib.nullcontext()
    limit = getattr(config, "traceback_in_locations_limit", None)
    return contextlib.nullcontext() if limit is None else limit(0)


def _write(path: Path, blob: bytes) -> None:
    """`blob` to `path`, whole or not at all, also with several writers; nothing where the
    folder is unwritable or full."""
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=path.parent, suffix=".tmp",
                                         delete=False) as handle:
            handle.write(blob)
        os.replace(handle.name, path)
    except OSError:
        with contextlib.suppress(OSError, UnboundLocalError):
            os.unlink(handle.name)
