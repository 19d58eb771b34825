"""Choosing among a model's starts: each refined on a coarse subsample, the best kept and
refined on the start's subsample (where that is a small part of the pixels: `refines`).

The starts are refined one after another (`lax.scan`, not `vmap`: a vmapped solve runs every
start for the slowest one's steps), best first by their loss as they stand. Once a refined
start fits exactly (a loss within `EXACT` of the data's RMS, as `_simpler.is_exact` judges a
fit), no other start can do better than it by more than what the data resolve, and the rest
are not refined: on noise-free images a closed-form start (GGX's Fresnel start) is exact
where the grid's starts each crawl hundreds of steps into poorer basins. On data with noise no
start is exact and every one is refined, but a start is given up where the least loss of
the Gauss-Newton model at a point of its solve lies over `HOPELESS` times the best loss of
the starts before it (the hopeless stop, `phongfit._lookahead.RaceLM`): on experiment 11's
noisy 1-image GGX problem of three lights the last of five starts crawled 352 evaluations at
4500 times the best loss, most of the race, and is now given up after 10 (experiment 33).

That race runs on a coarse subsample of the start's (`coarse`): at most `COARSE_VALUES`
pixel-images, a quarter of them its brightest by the model's highlight score (a sharp
highlight shows in few pixels) and every `k`-th of the rest. Each start needs about as many
steps there as on the whole subsample (a step moves along the same landscape, sampled more
thinly), and each step costs the pixels it reads. The winner is then refined on the whole
start's subsample, from near its optimum there, where that subsample is a small part of the
pixels (else the solve on every pixel goes on from the winner: `refines`). On experiment
22's 30 noisy 16-image problems GGX's fits took 55.3 s in all against 241.5 s with the
starts raced on the whole subsample, Strauss's 17.6 s against 46.6 s, every one to the same
optimum both ways. The starts search their shape parameter on it too (`_search`).

For a model linear in its lights (GGX, Strauss) the race solves for the material alone, the
intensities that fit best at each of its points found by a linear solve (`project`:
`phongfit._project`). Over every parameter, a fit of many lights paid for each step's dense
algebra (the compressed residual's factor and optimistix's QR decomposition of the damped
step, p^3 with three parameters per light) far more than for the coarse subsample's pixels,
and GGX's starts crawled for hundreds of steps along the ridge of the intensities against
the base colour, which the projection removes.

A start heading for a bound of a unit-range parameter (a dielectric's metallic = 0) crawled
toward it for hundreds of steps on the logistic map (`phongfit._lookahead`); the race's solve
stops near the bound (the bound stop, within `RACE_ZONE` of it), holds those parameters there
and solves the rest, and keeps that where the bound is the optimum (`_settled`).

Since the race finds the best intensities at each of its points, a start's own intensities
do not matter there; with more than `START_LIGHTS` lights on, the starts are made from the
images of a few lights (`start_lights`, `starts_of`), whose linear fits are small, and each
start's intensities are then the best ones for its material over every image.
"""

from __future__ import annotations

import dataclasses

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._data import ModelData, flat_views, weighted_energy
from .._lookahead import HOPELESS, NEAR_BOUND, bound_stopping
from .._solve import holds, solve_from, solve_normals
from ._observe import START_HIGHLIGHT_PIXELS, START_PIXELS, START_VALUES
from ._simpler import EXACT

# Steps for refining each start: up to 4x max_steps where the subsample is small (a smooth or
# rough metal can take hundreds along the ridge of metallic against base colour, and a start
# in a poor basin as many: the best start is only known at the end; on experiment 10's Strauss
# seed 72 the winner sat 52x above another start's loss for 150 steps before falling to the
# optimum, so no start is stopped on its loss alone, only where the Gauss-Newton model's floor
# lies far above the best: the hopeless stop, `phongfit._lookahead.RaceLM`), but no more than
# REFINE_WORK pixel-image-steps, so that a start in a poor basin (a metal start on a
# dielectric crawled 1167 steps on 96 images) cannot cost more than a few fits; never fewer
# than REFINE_STEPS.
REFINE_MULTIPLE = 4
REFINE_STEPS = 512
REFINE_WORK = REFINE_STEPS * START_VALUES
# The winner of the race is refined on the start's subsample only where every pixel holds
# more than this many times its pixel-images. Where the subsample is most of the pixels (a
# small image: 8192 of a 128² sphere's 12.9k), that refinement is the solve on every pixel
# done twice, at nearly its cost and with a second copy of the model's pass to compile: the
# solve on every pixel goes on from the race's winner instead (experiment 35).
REFINE_OVER = 2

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


