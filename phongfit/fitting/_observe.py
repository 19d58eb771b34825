"""From images to what a fit reads: the observed values at the masked pixels, which of them
are usable (saturated and non-finite pixels are left out), the lights on in each image, and
the pixel subsample the start searches on."""

from __future__ import annotations

import dataclasses

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._data import CHUNK, ModelData, block_count, light_slots
from .._errors import InputError
from .._geometry import padded_size, shading_geometry, take_pixels
from .._render import lights_on_vector


def as_images(images, shape: tuple[int, int]) -> list[np.ndarray]:
    if isinstance(images, np.ndarray | jnp.ndarray) and np.ndim(images) in (2, 3):
        images = [images]
    out = []
    for i, image in enumerate(images):
        array = np.asarray(image)
        if array.dtype not in (np.float32, np.float64):  # float32 kept: no float64 copy
            array = array.astype(np.float64)
        if array.ndim == 2:
            array = np.repeat(array[..., None], 3, axis=-1)
        if array.ndim != 3 or array.shape[:2] != shape or array.shape[2] not in (1, 3, 4):
            raise InputError(f"image {i} has shape {array.shape}; the G-buffer is "
                             f"{shape[0]}x{shape[1]}, so expected ({shape[0]}, {shape[1]}, 3)",
                             field=f"images[{i}]")
        if array.shape[2] == 1:
            array = np.repeat(array, 3, axis=-1)
        out.append(array[..., :3])
    if not out:
        raise InputError("no observed image given", field="images")
    return out


def lights_per_image(lights, count: int, num_lights: int) -> np.ndarray:
    if lights is None:
        entries = [None] * count
    elif count == 1 and all(isinstance(k, int | np.integer) for k in lights):
        entries = [list(lights)]
    else:
        entries = list(lights)
    if len(entries) != count:
        raise InputError(f"expected one list of lights per image ({count}), got "
                         f"{len(entries)}", field="lights")
    rows = []
    for i, entry in enumerate(entries):
        try:
            rows.append(lights_on_vector(entry, num_lights))
        except InputError as error:
            raise InputError(error.message, field=f"images[{i}].lights") from None
    return np.stack(rows)


START_PIXELS = 8192
START_HIGHLIGHT_PIXELS = 2048
# With many images the subsample keeps fewer pixels, so that it holds at most this many
# pixel-images (8 images of START_PIXELS): a start costs the same for 8 images or 128, and
# every image's highlight is still among the subsample's brightest pixels.
START_VALUES = 8 * START_PIXELS


def phong_data(scene, images, lights_on, known_values, free, usable, saturation,
              model="phong"):
    """`(data, start_data, counts, values_used)`: the fit's data over every usable pixel, and
    the subsample the start searches h on."""
    geometry = shading_geometry(scene, model=model)
    observed, weight, counts = observations(images, np.asarray(geometry.index),
                                            np.asarray(geometry.valid), usable, saturation)
    data = _data(geometry, observed, weight, lights_on, known_values, free)
    return data, _start_data(data, weight.any(axis=0)), counts, int(weight.sum()) * 3


def observations(images, index, valid, usable, saturation, seen=None, *, check=True):
    """`(observed, weight, counts)` at the pixels `index` (`valid` False on padding):
    the values `(images, pixels, 3)` (0 where not finite), which pixels of which image are
    used, and how many were left out and why. A pixel with any channel saturated or
    non-finite is left out whole. `usable`, `seen`: `(H, W)` or per image `(n, H, W)`, the
    pixels to use, and (multi-view) those each image's view sees, which no count counts.
    `check`: raise where no pixel is usable."""
    observed = np.empty((len(images), len(index), 3))  # filled in place: no second copy
    for i, image in enumerate(images):
        if image.dtype == observed.dtype:
            np.take(image.reshape(-1, 3), index, axis=0, out=observed[i])
        else:  # float32 values, held exactly
            observed[i] = np.take(image.reshape(-1, 3), index, axis=0)
    at = lambda mask: np.asarray(mask).reshape(  # noqa: E731
        len(images) if np.ndim(mask) == 3 else 1, -1)[:, index]
    valid = valid[None, :] & (True if seen is None else at(seen))
    inside = valid & np.ones(observed.shape[:2], bool)
    if usable is not None:
        inside &= at(usable)
    finite = np.all(np.isfinite(observed), axis=-1)
    level = saturation_levels(saturation, len(images))[:, None, None]
    # In place (observed is this function's own copy): a non-finite value becomes 0, which
    # is below every level.
    np.copyto(observed, 0, where=~np.isfinite(observed))
    saturated = np.any(observed >= level, axis=-1)
    weight = inside & finite & ~saturated
    counts = {"used": int(weight.sum()), "saturated": int((saturated & inside).sum()),
              "nonfinite": int((~finite & inside).sum()),
              "masked_out": int((valid & ~inside).sum())}
    if check:
        some_usable(weight)
    return observed, weight, counts


