"""Compiled fits kept on disk between processes: XLA's compiled programs (JAX's persistent
compilation cache) and the traced and lowered solves beside them (`phongfit.fitting._stored`).

The CLI keeps them by default. A notebook or script asks for it with `keep_compiled()`: a
cold GGX fit spends most of its 20-30 s compiling (experiment 34), and without the cache
every new process, each restarted kernel, pays that again.

The folder is bounded (`cache_limit`): a process that added to it removes, as it ends, the
entries used least recently once the folder holds more than the limit. Every new version of
phongfit, JAX or Python keys its programs anew (its old ones are then never read again), and
each new shape of dataset adds its own, so an unbounded folder only grows:
the test suite alone left 223 MB and 3890 entries in it."""

from __future__ import annotations

import atexit
import contextlib
import math
import os
import re
import time
from pathlib import Path

# The most a cache folder holds (MB) before its least recently used entries are removed
# (`$PHONGFIT_CACHE_MAX_MB` sets another); they are removed down to `KEEP` of it, so that a
# folder near its limit is not trimmed at every run.
LIMIT_MB = 2048
KEEP = 0.75
# A temporary file younger than this may be another process's write in progress.
WRITING_S = 3600
SOLVES = "phongfit-solves"  # the stored solves' folder, inside the cache folder

_watched: dict[Path, tuple] = {}  # folder -> (its limit in bytes, its folders' state)


def cache_folder() -> Path | None:
    """`$PHONGFIT_CACHE`, else `~/.cache/phongfit/jax`; None where `PHONGFIT_CACHE` is set
    and empty (no cache)."""
    folder = os.environ.get("PHONGFIT_CACHE", str(Path.home() / ".cache" / "phongfit" / "jax"))
    return Path(folder) if folder else None


def cache_limit() -> int:
    """The bytes a cache folder may hold: `$PHONGFIT_CACHE_MAX_MB` (megabytes, > 0), else
    `LIMIT_MB`."""
    from ._errors import InputError

    text = os.environ.get("PHONGFIT_CACHE_MAX_MB", "").strip()
    if not text:
        return LIMIT_MB * 2**20
    try:
        megabytes = float(text)
    except ValueError:
        megabytes = math.nan
    if not (math.isfinite(megabytes) and megabytes > 0):
        raise InputError(f"expected a number of megabytes above 0, got {text!r} (unset it "
                         f"for the default, {LIMIT_MB})", field="PHONGFIT_CACHE_MAX_MB")
    return int(megabytes * 2**20)


def use_cache(folder: Path) -> Path:
    """JAX's persistent compilation cache in `folder`, for every program, also where this
    process has used a cache folder of its own already; the folder for stored solves beside
    it. The folder is trimmed to its limit when the process ends (`watch`)."""
    import jax
    from jax.experimental.compilation_cache import compilation_cache

    watch(folder)
    jax.config.update("jax_compilation_cache_dir", str(folder))
    # Every program, the small ones too: each costs more to compile than to read back.
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0)
    # JAX opens its cache's folder once, at the first compile that has one: open it again
    compilation_cache.reset_cache()
    return folder / SOLVES



def watch(folder: Path, limit: int | None = None) -> None:
    """Trim `folder` to `limit` bytes (default `cache_limit()`) at `trim_watched`, which
    runs when the process ends (the CLI calls it before it ends at once), where something
    was added to it or removed from it meanwhile."""
    limit = cache_limit() if limit is None else limit
    if not _watched:
        atexit.register(trim_watched)
    _watched[Path(folder)] = (limit, _state(Path(folder)))


def trim_watched() -> None:
    """`trim` each watched folder whose files changed since it was watched."""
    for folder, (limit, state) in list(_watched.items()):
        if _state(folder) != state:
            trim(folder, limit)
            _watched[folder] = (limit, _state(folder))


def _state(folder: Path) -> tuple:
    """The modification times of `folder` and of its stored solves' folder: a file added,
    replaced or removed changes them."""
    times = []
    for each in (folder, folder / SOLVES):
        try:
            times.append(each.stat().st_mtime_ns)
        except OSError:
            times.append(None)
    return tuple(times)


def trim(folder: Path, limit: int) -> int:
    """Where the entries of `folder` and of its stored solves' folder hold more than `limit`
    bytes, remove the least recently used ones until they hold at most `KEEP` of it; returns
    the bytes removed. An entry is a file with those that share its name but for the suffix
    (JAX's `-cache` and `-atime`, a stored solve's `.jaxexport` and its `.after` record), last
    used at the latest access or modification of any of them (access times follow reads at
    the file system's granularity, a day under Linux's default `relatime`; without access
    times the oldest written go first). Another process's write in progress is left alone, and
    a file another process removed first is skipped."""
    entries: dict[tuple, list] = {}
    now = time.time()
    for each in (folder, folder / SOLVES):
        with contextlib.suppress(OSError):
            for item in os.scandir(each):
                with contextlib.suppress(OSError):
                    info = item.stat(follow_symlinks=False)
                    if not item.is_file(follow_symlinks=False) or (
                            item.name.endswith(".tmp") and now - info.st_mtime < WRITING_S):
                        continue
                    name = re.sub(r"(-cache|-atime|\.[A-Za-z]+)$", "", item.name)
                    entries.setdefault((each, name), []).append((item.path, info))
    sizes = {key: sum(info.st_size for _, info in files) for key, files in entries.items()}
    total = sum(sizes.values())
    if total <= limit:
        return 0
    removed = 0
    last = lambda key: max(max(i.st_atime, i.st_mtime) for _, i in entries[key])  # noqa: E731
    for key in sorted(entries, key=last):
        if total - removed <= KEEP * limit:
            break
        for path, _ in entries[key]:
            with contextlib.suppress(OSError):
                os.unlink(path)
        removed += sizes[key]
    return removed


def keep_compiled(folder=None) -> Path | None:
    """From now on in this process, keep every compiled fit on disk in `folder` (default
    `$PHONGFIT_CACHE`, else `~/.cache/phongfit/jax`, the folder the CLI uses) and read it
    back there: a later process's fit of data of the same shapes and options then neither
    traces, lowers nor compiles its solve again. Returns the folder, or None where
    `PHONGFIT_CACHE` is set empty (nothing kept). Set the precision
    (`jax_enable_x64`) first: each precision's programs are kept apart. The folder holds
    at most `$PHONGFIT_CACHE_MAX_MB` megabytes (default 2048): as the process ends, the
    entries used least recently are removed from a folder over it."""
    from .fitting import _stored

    folder = cache_folder() if folder is None else Path(folder)
    if folder is None:
        return None
    _stored.keep_in(use_cache(folder))
    return folder
