"""From images to what a fit reads: the observed values at the masked pixels, which of them
are usable (saturated and non-finite pixels are left out), the lights on in each image, and
the pixel subsample the start searches on."""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._data import CHUNK, ModelData, block_count, light_slots
from .._errors import InputError
from .._geometry import padded_size, shading_geometry, take_pixels
from .._memory import release
from .._params import to_device
from .._render import lights_on_vector
from .._scene import Scene, ViewsCamera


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
        if image.dtype == observed.dtype:  # mode="clip" (the indices are in range): with
            # the default "raise", numpy fills a buffer as large as `out` and copies it over
            np.take(image.reshape(-1, 3), index, axis=0, out=observed[i], mode="clip")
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
    base = highlight_score(geometry.weights, geometry.log_base)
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


def _highlight_base(model, terms):
    """`highlight_score` of the model's `highlight` (traced: inside the caller's compiled
    function); None where the model names no highlight."""
    highlight = model.highlight(terms)
    return None if highlight is None else highlight_score(*highlight)


def start_rows(used: np.ndarray, base: np.ndarray | None, images: int = 1):
    """`(take, valid)`, rows of a pixel subsample padded to a bucketed size, or None where
    there are few pixels: the `START_HIGHLIGHT_PIXELS` of the highest lobe score `base`
    (per pixel, `highlight_score`; None: an even sample) and an even sample of the rest;
    both cut in proportion where `images` would make it more than `START_VALUES`
    pixel-images."""
    count = int(np.count_nonzero(used))
    share = min(1.0, START_VALUES / (START_PIXELS * max(images, 1)))
    pixels, highlight = int(START_PIXELS * share), int(START_HIGHLIGHT_PIXELS * share)
    if count <= pixels:
        return None
    # Positions in the list of used pixels; each array the size of the pixels (at 4096², 70 MB
    # apiece) is made once and let go before the next: the scores, negated in place, and
    # their partition; then the used pixels' indices.
    if base is None:
        score = np.full(count, np.inf)
    else:
        score = base[used]
        np.negative(score, out=score)
    top = np.argpartition(score, highlight)[:highlight].copy()
    del score
    # The rest (the positions not in `top`, ascending) at every stride-th place, without
    # listing them: the j-th of them is j plus the number of `top` below it, which is the
    # number of sorted top[i] with top[i] - i <= j.
    stride = -(-(count - highlight) // (pixels - highlight))
    ranked = np.sort(top)
    places = np.arange(0, count - highlight, stride)
    rest = places + np.searchsorted(ranked - np.arange(highlight), places, side="right")
    chosen = np.sort(np.flatnonzero(used)[np.concatenate([top, rest])])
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
    return to_device(array, jnp.result_type(float))


def _data(terms, observed, weight, lights_on, values, free, ties=None) -> ModelData:
    """`weight`: `(images, pixels)`, or with a last axis of 1 added."""
    dtype = jnp.result_type(float)
    slots, slot_weight = light_slots(lights_on)
    tie, ratio = ties if ties is not None and np.any(ties[0] >= 0) else ((), None)
    weight = weight[..., None] if weight.ndim == 2 else weight
    return ModelData(terms, _put(observed), _put(weight),
                     to_device(lights_on, dtype), to_device(slots), to_device(slot_weight, dtype),
                     to_device(np.nan_to_num(values), dtype), tuple(bool(f) for f in free),
                     None if ratio is None else to_device(ratio, dtype),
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
    """`(terms, base)`: the model's terms at pixels `take` and their highlight score
    (`_highlight_base`, per pixel; None where the model names no highlight), a block of
    `CHUNK` pixels at a time (`lax.map`), so that the intermediates (light vectors,
    reflections, per light; the score's per-light maximum) are one block's."""
    def block(take, valid):
        terms = model.terms(scene, take, valid)
        return terms, _highlight_base(model, terms)

    size = take.shape[0]
    count = block_count(size)
    if count == 1:
        return block(take, valid)
    blocks = jax.lax.map(lambda pair: block(*pair),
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
               seen=None, *, donate: bool = False):
    """`(data, start_data, counts, values_used)` for `model`: its terms and the observations
    at every masked pixel, and the subsample its start searches on (every highlight pixel
    the model names, and an even sample of the rest). `ties`: `model.ties(...)`, for
    intensities known only relative to one another. `seen`: `observations`'. `donate`:
    the list `images` is emptied once their values are taken, and the scene's G-buffer
    freed once the terms are made (`donated`). A multi-view fit's data, grouped by view:
    `phongfit.fitting._views`."""
    take, valid = masked_rows(scene)
    observed, weight, counts = observations(images, take, valid, usable, saturation, seen)
    used, count, values_used = weight.any(axis=0), observed.shape[0], int(weight.sum()) * 3
    if donate:
        images.clear()
    # The values and the pixel rows on the device before the terms are made, so that their
    # host copies are let go first (at 4096², 380 MB); the weights (bool, an eighth of their
    # float size) made float once the terms are, after a donated G-buffer is let go.
    observed, take, valid = _put(observed), to_device(take), to_device(valid)
    if donate:
        terms, base = _terms(model, *_columns(scene, take), valid)
        terms = model.with_pixels(terms, take)  # the pixels' own flat indices, not the rows'
    else:
        terms, base = _terms(model, scene, take, valid)
    del take, valid
    if donate:
        donated(scene, terms)
    weight = _put(weight[..., None])
    data = _data(terms, observed, weight, lights_on, values, free, ties)
    # What the terms' blocks and the host copies freed, handed back before the subsample's
    # arrays are made (at 4096², some 180 MB).
    release(data)
    chosen = start_rows(used, None if base is None else np.asarray(base), count)
    start_data = data if chosen is None else _take_rows(data, *map(to_device, chosen))
    return data, start_data, counts, values_used


def masked_rows(scene) -> tuple[np.ndarray, np.ndarray]:
    """`(take, valid)`: the flat indices of the G-buffer's masked pixels (int32), padded to
    `pixel_count`'s length, and which of them are not padding. (Their int64 list, at 4096²
    105 MB, is let go here, before a fit's data is made.)"""
    index = np.flatnonzero(np.asarray(scene.gbuffer.mask).reshape(-1))
    take = np.zeros(pixel_count(index.size), np.int32)
    take[: index.size] = index
    return take, np.arange(take.size) < index.size


@jax.jit
def _rows_of(array, take):
    return array.reshape(-1, array.shape[-1])[take][:, None]


def _columns(scene, take):
    """`(scene, rows)`: a donated scene with its G-buffer at the flat pixels `take` only
    (`column_scene`), read at `rows`, each full frame deleted once its rows are taken. The
    terms are then made beside the masked pixels' geometry, not beside the full frames: at
    4096² in float64 (3 lights, 80% of the frame masked) the peak of one process fell from
    2039 to 1797 MiB."""
    return column_scene(scene, take, delete=True), jnp.arange(take.shape[0], dtype=take.dtype)


def column_scene(scene, take, *, delete: bool = False, views=()):
    """The `scene` at the flat pixels `take` only: its G-buffer's arrays (and a multi-view
    scene's per-pixel viewers) as one column, `(pixels, 1, ...)`, every pixel of it masked,
    with the layout `views` (`Scene.views`; none: one view); `delete`: each full frame
    deleted once its rows are taken."""
    gbuffer, arrays, camera = scene.gbuffer, {}, scene.camera
    if isinstance(camera, ViewsCamera):
        camera = ViewsCamera(_rows_of(camera.anchor, take),
                             camera.distant.reshape(-1)[take][:, None])
    for name in ("position", "normal", "visibility"):
        if (array := getattr(gbuffer, name)) is not None:
            arrays[name] = _rows_of(array, take).block_until_ready()
            if delete:
                array.delete()
    arrays["mask"] = jnp.ones((take.shape[0], 1), bool)
    names = tuple(arrays)
    gbuffer = eqx.tree_at(lambda g: tuple(getattr(g, n) for n in names), gbuffer,
                          tuple(arrays.values()), is_leaf=lambda x: x is None)
    return Scene(camera, scene.lights, gbuffer, views)


def usable_mask(mask, shape: tuple[int, int], count: int) -> np.ndarray | None:
    """`fit`'s `mask` as booleans, `(H, W)` or one per image `(count, H, W)` of the
    G-buffer's `shape` (None: none given); else `InputError`."""
    if mask is None:
        return None
    usable = np.asarray(mask)
    if usable.shape not in (tuple(shape), (count, *shape)):
        raise InputError(f"expected the mask's shape to be the G-buffer's, {tuple(shape)}, "
                         f"or one per image, {(count, *shape)}; got {usable.shape}",
                         field="mask")
    if usable.dtype != bool and not np.isin(usable, (0, 1)).all():
        raise InputError("expected booleans (or 0/1)", field="mask")
    return usable.astype(bool)


def donated(scene, terms) -> None:
    """Free the scene's G-buffer arrays (but its mask, which says its shape), once `terms`,
    made from them, are ready: a donated fit's (`phongfit.fit(..., donate=True)`)."""
    jax.block_until_ready(terms)
    gbuffer = scene.gbuffer
    for array in (gbuffer.position, gbuffer.normal, gbuffer.visibility):
        if isinstance(array, jax.Array) and not array.is_deleted():
            array.delete()
