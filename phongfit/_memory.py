"""Handing freed memory back to the system between the stages of a fit.

XLA's intermediate buffers of one block of pixels (a few MB each, on every thread) are
allocated and freed by the C heap many times over a fit. glibc keeps what is freed in its
heaps and arenas for reuse, but the next stage's allocations (other sizes, other threads)
reuse little of it, so the resident memory of a fit grows stage by stage although the
arrays alive do not: measured on a 48-image fit, 300 MB of a 832 MB process were free heap
pages (`experiments/16_fit_memory.py`). `release()` returns them (glibc's `malloc_trim`);
elsewhere (no glibc) it does nothing."""

from __future__ import annotations

import ctypes
import ctypes.util
import functools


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


def release() -> None:
    """Return the C heap's free pages to the system, where the C library can."""
    trim = _trim()
    if trim is not None:
        trim(0)
