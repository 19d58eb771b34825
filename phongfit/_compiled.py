"""Compiled fits kept on disk between processes: XLA's compiled programs (JAX's persistent
compilation cache) and the traced and lowered solves beside them (`phongfit.fitting._stored`).

The CLI keeps them by default. A notebook or script asks for it with `keep_compiled()`: a
cold GGX fit spends most of its 20-30 s compiling (experiment 34), and without the cache
every new process, each restarted kernel, pays that again."""

from __future__ import annotations

import os
from pathlib import Path


def cache_folder() -> Path | None:
    """`$PHONGFIT_CACHE`, else `~/.cache/phongfit/jax`; None where `PHONGFIT_CACHE` is set
    and empty (no cache)."""
    folder = os.environ.get("PHONGFIT_CACHE", str(Path.home() / ".cache" / "phongfit" / "jax"))
    return Path(folder) if folder else None


def use_cache(folder: Path) -> Path:
    """JAX's persistent compilation cache in `folder`, for every program, also where this
    process has used a cache folder of its own already; the folder for stored solves beside
    it."""
    import jax
    from jax.experimental.compilation_cache import compilation_cache

    jax.config.update("jax_compilation_cache_dir", str(folder))
    # Every program, the small ones too: each costs more to compile than to read back.
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0)
    # JAX opens its cache's folder once, at the first compile that has one: open it again
    compilation_cache.reset_cache()
    return folder / "phongfit-solves"


def keep_compiled(folder=None) -> Path | None:
    """From now on in this process, keep every compiled fit on disk in `folder` (default
    `$PHONGFIT_CACHE`, else `~/.cache/phongfit/jax`, the folder the CLI uses) and read it
    back there: a later process's fit of data of the same shapes and options then neither
    traces, lowers nor compiles its solve again. Returns the folder, or None where
    `PHONGFIT_CACHE` is set empty (nothing kept). Set the precision
    (`jax_enable_x64`) first: each precision's programs are kept apart."""
    from .fitting import _stored

    folder = cache_folder() if folder is None else Path(folder)
    if folder is None:
        return None
    _stored.keep_in(use_cache(folder))
    return folder
