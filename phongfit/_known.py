"""Known parameter values: merging them, and reading one RGB value or one per light (each
model's `parse_known` uses these)."""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from ._errors import InputError
from ._params import _check_range, _rgb


def merge_known(base: Mapping | None, overrides: Mapping | None) -> dict:
    """`base` with `overrides` on top, entry by entry: a key of `overrides` replaces the same
    key of `base`, except that `IL` given as a mapping `{k: value}` replaces only the lights
    it names (an `IL` list names every light, so it replaces the whole list)."""
    merged = dict(base or {})
    for key, value in (overrides or {}).items():
        if key == "IL" and isinstance(value, Mapping):
            merged["IL"] = {**_as_light_mapping(merged.get("IL")), **value}
        else:
            merged[key] = value
    return merged


def _as_light_mapping(entries) -> dict:
    if entries is None:
        return {}
    if isinstance(entries, Mapping):
        return dict(entries)
    if isinstance(entries, list | tuple):
        return {k: v for k, v in enumerate(entries) if v is not None}
    return {}


def _is_number(value) -> bool:
    return isinstance(value, int | float | np.number) and not isinstance(value, bool)


def _known_rgb(value, field: str, source: str | None) -> np.ndarray:
    try:
        array = _rgb(value, field)
        _check_range(array, field, 0.0)
    except InputError as error:
        raise InputError(error.message, file=source, field=field) from None
    return array


def _light_entries(entries, num_lights: int, source: str | None):
    if entries is None:
        return []
    if isinstance(entries, Mapping):
        pairs = list(entries.items())
    elif isinstance(entries, list | tuple):
        if len(entries) != num_lights:
            raise InputError(f"expected {num_lights} entries (one per light, null where "
                             f"unknown), got {len(entries)}", file=source, field="known.IL")
        pairs = list(enumerate(entries))
    else:
        raise InputError("expected a list with one entry per light", file=source,
                         field="known.IL")
    out = []
    for k, value in pairs:
        if not isinstance(k, int) or not 0 <= k < num_lights:
            raise InputError(f"light index {k!r} is out of range (0 to {num_lights - 1})",
                             file=source, field="known.IL")
        if value is not None:
            out.append((k, value))
    return out