def refines(data: ModelData, start_data: ModelData) -> bool:
    """Whether the race's winner is refined on `start_data` before the solve on every pixel
    of `data` (static: from their shapes; `REFINE_OVER`)."""
    return values(data) > REFINE_OVER * values(start_data)


def best_start(starts, start_data, solver, max_steps: int, normal_fn, bounds,
               coarse_values: int = COARSE_VALUES, highlight=None, project=None,
               refine: bool = True):
    """`(phi, refined)`: of `starts` `(S, p)`, the one whose refinement has the least loss on
    the coarse subsample of `start_data` (`coarse`: at most `coarse_values` pixel-images,
    the brightest by the model's `highlight` among them), refined on `start_data` where
    `refine` (`refines`); and how many starts were refined. Each refinement is by
    `solver`, for at most `refine_steps(start_data, max_steps)` steps (traced: call it
    inside a jitted solve). `project`: a `phongfit._project.Projected` of the intensities,
    with which the race solves for the material alone."""
    thin = coarse(start_data, coarse_values, highlight)
    steps = refine_steps(start_data, max_steps)
    phi, refined = _race(starts, thin, solver, steps, normal_fn, bounds, project)
    if refine and thin is not start_data:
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
            # a start whose Gauss-Newton floor lies far above `best` is given up (RaceLM)
            race = bound_stopping(solver, HOPELESS * best)
            phi, ssr = _settled(start, data, race, max_steps, normal_fn, bounds, project)
            return phi, ssr.astype(none.dtype)

        skip = best <= exact
        phi, ssr = jax.lax.cond(skip, lambda s: (s, none), run, start)
        return jnp.minimum(best, jnp.where(jnp.isfinite(ssr), ssr, none)), (phi, ssr, ~skip)

    _, (phis, ssr, ran) = jax.lax.scan(refine, none, starts[first])
    return phis[jnp.argmin(jnp.where(jnp.isfinite(ssr), ssr, jnp.inf))], jnp.sum(ran)


