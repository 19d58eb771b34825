"""Choosing among a model's starts: each refined on a coarse subsample, the best kept and
refined on the start's subsample.

The starts are refined one after another (`lax.scan`, not `vmap`: a vmapped solve runs every
start for the slowest one's steps), best first by their loss as they stand. Once a refined
start fits exactly (a loss within `EXACT` of the data's RMS, as `_simpler.is_exact` judges a
fit), no other start can do better than it by more than what the data resolve, and the rest
are not refined: on noise-free images a closed-form start (GGX's Fresnel start) is exact
where the grid's starts each crawl hundreds of steps into poorer basins. On data with noise no
start is exact and every one is refined.

That race runs on a coarse subsample of the start's (`coarse`): at most `COARSE_VALUES`
pixel-images, a quarter of them its brightest by the model's highlight score (a sharp
highlight shows in few pixels) and every `k`-th of the rest. Each start needs about as many
steps there as on the whole subsample (a step moves along the same landscape, sampled more
thinly), and each step costs the pixels it reads. The winner is then refined on the whole
start's subsample, from near its optimum there. On experiment 22's 30 noisy 16-image problems
GGX's fits took 55.3 s in all against 241.5 s with the starts raced on the whole subsample,
Strauss's 17.6 s against 46.6 s, every one to the same optimum both ways.

For a model linear in its lights (GGX, Strauss) the race solves for the material alone, the
intensities that fit best at each of its points found by a linear solve (`project`:
`phongfit._project`). Over every parameter, a fit of many lights paid for each step's dense
algebra (the compressed residual's factor and optimistix's QR decomposition of the damped
step, p^3 with three parameters per light) far more than for the coarse subsample's pixels,
and GGX's starts crawled for hundreds of steps along the ridge of the intensities against
the base colour, which the projection removes.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._data import ModelData, weighted_energy
from .._solve import solve_from
from ._observe import START_HIGHLIGHT_PIXELS, START_PIXELS, START_VALUES
from ._simpler import EXACT

# Steps for refining each start: up to 4x max_steps where the subsample is small (a smooth or
# rough metal can take hundreds along the ridge of metallic against base colour, and a start
# in a poor basin as many: the best start is only known at the end; on experiment 10's Strauss
# seed 72 the winner sat 52x above another start's loss for 150 steps before falling to the
# optimum, so no start is stopped early), but no more than REFINE_WORK pixel-image-steps, so
# that a start in a poor basin (a metal start on a dielectric crawled 1167 steps on 96 images)
# cannot cost more than a few fits; never fewer than REFINE_STEPS.
REFINE_MULTIPLE = 4
REFINE_STEPS = 512
REFINE_WORK = REFINE_STEPS * START_VALUES
# The coarse subsample the starts race on: 4096 pixel-images (512 pixels of each of 8 images,
# 32 of each of 128). Data no larger than this is raced on as it is.
COARSE_VALUES = 4096


def values(data: ModelData) -> int:
    """The pixel-images of `data` (static: from its shape; for data grouped by view, the
    values of each image's own view)."""
    return int(np.prod(data.observed.shape[:-1]))


def refine_steps(data: ModelData, max_steps: int) -> int:
    """The step limit for refining a start on `data`, in a fit of at most `max_steps`."""
    return min(REFINE_MULTIPLE * max_steps, max(REFINE_STEPS, REFINE_WORK // max(values(data), 1)))


def coarse(data: ModelData, most: int = COARSE_VALUES, highlight=None) -> ModelData:
    """At most `most` pixel-images of `data` (of each view's pixels, for data grouped by
    view): where `highlight` (a model's, `(weight, score)` per pixel and light from the
    terms) names one, the pixels of highest score, a quarter of them as in the start's
    subsample (`START_HIGHLIGHT_PIXELS` of `START_PIXELS`), so that a sharp highlight that
    only a few pixels show is in it; and every `k`-th of the rest, the least `k` that fits.
    `data` itself where it holds no more."""
    pixels = data.observed.shape[-2]
    rows = values(data) // max(pixels, 1)  # images (of every view)
    kept = max(most // max(rows, 1), 1)
    if kept >= pixels:
        return data
    lobe = None if highlight is None else highlight(data.terms)
    top = 0 if lobe is None else kept * START_HIGHLIGHT_PIXELS // START_PIXELS
    even = jnp.arange(0, pixels, -(-pixels // (kept - top)))
    if top:
        weight, score = lobe
        seen = jnp.any(data.weight > 0, axis=(-3, -1))
        base = jnp.where(seen, jnp.max(jnp.where(weight > 0, score, -jnp.inf), axis=-1),
                         -jnp.inf)
        brightest = jax.lax.top_k(base, top)[1]
        index = jnp.concatenate([brightest, jnp.broadcast_to(even.astype(brightest.dtype), (
            *base.shape[:-1], even.size))], axis=-1)
        # a pixel both among the brightest and on the stride counts once
        again = jnp.zeros(base.shape, bool)
        again = (jax.vmap(lambda a, i: a.at[i].set(True))(again, brightest) if data.views
                 else again.at[brightest].set(True))[..., even]
        keep = jnp.concatenate([jnp.ones_like(brightest, bool), ~again], axis=-1)
    else:
        index = jnp.broadcast_to(even, (*data.observed.shape[:-3], even.size))
        keep = jnp.ones(index.shape, bool)
    arrays, static = eqx.partition(data.terms, eqx.is_array)

    def rows_of(terms, observed, weight, index, keep):
        return (jax.tree_util.tree_map(lambda a: a[index], terms), observed[:, index],
                weight[:, index] * keep[None, :, None].astype(weight.dtype))

    pick = jax.vmap(rows_of) if data.views else rows_of
    terms, observed, weight = pick(arrays, data.observed, data.weight, index, keep)
    return eqx.tree_at(lambda d: (d.terms, d.observed, d.weight), data,
                       (eqx.combine(terms, static), observed, weight))


def best_start(starts, start_data, solver, max_steps: int, normal_fn, bounds,
               coarse_values: int = COARSE_VALUES, highlight=None, project=None):
    """`(phi, refined)`: of `starts` `(S, p)`, the one whose refinement has the least loss on
    the coarse subsample of `start_data` (`coarse`: at most `coarse_values` pixel-images,
    the brightest by the model's `highlight` among them), refined on `start_data`; and how
    many starts were refined. Each refinement is by `solver`, for at most
    `refine_steps(start_data, max_steps)` steps (traced: call it inside a jitted solve).
    `project`: a `phongfit._project.Projected` of the intensities, with which the race
    solves for the material alone."""
    thin = coarse(start_data, coarse_values, highlight)
    steps = refine_steps(start_data, max_steps)
    phi, refined = _race(starts, thin, solver, steps, normal_fn, bounds, project)
    if thin is not start_data:
        phi, _, _ = solve_from(phi, start_data, solver, max_steps=steps, normal_fn=normal_fn,
                               bounds=bounds)
    return phi, refined


def _race(starts, data, solver, max_steps: int, normal_fn, bounds, project=None):
    """`(phi, refined)`: the refined start with the least loss on `data`, and how many were
    refined (the rest are not, once one is exact). With `project`, each start's material
    is refined with the intensities that fit best at each of its points."""
    loss = lambda phi: normal_fn(phi, data)[2]  # noqa: E731
    exact = EXACT**2 * weighted_energy(data)[0]
    first = jnp.argsort(jax.lax.map(loss, starts))
    none = jnp.asarray(jnp.inf, data.observed.dtype)

    def refine(best, start):
        def run(start):
            if project is None:
                phi, _, _ = solve_from(start, data, solver, max_steps=max_steps,
                                       normal_fn=normal_fn, bounds=bounds)
            else:
                phi, _, _ = solve_from(start, project.reduced(data, start), solver,
                                       max_steps=max_steps, normal_fn=project, bounds=bounds)
                phi = project.best(phi, data)[0]
            return phi, loss(phi).astype(none.dtype)

        skip = best <= exact
        phi, ssr = jax.lax.cond(skip, lambda s: (s, none), run, start)
        return jnp.minimum(best, jnp.where(jnp.isfinite(ssr), ssr, none)), (phi, ssr, ~skip)

    _, (phis, ssr, ran) = jax.lax.scan(refine, none, starts[first])
    return phis[jnp.argmin(jnp.where(jnp.isfinite(ssr), ssr, jnp.inf))], jnp.sum(ran)
