"""Compiled solves kept on disk between processes (`jax.export`), so that a second
`phongfit fit` of data of the same shapes neither traces nor lowers the fit again.

JAX's persistent compilation cache saves only XLA's compile: every new process still traces
the solve (optimistix's Levenberg-Marquardt around the model's normal equations) and lowers it
to StableHLO before it can look the compiled program up, about two seconds for one fit. Here
the lowered solve is serialised with `jax.export` under a key of everything it was built
from: the phongfit sources, the versions of JAX and the solver libraries, the precision and
the device, the static parts of the arguments and the shapes and dtypes of the arrays. A later
process with the same key deserialises it and calls it (the compile itself then comes from the
compilation cache).

Only a plain solve is stored: one device, one process, no host callback, and static arguments
that can be named exactly (numbers, strings, enumerations, module-level functions). Anything
else, and any failure to store or to read a stored file, takes the ordinary `jax.jit` path;
a stored solve computes exactly what that path computes.
"""

from __future__ import annotations

import contextlib
import enum
import functools
import hashlib
import importlib.metadata
import os
import re
import sys
import tempfile
import threading
from pathlib import Path

import equinox as eqx
import jax
import numpy as np

_lock = threading.Lock()
_state = {"folder": None}
_loaded: dict[Path, object] = {}  # stored file -> its jitted call, in this process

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


def call(fn, args: tuple, template):
    """`fn(*args)`, from the disk store where it can be. `fn` is an `eqx.filter_jit`ted
    function; `template` is any output of its structure (its leaves are not used)."""
    folder = _state["folder"]
    if folder is None:
        return fn(*args)
    dynamic, static = eqx.partition(args, eqx.is_array)
    leaves, treedef = jax.tree_util.tree_flatten(dynamic)
    key = _key(fn, treedef, static, leaves)
    if key is None:
        return fn(*args)
    out_tree = jax.tree_util.tree_structure(template)
    stored = _load(folder, key) or _store(folder, key, fn, treedef, static, leaves)
    if stored is None:
        return fn(*args)
    return jax.tree_util.tree_unflatten(out_tree, stored(*leaves))


def _key(fn, treedef, static, leaves) -> str | None:
    """The store's key for these arguments, or None where they cannot be keyed exactly."""
    if jax.process_count() > 1 or any(len(getattr(x, "sharding", None).device_set) > 1
                                      for x in leaves if hasattr(x, "sharding")):
        return None
    static_leaves, static_tree = jax.tree_util.tree_flatten(static)
    named = [_name(x) for x in static_leaves]
    if any(n is None for n in named):
        return None
    device = jax.devices()[0]
    text = repr((_sources(), _versions(), fn.__module__, getattr(fn, "__qualname__", ""),
                 bool(jax.config.jax_enable_x64), device.platform, device.device_kind,
                 str(treedef), str(static_tree), named,
                 [(tuple(x.shape), str(x.dtype), bool(getattr(x, "weak_type", False)))
                  for x in leaves]))
    return hashlib.sha256(text.encode()).hexdigest()[:32]


def _name(value) -> str | None:
    """An exact, process-independent name for a static leaf, or None."""
    if value is None or isinstance(value, (bool, int, float, complex, str, bytes)):
        return repr(value)
    if isinstance(value, enum.Enum):
        return f"{type(value).__qualname__}.{value.name}"
    if isinstance(value, np.dtype):
        return f"dtype({value.str})"
    if isinstance(value, functools.partial):
        inner = [_name(value.func), *map(_name, value.args),
                 *(_name(v) for v in value.keywords.values())]
        return None if None in inner else f"partial({inner}, {sorted(value.keywords)})"
    return _module_level(value)


def _module_level(value) -> str | None:
    """`module.qualname` of a function or class that is that module's attribute (so the
    same object in every process with the same sources); None for a lambda, a local
    function or a closure made at run time."""
    module, qualname = getattr(value, "__module__", None), getattr(value, "__qualname__", None)
    if not (callable(value) and module in sys.modules and qualname):
        return None
    found = sys.modules[module]
    for part in qualname.split("."):
        found = getattr(found, part, None)
    return f"{module}.{qualname}" if found is value else None


@functools.cache
def _sources() -> str:
    """A hash of phongfit's own source files: a change to any of them is a new key."""
    digest = hashlib.sha256()
    root = Path(__file__).resolve().parent.parent
    for path in sorted(root.rglob("*.py")):
        digest.update(str(path.relative_to(root)).encode())
        digest.update(path.read_bytes())
    return digest.hexdigest()


@functools.cache
def _versions() -> tuple:
    versions = []
    for name in ("jax", "jaxlib", "equinox", "lineax", "optimistix"):
        try:
            versions.append((name, importlib.metadata.version(name)))
        except importlib.metadata.PackageNotFoundError:
            versions.append((name, None))
    return (sys.version_info[:2], *versions)


def _load(folder: Path, key: str):
    path = folder / f"{key}.jaxexport"
    with _lock:
        if path in _loaded:
            return _loaded[path]
    if not path.is_file():
        return None
    try:
        exported = jax.export.deserialize(bytearray(path.read_bytes()))
    except Exception:  # a damaged or foreign file: build it again
        with contextlib.suppress(OSError):
            path.unlink()
        return None
    return _remember(path, exported)


# Keeping the compiled executable as well (jax.experimental.serialize_executable, JAX 0.10.2)
# would skip the call wrapper's tracing and lowering (some 0.2 s a process). It was tried:
# loaded and called in the process that wrote it, it gave the same fit; in a new process the
# fit died with SIGSEGV, which no fallback can catch. So only the export is kept.
def _remember(path: Path, exported):
    stored = jax.jit(exported.call)
    with _lock:
        _loaded[path] = stored
    return stored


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
    try:
        blob = exported.serialize()
        folder.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=folder, suffix=".tmp", delete=False) as handle:
            handle.write(blob)
        os.replace(handle.name, path)  # whole or not at all, also with several writers
    except Exception:  # unwritable, full, or no flatbuffers: this process uses it all the same
        pass
    return _remember(path, exported)
