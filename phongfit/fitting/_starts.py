"""Choosing among a model's starts: each refined on the subsample, and the best kept.

The starts are refined one after another (`lax.scan`, not `vmap`: a vmapped solve runs every
start for the slowest one's steps), best first by their loss as they stand. Once a refined
start fits the subsample exactly (a loss within `EXACT` of the data's RMS, as
`_simpler.is_exact` judges a fit), no other start can do better than it by more than what
the data resolve, and the rest are not refined: on noise-free images a closed-form start
(GGX's Fresnel start) is exact where the grid's starts each crawl hundreds of steps into
poorer basins. On data with noise no start is exact and every one is refined, as before.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from .._data import weighted_energy
from .._solve import solve_from
from ._simpler import EXACT


def best_start(starts, start_data, solver, max_steps: int, normal_fn, bounds):
    """`(phi, refined)`: the refined start (of `starts`, `(S, p)`) with the least loss on
    `start_data`, and how many starts were refined; each by `solver` for at most
    `max_steps` (traced: call it inside a jitted solve)."""
    loss = lambda phi: normal_fn(phi, start_data)[2]  # noqa: E731
    exact = EXACT**2 * weighted_energy(start_data)[0]
    first = jnp.argsort(jax.lax.map(loss, starts))
    none = jnp.asarray(jnp.inf, start_data.observed.dtype)

    def refine(best, start):
        def run(start):
            phi, _, _ = solve_from(start, start_data, solver, max_steps=max_steps,
                                   normal_fn=normal_fn, bounds=bounds)
            return phi, loss(phi).astype(none.dtype)

        skip = best <= exact
        phi, ssr = jax.lax.cond(skip, lambda s: (s, none), run, start)
        return jnp.minimum(best, jnp.where(jnp.isfinite(ssr), ssr, none)), (phi, ssr, ~skip)

    _, (phis, ssr, ran) = jax.lax.scan(refine, none, starts[first])
    return phis[jnp.argmin(jnp.where(jnp.isfinite(ssr), ssr, jnp.inf))], jnp.sum(ran)
