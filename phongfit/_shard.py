"""Fits across devices: the pixels of a fit's data are split over a one-axis device mesh
(`pixels`), and everything else is replicated. Every per-step quantity the solver needs (the
sufficient statistics, J^T J, J^T r, |r|^2) is a sum over pixels, so XLA's partitioner turns
each into per-device partial sums and one all-reduce of a p x p matrix; the solve on those is
the same on every device."""

from __future__ import annotations

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from ._data import ModelData
from ._errors import InputError


def device_count(devices: int | None) -> int:
    """How many devices a fit uses: `devices`, or every visible one (None)."""
    available = len(jax.devices())
    if devices is None:
        return available
    if isinstance(devices, bool) or not isinstance(devices, int) or not \
            1 <= devices <= available:
        raise InputError(f"expected a number of devices from 1 to the {available} visible "
                         f"({jax.devices()[0].platform}), got {devices!r}", field="devices")
    return devices


def shard_pixels(data: ModelData, count: int) -> tuple[ModelData, int]:
    """`(data, devices used)`: the data's pixel axis split over `count` devices (fewer where
    the padded pixel count does not divide evenly: the largest count that does)."""
    pixels = data.observed.shape[1]
    while count > 1 and pixels % count:
        count -= 1
    if count == 1:
        return data, 1
    mesh = Mesh(np.asarray(jax.devices()[:count]), ("pixels",))

    def place(array, axis):
        spec = [None] * array.ndim
        spec[axis] = "pixels"
        return jax.device_put(array, NamedSharding(mesh, PartitionSpec(*spec)))

    def replicate(array):
        return jax.device_put(array, NamedSharding(mesh, PartitionSpec()))

    def term(array):  # the terms' leaves have the pixel axis first
        return place(array, 0) if isinstance(array, jax.Array) else array

    rest = [None if getattr(data, f) is None else replicate(getattr(data, f))
            for f in ("lights_on", "slots", "slot_weight", "known", "tie_ratio")]
    return ModelData(jax.tree_util.tree_map(term, data.terms), place(data.observed, 1),
                     place(data.weight, 1), *rest[:4], data.free, rest[4], data.tie), count
