"""Linear algebra inside jitted fits that cannot deadlock XLA's CPU runtime.

jaxlib's LAPACK kernels split a *batched* decomposition across XLA's intra-op thread pool
(`ParallelBatchMap`) and then block that pool's worker until the pieces are done. When as
many batched decompositions run at once as the pool has threads (two independent
`eigh` calls on a 2-core machine, as in the golden-section start), every worker waits on
work that only a worker could run, and the process hangs with all threads idle in
`BlockingCounter::Wait` (jax 0.10.2; the stacks: experiments/09_batched_eigh_hang.py). One
matrix per call never enters that path, so `eigh` here decomposes a batch one matrix after
another, also when it is batched by `jax.vmap`.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jax.custom_batching import custom_vmap


@custom_vmap
def _eigh_one(matrix):
    values, vectors = jnp.linalg.eigh(matrix)
    return values, vectors


@_eigh_one.def_vmap
def _eigh_batched(axis_size, in_batched, matrices):
    (batched,) = in_batched
    out = jax.lax.map(_eigh_one, matrices) if batched else _eigh_one(matrices)
    return out, (batched, batched)


def eigh(matrices):
    """`(values, vectors)` of symmetric `(..., n, n)` matrices, one LAPACK call per matrix
    (see the module docstring for why a batched call is avoided)."""
    batch = matrices.shape[:-2]
    flat = matrices.reshape(-1, *matrices.shape[-2:])
    if not batch:
        return _eigh_one(matrices)
    values, vectors = jax.lax.map(_eigh_one, flat)
    return values.reshape(*batch, -1), vectors.reshape(*batch, *vectors.shape[-2:])
