"""The keys of the disk store of compiled solves (`phongfit.fitting._stored`): of one solve's
call (`solve_key`) and of a fit's arguments (`arguments_key`), each over everything the
program is built from: phongfit's sources, the versions of JAX and the solver libraries, the
precision and the device, the static arguments named exactly, and the arrays' shapes and
dtypes (never their contents)."""

from __future__ import annotations

import enum
import functools
import hashlib
import importlib.metadata
import sys
from pathlib import Path

import jax
import numpy as np


def arguments_key(fn, args, kwargs) -> tuple[str | None, int]:
    """`(key, bytes)`: a key of a fit's arguments (their structure, the shapes and types of
    their arrays, and their other values, with the sources, versions, precision and device),
    or None where they cannot be described (a fit too unusual to read ahead); and the bytes
    their arrays hold."""
    sizes: list[int] = []
    try:
        described = _describe((args, kwargs), sizes=sizes)
    except RecursionError:
        return None, 0
    return _hashed((*_built_from(fn), described)), sum(sizes)


def _describe(value, depth: int = 0, sizes: list | None = None):
    """`value`'s structure and its arrays' shapes and types, not their contents (each
    array's bytes appended to `sizes`)."""
    if hasattr(value, "shape") and hasattr(value, "dtype"):
        if sizes is not None:
            sizes.append(int(getattr(value, "nbytes", 0)))
        return ("array", tuple(value.shape), str(value.dtype))
    if value is None or isinstance(value, (bool, int, float, complex, str, bytes, Path)):
        return repr(value)
    if isinstance(value, (list, tuple)):
        return (type(value).__name__, [_describe(v, depth + 1, sizes) for v in value])
    if isinstance(value, dict):
        return ("dict", sorted((repr(k), _describe(v, depth + 1, sizes))
                               for k, v in value.items()))
    inner = getattr(value, "__dict__", None)
    if inner is not None and depth < 6 and not callable(value):
        return (type(value).__qualname__, _describe(inner, depth + 1, sizes))
    return type(value).__qualname__


def solve_key(fn, treedef, static, leaves) -> str | None:
    """The store's key for these arguments, or None where they cannot be keyed exactly."""
    if jax.process_count() > 1 or any(len(getattr(x, "sharding", None).device_set) > 1
                                      for x in leaves if hasattr(x, "sharding")):
        return None
    static_leaves, static_tree = jax.tree_util.tree_flatten(static)
    named = [name(x) for x in static_leaves]
    if any(n is None for n in named):
        return None
    return _hashed((*_built_from(fn), str(treedef), str(static_tree), named,
                    [(tuple(x.shape), str(x.dtype), bool(getattr(x, "weak_type", False)))
                     for x in leaves]))


def _built_from(fn) -> tuple:
    """What every key holds: phongfit's sources, the libraries' versions, the function, the
    precision and the device."""
    device = jax.devices()[0]
    return (_sources(), _versions(), fn.__module__, getattr(fn, "__qualname__", ""),
            bool(jax.config.jax_enable_x64), device.platform, device.device_kind)


def _hashed(described) -> str:
    return hashlib.sha256(repr(described).encode()).hexdigest()[:32]


def name(value) -> str | None:
    """An exact, process-independent name for a static leaf, or None."""
    if value is None or isinstance(value, (bool, int, float, complex, str, bytes)):
        return repr(value)
    if isinstance(value, enum.Enum):
        return f"{type(value).__qualname__}.{value.name}"
    if isinstance(value, np.dtype):
        return f"dtype({value.str})"
    if isinstance(value, functools.partial):
        inner = [name(value.func), *map(name, value.args),
                 *(name(v) for v in value.keywords.values())]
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