def _settled(start, data, solver, max_steps: int, normal_fn, bounds, project=None):
    """`(phi, loss(phi))`: `start` refined by `solver` (its bound stop: `phongfit._lookahead`);
    with `project`, its material alone, with the intensities that fit best at each of its
    points, and then the best ones at its end.

    The first solve stops where unit-range parameters within `RACE_ZONE` of a bound of their
    range head past it; those that the Gauss-Newton step at its end takes past their bound
    (`_crossing`) are then put at the bound and the rest solved again with them held there.
    That end is kept where the bound is the optimum there (the Gauss-Newton step with them
    free again takes none back inside: `_crossing` again) and it fits at least as well.
    Else the race goes on as before it looked that wide: the free solve goes on from the
    first one's end, stopping within `NEAR_BOUND` of a bound, whose parameters are held
    there in turn where that fits at least as well; else that solve's own end is kept, from
    which the refinement after the race goes on. (The solves are one in the program, a loop
    of rounds, not several solves to compile.)

    Each round reads the loss and normal equations at the ends before it from the solves
    that reached them (`solve_normals`: those of their last point accepted), so that the
    model's normal equations are compiled in the race's solve alone, not again for each
    round's end (GGX's 1-image program held them in 13 places before, 10 now)."""
    reduced = data if project is None else project.reduced(data, start)
    fn = normal_fn if project is None else project
    best = (lambda phi: phi) if project is None else (lambda phi: project.best(phi, data)[0])
    unit = np.asarray(bounds.unit) & np.asarray(reduced.free)
    if not unit.any() or not holds(solver):  # nothing to hold (the Phong family), or no way
        # to hold it (Gauss-Newton's and dogleg's steps are singular with an entry held)
        phi, _, _, (_, _, ssr) = solve_normals(start, reduced, solver, max_steps=max_steps,
                                               normal_fn=fn, bounds=bounds)
        return best(phi), ssr

    def near(phi, zone):
        return jnp.asarray(unit) & (jnp.minimum(phi, 1 - phi) < zone)

    floor = solver.rtol**2 * weighted_energy(data)[0]
    fits = lambda ssr, than: ssr <= than * (1 + 1e-6) + floor  # noqa: E731
    # Rounds 0-3 solve: 0 the wide solve, 1 its hold, 2 the solve on from round 0's end, 3
    # its hold. Rounds 1-4 first judge the previous round's end, from its solve's loss and
    # normal equations: after rounds 0 and 1 the Gauss-Newton step there (`_crossing`).
    def round_(i, state):
        ends, (jtjs, jtrs, ssr), heading, kept = state
        before = jnp.clip(i - 1, 0, 3)
        last, at = ends[before], ssr[before]
        tight = near(ends[2], NEAR_BOUND) & ~kept[0]
        needed = jnp.select([i == 1, i == 2, i == 3], [jnp.any(near(ends[0], RACE_ZONE)),
                                                      jnp.any(heading), jnp.any(tight)],
                            (i == 4) & jnp.any(tight))
        crossing = jax.lax.cond(
            ((i == 1) | (i == 2)) & needed,
            lambda: _crossing(last, jtjs[before], jtrs[before], reduced,
                              near(last, RACE_ZONE)),
            lambda: jnp.zeros_like(heading))
        heading = jnp.where(i == 1, crossing, heading)
        kept = kept.at[0].set(jnp.where(i == 2, needed & fits(at, ssr[0])
                                        & ~jnp.any(heading & ~crossing), kept[0]))
        kept = kept.at[1].set((i == 4) & needed & fits(at, ssr[2]))
        held = jnp.where(i == 1, heading, jnp.where(i == 3, tight, False))
        phi0 = jnp.select([i == 0, i == 2], [start, ends[0]],
                          jnp.where(held, jnp.round(last), last))
        run = jnp.select([i == 0, i == 2, i == 4], [True, jnp.any(heading) & ~kept[0], False],
                         jnp.any(held))
        copied = jnp.where(i == 2, 0, before)  # the end a round that does not run keeps

        def solve():
            end, _, _, normals = solve_normals(
                phi0, reduced, solver, max_steps=max_steps, normal_fn=fn, bounds=bounds,
                held=held, zone=jnp.where(i == 0, RACE_ZONE, NEAR_BOUND))
            return end, normals

        end, normals = jax.lax.cond(run, solve, lambda: (
            ends[copied], (jtjs[copied], jtrs[copied], ssr[copied])))
        slot = jnp.minimum(i, 3)
        return (ends.at[slot].set(end), tuple(whole.at[slot].set(part) for whole, part in zip(
            (jtjs, jtrs, ssr), normals)), heading, kept)

    size = start.shape[0]
    state = (jnp.broadcast_to(start, (4, size)),
             (jnp.zeros((4, size, size), start.dtype), jnp.zeros((4, size), start.dtype),
              jnp.zeros(4, start.dtype)),
             jnp.zeros(start.shape, bool), jnp.zeros(2, bool))
    ends, (_, _, ssr), _, kept = jax.lax.fori_loop(0, 5, round_, state)
    # the wide hold; else round 3's hold where it fits as well; else round 2's end
    chosen = jnp.where(kept[0], 1, jnp.where(kept[1], 3, 2))
    return best(ends[chosen]), ssr[chosen]


# The race's first solve of each start stops where unit-range parameters this near a bound of
# their range head past it (`_settled`), rather than `NEAR_BOUND`: on the logistic map the
# trust region holds the steps toward a bound at a few hundredths in theta, and on experiment
# 11's 128-image Strauss problem with metalness 0 three of its four starts crawled from
# metalness 0.1 to 0.001 for 100-130 evaluations each.
RACE_ZONE = 0.1


def _crossing(phi, jtj, jtr, data, near):
    """The `near` entries (unit-range, each near a bound) that the Gauss-Newton step at
    `phi` of every free entry of `data`, from its normal equations `jtj`, `jtr` there (over
    the physical parameters), takes past their nearer bound. At a point held at a bound, with
    the rest at their optimum given it, an entry that the step takes back inside has a
    gradient that fails the Karush-Kuhn-Tucker condition of the bound; one that it takes
    past the bound (or holds at it) satisfies it."""
    free = np.flatnonzero(np.asarray(data.free))
    step = -jnp.linalg.lstsq(jtj[free][:, free], jtr[free])[0]
    moved = phi.at[free].add(step)
    return near & jnp.where(phi < 0.5, moved <= 0, moved >= 1)


# The most lights a start's linear fits see. GGX's and Strauss's starts solve linear
# least-squares problems over every light (1 + 3M unknowns per channel for GGX), each by the
# eigen-decomposition of a (1 + 3M)^2 Gram matrix: at 128 lights, 54 ms for a fit and about
# 4 s for the hundred fits of GGX's starts, half of a 128-image fit. Where the race solves
# for the material alone (`phongfit._project`), a start's intensities do not matter (each
# point of the race has the best ones for its material), so with more lights than this the
# starts are made from the images of a few lights only (`start_lights`), and each start's
# intensities are then the best ones for its material over every image (`starts_of`).
START_LIGHTS = 16


