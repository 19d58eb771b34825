"""Linear algebra inside jitted fits that cannot deadlock XLA's CPU runtime.

jaxlib's LAPACK kernels split a *batched* decomposition across XLA's intra-op thread pool
(`ParallelBatchMap`) and then block that pool's worker until the pieces are done. When as
many batched decompositions run at once as the pool has threads (two independent
`eigh` calls on a 2-core machine, as in the golden-section start), every worker waits on
work that only a worker could run, and the process hangs with all threads idle in
`BlockingCounter::Wait` (jax 0.10.2; the stacks: experiments/09_batched_eigh_hang.py). One
matrix per call never enters that path, so each function here decomposes (or solves with)
a batch one matrix after another, also when it is batched by `jax.vmap`.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jax.custom_batching import custom_vmap


def _one_at_a_time(fn):
    """`fn` of unbatched arrays, which under `jax.vmap` runs once per batch entry
    (`lax.map`) instead of as one batched kernel."""
    wrapped = custom_vmap(fn)

    @wrapped.def_vmap
    def _batched(axis_size, in_batched, *args):
        if not any(in_batched):
            out = wrapped(*args)
        else:
            args = [a if batched else jnp.broadcast_to(a, (axis_size, *a.shape))
                    for a, batched in zip(args, in_batched)]
            out = jax.lax.map(lambda each: wrapped(*each), tuple(args))
        return out, jax.tree_util.tree_map(lambda _: any(in_batched), out)

    return wrapped


@_one_at_a_time
def _eigh_one(matrix):
    values, vectors = jnp.linalg.eigh(matrix)
    return values, vectors


@_one_at_a_time
def _cholesky_one(matrix):
    return jnp.linalg.cholesky(matrix)


@_one_at_a_time
def _lower_solve_one(lower, vector):
    return jax.scipy.linalg.solve_triangular(lower, vector, lower=True)


@_one_at_a_time
def _lower_transpose_solve_one(lower, vector):
    return jax.scipy.linalg.solve_triangular(lower, vector, lower=True, trans="T")


def _each(one, matrices, *rest):
    """`one` over the leading batch axes of `matrices` (`(..., n, n)`) and of `rest`."""
    batch = matrices.shape[:-2]
    if not batch:
        return one(matrices, *rest)
    flat = [a.reshape(-1, *a.shape[len(batch):]) for a in (matrices, *rest)]
    out = jax.lax.map(lambda each: one(*each), tuple(flat))
    return jax.tree_util.tree_map(lambda a: a.reshape(*batch, *a.shape[1:]), out)


def eigh(matrices):
    """`(values, vectors)` of symmetric `(..., n, n)` matrices, one LAPACK call per matrix
    (see the module docstring for why a batched call is avoided)."""
    return _each(_eigh_one, matrices)


def cholesky(matrices):
    """The lower Cholesky factors of symmetric positive definite `(..., n, n)` matrices (NaN
    where one is not), one LAPACK call per matrix."""
    return _each(_cholesky_one, matrices)


def lower_solve(lower, vectors):
    """`L^-1 b` for lower triangular `(..., n, n)` `lower` and `(..., n)` (or `(..., n, k)`)
    `vectors`, one call per matrix."""
    return _each(_lower_solve_one, lower, vectors)


def lower_transpose_solve(lower, vectors):
    """`L^-T b` for lower triangular `(..., n, n)` `lower` and `(..., n)` (or `(..., n, k)`)
    `vectors`, one call per matrix."""
    return _each(_lower_transpose_solve_one, lower, vectors)
