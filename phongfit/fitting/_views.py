"""A multi-view fit's data, grouped by view (`ModelData.views`): per view its own masked
pixels and its own images only, so that the data, and every pass over it, is linear in each
image's own view's pixels (not every view's)."""

from __future__ import annotations

import dataclasses

import jax
import numpy as np

from .._data import ModelData
from .._errors import InputError
from .._geometry import padded_size
from .._params import to_device
from ._observe import (
    _data,
    _take_terms,
    _terms,
    as_images,
    donated,
    model_data,
    observations,
    pixel_count,
    saturation_levels,
    some_usable,
    start_rows,
)


def fit_data(model, scene, images, lights_on, values, free, usable, saturation, ties=None,
             views=None, *, donate: bool = False):
    """`model_data`, or for a multi-view scene's images with their `views` (per image the
    view it was taken from) `view_data`."""
    if views is None:
        return model_data(model, scene, images, lights_on, values, free, usable, saturation,
                          ties, donate=donate)
    return view_data(model, scene, images, views, lights_on, values, free, usable,
                     saturation, ties, donate=donate)


def checked_views(views, count: int, scene) -> list[int]:
    """`views` as a list, after checking it holds one view index of `scene` per image."""
    views = list(views)
    if len(views) != count or not all(
            isinstance(v, int | np.integer) and not isinstance(v, bool)
            and 0 <= v < scene.num_views for v in views):
        raise InputError(f"expected one view index from 0 to {scene.num_views - 1} per image "
                         f"({count}), got {views!r}", field="views")
    return [int(v) for v in views]


def view_images(images, scene, views) -> list[np.ndarray]:
    """Per image of a multi-view scene, its view's block `(h, w, 3)`: an image of its view's
    shape as it is, one of the stacked frame's cropped (`Scene.crop`)."""
    views = checked_views(views, len(images), scene)
    out = []
    for i, (image, view) in enumerate(zip(images, views)):
        shape = tuple(scene.view_shape(view))
        if np.shape(image)[:2] == tuple(scene.gbuffer.shape):
            image = scene.crop(np.asarray(image), view)
        if np.shape(image)[:2] != shape:
            raise InputError(f"image {i} has shape {np.shape(image)}; its view ({view}) is "
                             f"{shape[0]}x{shape[1]} and the stacked frame "
                             f"{scene.gbuffer.shape[0]}x{scene.gbuffer.shape[1]}",
                             field=f"images[{i}]")
        out.append(as_images([image], shape)[0])
    return out


