"""Fits across devices: the pixels of a fit's data are split over a one-axis device mesh
(`pixels`), and everything else is replicated. Every per-step quantity the solver needs (the
sufficient statistics, J^T J, J^T r, |r|^2) is a sum over pixels, so XLA's partitioner turns
each into per-device partial sums and one all-reduce of a p x p matrix; the solve on those is
the same on every device."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from .._data import ModelData
from .._errors import InputError


def device_count(devices: int | None) -> int:
    """How many devices a fit uses: `devices`, or every visible one (None). A fit over several
    processes uses every device of every process."""
    available = len(jax.devices())
    if jax.process_count() > 1:
        if devices not in (None, available):
            raise InputError(f"a fit over {jax.process_count()} processes uses all their "
                             f"{available} devices; leave out devices", field="devices")
        return available
    if devices is None:
        return available
    if isinstance(devices, bool) or not isinstance(devices, int) or not \
            1 <= devices <= available:
        raise InputError(f"expected a number of devices from 1 to the {available} visible "
                         f"({jax.devices()[0].platform}), got {devices!r}", field="devices")
    return devices


def shard_pixels(data: ModelData, count: int) -> tuple[ModelData, int]:
    """`(data, devices used)`: the data's pixel axis split over `count` devices (on one
    process, fewer where the padded pixel count does not divide evenly: the largest count
    that does; over several, every device, the pixels padded to a multiple)."""
    if jax.process_count() > 1:
        data = _pad_pixels(data, count)
    pixels = data.observed.shape[-2]
    while count > 1 and pixels % count:
        count -= 1
    if count == 1:
        return data, 1
    mesh = Mesh(np.asarray(jax.devices()[:count]), ("pixels",))

    def place(array, axis):
        spec = [None] * array.ndim
        spec[axis] = "pixels"
        return put(array, NamedSharding(mesh, PartitionSpec(*spec)))

    def replicate(array):
        return put(array, NamedSharding(mesh, PartitionSpec()))

    def term(array):  # the terms' leaves have the pixel axis first (after the views')
        return place(array, data.pixel_axis) if isinstance(array, jax.Array) else array

    rest = {f: None if getattr(data, f) is None else replicate(getattr(data, f))
            for f in ("lights_on", "slots", "slot_weight", "known", "tie_ratio")}
    return dataclasses.replace(
        data, terms=jax.tree_util.tree_map(term, data.terms),
        observed=place(data.observed, data.observed.ndim - 2),
        weight=place(data.weight, data.weight.ndim - 2), **rest), count


def put(array, sharding) -> jax.Array:
    """`array` (the same in every process) placed with `sharding`, which may span the
    devices of several processes."""
    if jax.process_count() == 1:
        return jax.device_put(array, sharding)
    host = np.asarray(array)
    return jax.make_array_from_callback(host.shape, sharding, lambda index: host[index])


def put_like(array, like) -> jax.Array:
    """`array` with the sharding of `like` (a weight replacing another, say)."""
    sharding = getattr(like, "sharding", None)
    if isinstance(sharding, NamedSharding):
        return put(array, sharding)
    return jnp.asarray(array)


def to_host(array) -> np.ndarray:
    """The whole of `array` as NumPy, also where it is split over several processes."""
    if getattr(array, "is_fully_addressable", True):
        return np.asarray(array)
    from jax.experimental import multihost_utils

    return np.asarray(multihost_utils.process_allgather(array, tiled=True))


def _pad_pixels(data: ModelData, count: int) -> ModelData:
    """The pixel axis padded with zero terms at weight 0 (as `phongfit.fitting._observe` pads) to a
    multiple of `count`."""
    pixels = data.observed.shape[-2]
    extra = -pixels % count
    if not extra:
        return data

    def pad(array, axis):
        widths = [(0, 0)] * array.ndim
        widths[axis % array.ndim] = (0, extra)
        return jnp.pad(array, widths)

    terms = jax.tree_util.tree_map(
        lambda a: pad(a, data.pixel_axis) if isinstance(a, jax.Array) else a, data.terms)
    weight = pad(data.weight, -2) if data.weight.shape[-2] == pixels else data.weight
    return dataclasses.replace(data, terms=terms, observed=pad(data.observed, -2),
                               weight=weight)