def some_usable(weight) -> None:
    if not np.any(weight):
        raise InputError("no usable pixel: every masked pixel is saturated, non-finite or "
                         "masked out", field="images")


def saturation_levels(saturation, count: int) -> np.ndarray:
    """Per image, the linear level at or above which a value is saturated (inf: none), from
    one level, None, or a list with one of either per image."""
    if saturation is None or np.ndim(saturation) == 0:
        saturation = [saturation] * count
    if len(saturation) != count:
        raise InputError(f"expected one saturation level per image ({count}), got "
                         f"{len(saturation)}", field="saturation")
    levels = np.array([np.inf if s is None else s for s in saturation], float)
    if np.any(~(levels > 0)):
        raise InputError(f"saturation levels must be > 0, got {list(saturation)}",
                         field="saturation")
    return levels


def _start_data(data: ModelData, used: np.ndarray) -> ModelData:
    """The pixels the start searches h on: every pixel when there are few, else the
    brightest-highlight pixels (largest R.V) and an even sample of the rest."""
    geometry = data.geometry
    base = highlight_score(geometry.spec_weight, geometry.log_base)
    chosen = start_rows(used, np.asarray(base), data.observed.shape[0])
    if chosen is None:
        return data
    take, valid = chosen
    return _take(data, jnp.asarray(take), jnp.asarray(valid))


@jax.jit
def highlight_score(weight, score):
    """Per pixel, the highest `score` over the lights where `weight` > 0 (-inf where none),
    in one fused pass (the per-light arrays are pixels x lights)."""
    return jnp.max(jnp.where(weight > 0, score, -jnp.inf), axis=1)


@eqx.filter_jit
def _highlight_base(model, terms):
    """`highlight_score` of the model's `highlight`, inside one compiled function; None
    where the model names no highlight."""
    highlight = model.highlight(terms)
    return None if highlight is None else highlight_score(*highlight)


