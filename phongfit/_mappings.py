"""Keeping a long-lived process's compiled fits within the memory mappings the kernel allows.

Each compiled XLA CPU executable holds its machine code in memory mappings of its own,
hundreds per compiled fit, and JAX keeps every executable it compiles for the life of the
process. Linux allows a process `vm.max_map_count` mappings (65530 by default); once they
are used up, LLVM cannot allocate the next executable's code and the process dies
(SIGSEGV). A notebook or a script that fits many datasets of different shapes reaches it:
experiment 10, which fits 500 random GGX problems in one process (about 30 pixel buckets, 1-4
lights of two kinds), died so at its 361st. So before each fit, `make_room` drops JAX's
compiled functions once the process holds more than `SHARE` of its limit, and says so; they
are compiled again when next used (from the persistent compilation cache, where it is on).
Elsewhere than on Linux it does nothing.
"""

from __future__ import annotations

import gc
import warnings
from pathlib import Path

import jax

# A compiled GGX fit holds about a thousand mappings (experiment 10's GGX run passed half
# the default limit after 28 problems), and one `fit` compiles a few: a quarter of the
# limit is left for them.
SHARE = 0.75


def mappings() -> tuple[int, int] | None:
    """`(held, limit)`: the memory mappings this process holds and the most it may, or None
    where the system does not say (not Linux)."""
    try:
        with open("/proc/self/maps", "rb") as maps:
            held = sum(1 for _ in maps)
        limit = int(Path("/proc/sys/vm/max_map_count").read_text())
    except (OSError, ValueError):
        return None
    return held, limit


def make_room() -> bool:
    """Drop JAX's compiled functions (`jax.clear_caches`) if this process holds more than
    `SHARE` of the memory mappings it may, with a `RuntimeWarning`; whether it did."""
    state = mappings()
    if state is None or state[0] <= SHARE * state[1]:
        return False
    jax.clear_caches()
    gc.collect()
    warnings.warn(
        f"phongfit dropped JAX's compiled functions: this process held {state[0]} of the "
        f"{state[1]} memory mappings the system allows (vm.max_map_count), and each compiled "
        "fit holds hundreds; the next fits compile again. Raise vm.max_map_count (sysctl) to "
        "keep more compiled fits.", RuntimeWarning, stacklevel=3)
    return True
