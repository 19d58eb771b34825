"""Handing freed memory back to the system between the stages of a fit.

XLA's intermediate buffers of one block of pixels (a few MB each, on every thread) are
allocated and freed by the C heap many times over a fit. glibc keeps what is freed in its
heaps and arenas for reuse, but the next stage's allocations (other sizes, other threads)
reuse little of it, so the resident memory of a fit grows stage by stage although the
arrays alive do not: measured on a 48-image fit, 300 MB of a 832 MB process were free heap
pages (`experiments/16_fit_memory.py`). `release()` returns them (glibc's `malloc_trim`);
elsewhere (no glibc) it does nothing. Trimming walks the whole heap, JAX's included (some
7 ms on the development machine whatever the fit), so a stage of small arrays, whose
blocks leave little behind, skips it."""

from __future__ import annotations

import ctypes
import ctypes.util
import functools

import jax


@functools.cache
def _trim():
    name = ctypes.util.find_library("c")
    try:
        trim = ctypes.CDLL(name).malloc_trim if name else None
    except (OSError, AttributeError):  # not glibc (macOS, musl without malloc_trim)
        return None
    if trim is not None:
        trim.argtypes, trim.restype = [ctypes.c_size_t], ctypes.c_int
    return trim


WORTH = 1 << 22  # bytes (4 MiB): the arrays of a stage below which nothing is trimmed


def release(handled=None) -> None:
    """Return the C heap's free pages to the system, where the C library can. `handled`: the
    arrays the stage made or read (a pytree of them, or their size in bytes); when they are
    smaller than `WORTH` nothing is done. None: always."""
    if handled is not None and not isinstance(handled, int):
        handled = array_bytes(handled)
    trim = _trim()
    if trim is not None and (handled is None or handled >= WORTH):
        trim(0)


def array_bytes(tree) -> int:
    """The bytes of the arrays of a pytree."""
    return sum(getattr(leaf, "nbytes", 0) for leaf in jax.tree_util.tree_leaves(tree))
