"""What a fit reads (`ModelData`), and the light slots that keep its cost linear in the
lights that are on: image i sees only the lights `slots[i]` (padded with weight 0), so every
per-image quantity has `L` = the most lights on in one image, not all `M` lights. A
multi-view fit's data is grouped by view (`ModelData.views`), so that its cost is linear in
each image's own view's pixels, not in every view's."""

from __future__ import annotations

import dataclasses

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ._custom_types import LightsOn, Observed, ParamVector, Weight

CHUNK = 16384  # pixels per block when a pass over the pixels is made block by block


class ModelData(eqx.Module):
    """Everything a fit reads, with the known/free pattern of the parameters.

    - `terms`: the model's per-pixel, per-light geometric terms (`ShadingGeometry` for the
      Phong family), pixels first.
    - `observed[i, p, c]`: linear observed values at the terms' pixels.
    - `weight[i, p, c]`: least-squares weight of each value (0 leaves it out); its last
      axis has length 1 where every channel of a pixel has the same weight, which makes the
      Gram matrices three times cheaper.
    - `lights_on[i, k]`: 1 where light k is on in image i.
    - `slots[i, j]`, `slot_weight[i, j]`: the lights on in image i and their `lights_on`
      values (`light_slots`); padding has weight 0.
    - `known`: the physical parameter vector; entries that are free hold a placeholder.
    - `free`: which entries of the parameter vector are fitted (static).
    - `tie`, `tie_ratio`: entries that follow another (light intensities known only
      relative to one another): entry j with `tie[j] = a >= 0` is `tie_ratio[j] * phi[a]`.
      Empty `tie`: none.
    - `views`: True where the data is grouped by view (a multi-view fit): then `terms`,
      `observed`, `weight`, `lights_on`, `slots` and `slot_weight` have a leading axis of
      views, each view's entry holding its own pixels (padded to the most of any view, at
      weight 0) and its own images (padded to the most of any view, with no light on), so
      that a view's images are never read at another view's pixels. Every quantity summed
      over images and pixels is the sum over the views of each view's (`sum_views`).
    """

    terms: object
    observed: Observed
    weight: Weight
    lights_on: LightsOn
    slots: jax.Array
    slot_weight: jax.Array
    known: ParamVector
    free: tuple[bool, ...] = eqx.field(static=True)
    tie_ratio: jax.Array | None = None
    tie: tuple[int, ...] = eqx.field(static=True, default=())
    views: bool = eqx.field(static=True, default=False)

    @property
    def num_lights(self) -> int:
        return self.lights_on.shape[-1]

    @property
    def image_lights(self):
        """`lights_on` with one row per image (over every view, padding images included,
        which have no light on)."""
        return self.lights_on.reshape(-1, self.num_lights)

    @property
    def pixel_axis(self) -> int:
        """The pixel axis of the terms' leaves (that of `observed` and `weight` is -2)."""
        return 1 if self.views else 0

    @property
    def geometry(self):
        """The terms, by the name the Phong family's code gives them."""
        return self.terms


@eqx.filter_jit
def weighted_energy(data: ModelData):
    """`(sum of weight * observed^2, sum of the weights over every value)`, fused by XLA
    into one pass (eager, each product would be an array the size of the observations)."""
    if data.weight.shape[-1] == 1:  # one weight per pixel and image (no broadcast made)
        squares = jnp.sum(data.observed**2, axis=-1, keepdims=True)
        return jnp.sum(data.weight * squares), data.observed.shape[-1] * jnp.sum(data.weight)
    return jnp.sum(data.weight * data.observed**2), jnp.sum(data.weight)


_PER_VIEW = ("terms", "observed", "weight", "lights_on", "slots", "slot_weight")


def per_view(fn, data: ModelData):
    """`fn(data)`; for data grouped by view (`ModelData.views`), `fn` of each view's data
    (ungrouped: its pixels and images only), stacked on a leading axis of views, one view
    at a time (`lax.map`), so that a pass holds one view's intermediates."""
    if not data.views:
        return fn(data)
    arrays, static = eqx.partition(data.terms, eqx.is_array)
    parts = (arrays, *(getattr(data, name) for name in _PER_VIEW[1:]))

    def one(view):
        fields = dict(zip(_PER_VIEW, view))
        fields["terms"] = eqx.combine(fields["terms"], static)
        return fn(dataclasses.replace(data, **fields, views=False))

    return jax.lax.map(one, parts)


def sum_views(fn, data: ModelData):
    """`fn(data)`, a pytree of arrays that are sums over images and pixels; for data
    grouped by view, the sum over the views of each view's (`per_view`), as one reduction."""
    out = per_view(fn, data)
    if not data.views:
        return out
    return jax.tree_util.tree_map(lambda a: jnp.sum(a, axis=0), out)


def flat_views(data: ModelData) -> ModelData:
    """Data grouped by view as one pixel list over every view (the views' pixels one after
    another) with every image of every view (padding images included), each image's values
    at the other views' pixels left out (weight 0): what code that reads one pixel list
    (a model's `starts`) takes. Its size is images x all views' pixels: for the start's
    subsample only. Ungrouped data as it is."""
    if not data.views:
        return data
    views, images, pixels = data.observed.shape[:3]
    own = jnp.eye(views, dtype=data.observed.dtype)

    def spread(a):  # (V, J, Q, C) -> (V J, V Q, C), zero off each image's own view
        out = jnp.einsum("vjqc,vw->vjwqc", a, own.astype(a.dtype))
        return out.reshape(views * images, views * pixels, a.shape[-1])

    arrays, static = eqx.partition(data.terms, eqx.is_array)
    terms = eqx.combine(jax.tree_util.tree_map(
        lambda a: a.reshape(views * pixels, *a.shape[2:]), arrays), static)
    rows = lambda a: a.reshape(views * images, *a.shape[2:])  # noqa: E731
    return dataclasses.replace(data, terms=terms, observed=spread(data.observed),
                               weight=spread(data.weight), lights_on=rows(data.lights_on),
                               slots=rows(data.slots), slot_weight=rows(data.slot_weight),
                               views=False)