def start_rows(used: np.ndarray, base: np.ndarray | None, images: int = 1):
    """`(take, valid)`, rows of a pixel subsample padded to a bucketed size, or None where
    there are few pixels: the `START_HIGHLIGHT_PIXELS` of the highest lobe score `base`
    (per pixel, `highlight_score`; None: an even sample) and an even sample of the rest;
    both cut in proportion where `images` would make it more than `START_VALUES`
    pixel-images."""
    rows = np.flatnonzero(used)
    share = min(1.0, START_VALUES / (START_PIXELS * max(images, 1)))
    pixels, highlight = int(START_PIXELS * share), int(START_HIGHLIGHT_PIXELS * share)
    if rows.size <= pixels:
        return None
    base = np.full(used.size, -np.inf) if base is None else base
    top = np.argpartition(-base[rows], highlight)[:highlight]
    rest = np.setdiff1d(np.arange(rows.size), top, assume_unique=True)
    stride = -(-rest.size // (pixels - highlight))
    chosen = np.sort(rows[np.concatenate([top, rest[::stride]])])
    size = padded_size(chosen.size)
    take = np.zeros(size, dtype=np.int32)
    take[: chosen.size] = chosen
    return take, np.arange(size) < chosen.size


@eqx.filter_jit
def _take(data: ModelData, take, valid) -> ModelData:
    keep = valid.astype(data.weight.dtype)[None, :, None]
    return eqx.tree_at(lambda d: (d.terms, d.observed, d.weight), data,
                       (take_pixels(data.geometry, take, valid), data.observed[:, take],
                        data.weight[:, take] * keep))


def _put(array):
    """A host array on the device in JAX's float precision: device_put copies it once
    (jnp.asarray held two copies at its peak); a device array is kept as it is."""
    if isinstance(array, jax.Array):
        return array
    return jax.device_put(np.asarray(array, jnp.result_type(float)))


def _data(terms, observed, weight, lights_on, values, free, ties=None) -> ModelData:
    """`weight`: `(images, pixels)`, or with a last axis of 1 added."""
    dtype = jnp.result_type(float)
    slots, slot_weight = light_slots(lights_on)
    tie, ratio = ties if ties is not None and np.any(ties[0] >= 0) else ((), None)
    weight = weight[..., None] if weight.ndim == 2 else weight
    return ModelData(terms, _put(observed), _put(weight),
                     jnp.asarray(lights_on, dtype), jnp.asarray(slots),
                     jnp.asarray(slot_weight, dtype), jnp.asarray(np.nan_to_num(values), dtype),
                     tuple(bool(f) for f in free),
                     None if ratio is None else jnp.asarray(ratio, dtype),
                     tuple(int(t) for t in tie))


def pixel_count(count: int) -> int:
    """The padded length of a list of `count` pixels: bucketed (`padded_size`), and whole
    blocks of at most `CHUNK` for the blockwise normal equations."""
    size = padded_size(count)
    if size > CHUNK:
        blocks = -(-size // CHUNK)
        size = blocks * (-(-size // (64 * blocks)) * 64)
    return size


@eqx.filter_jit
def _terms(model, scene, take, valid):
    """The model's terms at pixels `take`, a block of `CHUNK` pixels at a time (`lax.map`), so
    that the intermediates (light vectors, reflections, per light) are one block's."""
    size = take.shape[0]
    count = block_count(size)
    if count == 1:
        return model.terms(scene, take, valid)
    blocks = jax.lax.map(lambda pair: model.terms(scene, *pair),
                         (take.reshape(count, -1), valid.reshape(count, -1)))
    return jax.tree_util.tree_map(lambda a: a.reshape(size, *a.shape[2:]), blocks)


def _rows(terms, take, valid):
    """The terms' leaves at rows `take` (0 where `valid` is False)."""
    return jax.tree_util.tree_map(
        lambda a: jnp.where(valid.reshape(-1, *[1] * (a.ndim - 1)), a[take],
                            jnp.zeros((), a.dtype)), terms)


_take_terms = eqx.filter_jit(_rows)


@eqx.filter_jit
def _take_rows(data: ModelData, take, valid) -> ModelData:
    keep = valid.astype(data.weight.dtype)[None, :, None]
    return eqx.tree_at(lambda d: (d.terms, d.observed, d.weight), data,
                       (_rows(data.terms, take, valid), data.observed[:, take],
                        data.weight[:, take] * keep))


def model_data(model, scene, images, lights_on, values, free, usable, saturation, ties=None,
               seen=None, views=None):
    """`(data, start_data, counts, values_used)` for `model`: its terms and the observations
    at every masked pixel, and the subsample its start searches on (every highlight pixel
    the model names, and an even sample of the rest). `ties`: `model.ties(...)`, for
    intensities known only relative to one another. `seen`: `observations`'. `views`: for
    a multi-view scene, per image the view it was taken from: the data is then grouped by
    view (`view_data`)."""
    if views is not None:
        return view_data(model, scene, images, views, lights_on, values, free, usable,
                         saturation, ties)
    index = np.flatnonzero(np.asarray(scene.gbuffer.mask).reshape(-1))
    size = pixel_count(index.size)
    take = np.zeros(size, np.int32)
    take[: index.size] = index
    valid = np.arange(size) < index.size
    observed, weight, counts = observations(images, take, valid, usable, saturation, seen)
    used, images, values_used = weight.any(axis=0), observed.shape[0], int(weight.sum()) * 3
    # On the device before the terms are made, so that the host copies are let go first.
    observed, weight = _put(observed), _put(weight[..., None])
    terms = _terms(model, scene, jnp.asarray(take), jnp.asarray(valid))
    data = _data(terms, observed, weight, lights_on, values, free, ties)
    base = _highlight_base(model, terms)
    chosen = start_rows(used, None if base is None else np.asarray(base), images)
    start_data = data if chosen is None else _take_rows(data, *map(jnp.asarray, chosen))
    return data, start_data, counts, values_used


def view_images(images, scene, views) -> list[np.ndarray]:
    """Per image of a multi-view scene, its view's block `(h, w, 3)`: an image of its view's
    shape as it is, one of the stacked frame's cropped (`Scene.crop`)."""
    views = list(views)
    if len(views) != len(images) or not all(
            isinstance(v, int | np.integer) and not isinstance(v, bool)
            and 0 <= v < scene.num_views for v in views):
        raise InputError(f"expected one view index from 0 to {scene.num_views - 1} per image "
                         f"({len(images)}), got {views!r}", field="views")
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


def view_data(model, scene, images, views, lights_on, values, free, usable, saturation,
              ties=None):
    """`model_data` for the images of a multi-view scene, grouped by view
    (`ModelData.views`): per view its masked pixels and its images only, so that the
    data, and every pass over it, is linear in each image's own view's pixels. The start's
    subsample is chosen as `model_data`'s, from the pixels of every view (at most
    `START_VALUES` pixel-images over all the images), and grouped by view too: a model's
    `starts` read it as one pixel list (`phongfit._data.flat_views`), and the refinement
    of each start, many passes, at each image's own view's rows only."""
    images = view_images(images, scene, views)
    take, valid, observed, weight, on, counts = _view_observations(scene, images, views,
                                                                   lights_on, usable,
                                                                   saturation)
    groups, size = take.shape
    some_usable(weight)
    values_used = int(weight.sum()) * 3
    flat = _terms(model, scene, jnp.asarray(take.reshape(-1)), jnp.asarray(valid.reshape(-1)))
    used = weight.any(axis=1).reshape(-1)
    base = _highlight_base(model, flat)
    chosen = start_rows(used, None if base is None else np.asarray(base), len(images))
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
    mask, frame = np.asarray(scene.gbuffer.mask), scene.gbuffer.shape[1]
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
        row, _, width = scene.views[view]
        take[g, : index.size] = (row + index // width) * frame + index % width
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
    terms = _take_terms(flat, jnp.asarray(take.reshape(-1)), jnp.asarray(valid.reshape(-1)))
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

