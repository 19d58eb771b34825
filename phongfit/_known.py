"""Known parameter values: which entries of the parameter vector are given, which fitted."""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from ._errors import InputError
from ._params import H_INDEX, _check_range, _rgb

GROUPS = ("ra", "rd", "rs", "h", "Ia", "IL")


def group_slices(num_lights: int) -> dict[str, slice]:
    """Where each named group (`ra`, ..., `IL[k]`) sits in the parameter vector."""
    slices = {"ra": slice(0, 3), "rd": slice(3, 6), "rs": slice(6, 9),
              "h": slice(H_INDEX, H_INDEX + 1), "Ia": slice(10, 13)}
    for k in range(num_lights):
        slices[f"IL[{k}]"] = slice(13 + 3 * k, 16 + 3 * k)
    return slices


def parse_known(known: Mapping | None, num_lights: int, *, source: str | None = None):
    """`(values, free)`: the parameter vector holding the known values (NaN elsewhere) and the
    boolean mask of the entries to fit.

    `known` maps `ra`, `rd`, `rs`, `Ia` to an RGB triple or grey number, `h` to a number,
    and `IL` to a list with one entry per light (`None` where unknown) or a mapping
    `{k: value}`. Everything not given is fitted.
    """
    if known is None:
        known = {}
    if not isinstance(known, Mapping):
        raise InputError(f"expected an object of known values, got {known!r}", file=source,
                         field="known")
    known = dict(known)
    unknown = sorted(set(known) - set(GROUPS))
    if unknown:
        raise InputError(f"unknown keys {unknown}; known values may be {list(GROUPS)}",
                         file=source, field="known")
    values = np.full(13 + 3 * num_lights, np.nan)
    slices = group_slices(num_lights)
    for name in ("ra", "rd", "rs", "Ia"):
        if known.get(name) is not None:
            values[slices[name]] = _known_rgb(known[name], f"known.{name}", source)
    if known.get("h") is not None:
        h = np.asarray(known["h"], dtype=float) if _is_number(known["h"]) else None
        if h is None or h.shape != () or not np.isfinite(h) or h < 1:
            raise InputError(f"expected one number >= 1, got {known['h']!r}", file=source,
                             field="known.h")
        values[H_INDEX] = h
    for k, value in _light_entries(known.get("IL"), num_lights, source):
        values[slices[f"IL[{k}]"]] = _known_rgb(value, f"known.IL[{k}]", source)
    return values, np.isnan(values)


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