def block_count(size: int, chunk: int | None = None) -> int:
    """How many blocks of at most `chunk` (default `CHUNK`) a list of `size` pixels is cut
    into: the fewest that divide it evenly."""
    count = max(-(-size // (chunk or CHUNK)), 1)
    while size % count:
        count += 1
    return count


def _each_block(fn, size: int, operands, chunk: int | None):
    """`fn` of each block of `sum_blocks`, stacked on a leading axis of blocks; None where
    the pixels are one block."""
    count = block_count(size, chunk)
    if count == 1:
        return None
    width = size // count

    def cut(start, tree, axis):
        return jax.tree_util.tree_map(
            lambda a: jax.lax.dynamic_slice_in_dim(a, start, width, axis)
            if a.shape[axis] == size else a, tree)

    def block(i):
        return fn(*(cut(i * width, tree, axis) for tree, axis in operands))

    return jax.lax.map(block, jnp.arange(count))


def sum_blocks(fn, size: int, *operands, chunk: int | None = None):
    """The sum over the blocks of a list of `size` pixels (at most `chunk`, default `CHUNK`,
    each: `block_count`) of `fn(*blocks)`, a pytree of arrays, so that a pass over the pixels
    holds one block's intermediates. Each operand is `(pytree, axis)`, its leaves' pixel
    axis; each block is cut from them in place (`dynamic_slice`, no copy of the data), and a
    leaf whose axis is not `size` long is passed whole. The blocks' results are summed as one
    reduction (`jnp.sum` over the stacked blocks), not one after another, so that rounding
    does not grow with the number of blocks."""
    stacked = _each_block(fn, size, operands, chunk)
    if stacked is None:
        return fn(*(tree for tree, _ in operands))
    return jax.tree_util.tree_map(lambda a: jnp.sum(a, axis=0), stacked)


def map_blocks(fn, size: int, *operands, chunk: int | None = None):
    """`fn` over the pixels block by block, as `sum_blocks` cuts them, for an `fn` whose
    every result has the block's pixels as its leading axis: the blocks' results joined
    along it, as `fn` of every pixel would give them, holding one block's intermediates."""
    stacked = _each_block(fn, size, operands, chunk)
    if stacked is None:
        return fn(*(tree for tree, _ in operands))
    return jax.tree_util.tree_map(lambda a: a.reshape(-1, *a.shape[2:]), stacked)


def _tied(data: ModelData):
    tie = np.asarray(data.tie)
    tied = np.flatnonzero(tie >= 0)
    return tied, tie[tied]


def moving(data: ModelData) -> np.ndarray:
    """Entries that change in a fit: the free ones and those tied to them."""
    return np.asarray(data.free) | (np.asarray(data.tie, int) >= 0 if data.tie else False)


def tie_up(phi, data: ModelData):
    """`phi` with every tied entry set from the entry it follows (data without a `tie`
    field, such as the textured fit's, has none)."""
    if not getattr(data, "tie", ()):
        return phi
    tied, anchor = _tied(data)
    return phi.at[tied].set(phi[anchor] * data.tie_ratio[tied].astype(phi.dtype))


def fold_ties(jtj, jtr, data: ModelData):
    """`(T^T J^T J T, T^T J^T r)` with T = d phi / d (the entries that move on their own):
    the normal equations of the tied problem, tied rows and columns 0."""
    if not data.tie:
        return jtj, jtr
    tied, anchor = _tied(data)
    size = jtr.shape[0]
    chain = jnp.eye(size, dtype=jtr.dtype).at[tied, tied].set(0)
    chain = chain.at[tied, anchor].set(data.tie_ratio[tied].astype(jtr.dtype))
    return chain.T @ jtj @ chain, chain.T @ jtr


def spread_ties(covariance: np.ndarray, tie, tie_ratio) -> np.ndarray:
    """The covariance of every entry, tied ones included (T C T^T), from that of the
    entries that move on their own."""
    tie = np.asarray(tie)
    if not tie.size:
        return covariance
    chain = np.eye(tie.size)
    tied = np.flatnonzero(tie >= 0)
    chain[tied, tied] = 0
    chain[tied, tie[tied]] = np.asarray(tie_ratio)[tied]
    out = chain @ np.where(np.isinf(covariance), 0, covariance) @ chain.T
    undetermined = np.isinf(np.diag(covariance)) @ (chain.T != 0) > 0
    out[undetermined, :] = np.inf
    out[:, undetermined] = np.inf
    return out


def light_slots(lights_on: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """`(slots, weight)`, each `(images, L)`: per image the indices of the lights on (in
    order) and their values, padded with light 0 at weight 0; L >= 1 is the most lights on
    in any one image."""
    lights_on = np.asarray(lights_on)
    on = lights_on != 0
    width = max(1, int(on.sum(axis=1).max(initial=0)))
    slots = np.zeros((lights_on.shape[0], width), np.int32)
    weight = np.zeros((lights_on.shape[0], width))
    for i, row in enumerate(on):
        lit = np.flatnonzero(row)
        slots[i, : lit.size] = lit
        weight[i, : lit.size] = lights_on[i, lit]
    return slots, weight