def view_pixels(scene, view: int, local: np.ndarray) -> np.ndarray:
    """The flat indices, in the stacked frame, of view `view`'s own flat pixels `local`."""
    row, _, width = scene.views[view]
    return (row + local // width) * scene.gbuffer.shape[1] + local % width


def view_data(model, scene, images, views, lights_on, values, free, usable, saturation,
              ties=None, *, donate: bool = False):
    """`model_data` for the images of a multi-view scene, grouped by view
    (`ModelData.views`): per view its masked pixels and its images only, so that the
    data, and every pass over it, is linear in each image's own view's pixels. The start's
    subsample is chosen as `model_data`'s, from the pixels of every view (at most
    `START_VALUES` pixel-images over all the images), and grouped by view too: a model's
    `starts` read it as one pixel list (`phongfit._data.flat_views`), and the refinement
    of each start, many passes, at each image's own view's rows only. `donate`:
    `model_data`'s."""
    cropped = view_images(images, scene, views)
    take, valid, observed, weight, on, counts = _view_observations(scene, cropped, views,
                                                                   lights_on, usable,
                                                                   saturation)
    if donate:
        images.clear()
    del cropped
    groups, size = take.shape
    some_usable(weight)
    values_used = int(weight.sum()) * 3
    flat, base = _terms(model, scene, to_device(take.reshape(-1)),
                        to_device(valid.reshape(-1)))
    if donate:
        donated(scene, (flat, base))
    used = weight.any(axis=1).reshape(-1)
    chosen = start_rows(used, None if base is None else np.asarray(base), len(views))
    rows = np.flatnonzero(used) if chosen is None else chosen[0][chosen[1]]
    start_data = _grouped(_view_rows(rows, size, groups), flat, observed, weight, on, values,
                          free, ties)
    terms = jax.tree_util.tree_map(
        lambda a: a.reshape(groups, size, *a.shape[1:]) if isinstance(a, jax.Array) else a,
        flat)
    data = _by_view(terms, observed, weight, on, values, free, ties)
    return data, start_data, counts, values_used


def _view_observations(scene, images, views, lights_on, usable, saturation):
    """`(take, valid, observed, weight, on, counts)`, per view that has images (`(V, ...)`):
    its masked pixels (`take`, flat indices of the stacked frame, padded to the most of any
    view, `valid` False there) and its images' values, weights and lights on there (padded
    to the most images of any view); `counts` as `observations`'."""
    views = np.asarray(views, int)
    levels = saturation_levels(saturation, len(images))
    mask = np.asarray(scene.gbuffer.mask)
    groups = [v for v in range(scene.num_views) if np.any(views == v)]
    members = [np.flatnonzero(views == v) for v in groups]
    local = [np.flatnonzero(scene.crop(mask, v).reshape(-1)) for v in groups]
    size = pixel_count(max(index.size for index in local))
    depth = max(m.size for m in members)
    take = np.zeros((len(groups), size), np.int32)
    valid = np.arange(size)[None, :] < np.array([index.size for index in local])[:, None]
    observed = np.zeros((len(groups), depth, size, 3))
    weight = np.zeros((len(groups), depth, size), bool)
    on = np.zeros((len(groups), depth, lights_on.shape[1]))
    counts = dict.fromkeys(("used", "saturated", "nonfinite", "masked_out"), 0)
    for g, (view, chosen, index) in enumerate(zip(groups, members, local)):
        take[g, : index.size] = view_pixels(scene, view, index)
        rows = np.zeros(size, np.int64)
        rows[: index.size] = index
        if usable is None or np.ndim(usable) == 2:
            mine = None if usable is None else scene.crop(np.asarray(usable, bool), view)
        else:
            mine = np.stack([scene.crop(np.asarray(usable[i], bool), view) for i in chosen])
        got, kept, count = observations([images[i] for i in chosen], rows, valid[g], mine,
                                        list(levels[chosen]), check=False)
        observed[g, : chosen.size], weight[g, : chosen.size] = got, kept
        on[g, : chosen.size] = lights_on[chosen]
        counts = {key: counts[key] + count[key] for key in counts}
    return take, valid, observed, weight, on, counts


def _view_rows(rows: np.ndarray, size: int, count: int):
    """`(take, valid)` `(count, S)`: rows of the views' joined pixel list (view g's rows are
    g size to (g + 1) size), each view's own, padded to the most of any view (bucketed)."""
    group = rows // size
    width = padded_size(max(int(np.sum(group == g)) for g in range(count)))
    take = np.repeat(np.arange(count)[:, None] * size, width, axis=1)  # padding: a row of g
    valid = np.zeros((count, width), bool)
    for g in range(count):
        mine = rows[group == g]
        take[g, : mine.size], valid[g, : mine.size] = mine, True
    return take, valid


def _grouped(chosen, flat, observed, weight, on, values, free, ties) -> ModelData:
    """The data grouped by view at rows `chosen = (take, valid)` of the views' joined pixel
    list (`_view_rows`): per view its terms, and its images' values, there."""
    take, valid = chosen
    count, size = observed.shape[0], observed.shape[2]
    local = take - np.arange(count)[:, None] * size
    values_at = np.take_along_axis(observed, local[:, None, :, None], axis=2)
    weight_at = np.take_along_axis(weight, local[:, None, :], axis=2) & valid[:, None, :]
    terms = _take_terms(flat, to_device(take.reshape(-1)), to_device(valid.reshape(-1)))
    terms = jax.tree_util.tree_map(
        lambda a: a.reshape(*take.shape, *a.shape[1:]) if isinstance(a, jax.Array) else a,
        terms)
    return _by_view(terms, values_at, weight_at, on, values, free, ties)


def _by_view(terms, observed, weight, on, values, free, ties) -> ModelData:
    """`ModelData` grouped by view from its arrays: `observed` `(V, J, Q, 3)`, `weight`
    `(V, J, Q)`, `on` `(V, J, M)` (padding images with no light on)."""
    data = _data(terms, observed, weight[..., None], on.reshape(-1, on.shape[-1]), values,
                 free, ties)
    by_view = lambda a: a.reshape(*on.shape[:2], *a.shape[1:])  # noqa: E731
    return dataclasses.replace(data, lights_on=by_view(data.lights_on),
                               slots=by_view(data.slots),
                               slot_weight=by_view(data.slot_weight), views=True)