def start_lights(model, lights_on, free, ties, views) -> tuple | None:
    """`(images, lights)` (tuples of indices, static) whose data the starts are made from,
    or None for every image: where the race projects the intensities out (a `lights_linear`
    model with free intensities and a free material; images of one view, no tied
    intensities) and more than `START_LIGHTS` lights are on in the images. First the images
    of lights whose intensity is known (they set the scale of the others), then images
    spread evenly over the list, each with all its lights, while at most `START_LIGHTS` are
    on in them."""
    on = np.asarray(lights_on) != 0
    num_lights = on.shape[1]
    il = np.asarray(free)[model.index("IL", num_lights)]
    material = np.asarray(free).copy()
    material[model.index("IL", num_lights)] = False
    material[model.index("Ia", num_lights)] = False
    if (not model.lights_linear or views is not None or np.any(np.asarray(ties[0]) >= 0)
            or not il.any() or not material.any()
            or np.count_nonzero(on.any(axis=0)) <= START_LIGHTS):
        return None
    count = on.shape[0]
    known_light = on & ~il.all(axis=1)[None, :]
    order = [i for i in range(count) if known_light[i].any()] + _spread(count)
    images, lights = [], np.zeros(num_lights, bool)
    for i in order:
        if i in images or not on[i].any():
            continue
        union = lights | on[i]
        if np.count_nonzero(union) <= START_LIGHTS:
            images.append(i)
            lights = union
    if not images:
        return None
    return tuple(sorted(int(i) for i in images)), tuple(int(k) for k in np.flatnonzero(lights))


def _spread(count: int) -> list[int]:
    """0..count-1 in the order that halves the gaps (0, the last, the middle, the quarters,
    ...): any first n of them spread evenly over the list."""
    order, parts = [0, count - 1] if count > 1 else [0], [(0, count - 1)]
    while parts:
        low, high = parts.pop(0)
        if high - low >= 2:
            middle = (low + high) // 2
            order.append(middle)
            parts += [(low, middle), (middle, high)]
    return order


def starts_of(model, data: ModelData, few, project):
    """The model's starts `(S, p)` on `data` (its start's subsample): from every image
    (`few` None), or from the images and lights `few` (`start_lights`), each start's
    material with the intensities that fit it best over every image (`project.best`)."""
    if few is None:
        return model.starts(flat_views(data), _search(model, data))
    images, lights = (np.asarray(part) for part in few)
    layout = _layout(model, lights, data.num_lights)
    inverse = np.zeros(data.num_lights, np.int32)
    inverse[lights] = np.arange(lights.size)
    slots = data.slots[images]
    some = dataclasses.replace(
        data, terms=model.light_terms(data.terms, jnp.asarray(lights)),
        observed=data.observed[images], weight=data.weight[images],
        lights_on=data.lights_on[images][:, lights], slots=jnp.asarray(inverse)[slots],
        slot_weight=data.slot_weight[images], known=data.known[layout],
        free=tuple(bool(f) for f in np.asarray(data.free)[layout]))
    starts = model.starts(some, _search(model, some))
    il = model.index("IL", data.num_lights)
    rest = np.setdiff1d(il[np.setdiff1d(np.arange(data.num_lights), lights)].ravel(),
                        np.flatnonzero(~np.asarray(data.free)))

    def widen(start):
        phi = data.known.at[layout].set(start)
        # the other lights' intensities at the mean of those fitted, from which the
        # projection's linear solve finds the best ones
        phi = phi.at[rest].set(jnp.mean(start[model.index("IL", lights.size)]))
        return project.best(phi, data)[0]

    return jax.lax.map(widen, starts)


def _search(model, data: ModelData) -> ModelData:
    """The coarse subsample of `data`, on which a model's starts search their shape
    parameters (`model.starts`): each trial is a linear fit, whose cost is its pixels'
    (experiment 36: the same optima on its problems, most fits of 1-8 images faster)."""
    return flat_views(coarse(data, COARSE_VALUES, model.highlight))


def _layout(model, lights: np.ndarray, num_lights: int) -> np.ndarray:
    """Per entry of the flat vector over the lights `lights` only, the entry of the flat
    vector over all `num_lights` that it is."""
    out = np.zeros(model.size(lights.size), int)
    for field in model.fields():
        where = model.index(field, num_lights)
        if field == "IL":
            where = where[lights]
        out[model.index(field, lights.size).ravel()] = np.asarray(where).ravel()
    return out
