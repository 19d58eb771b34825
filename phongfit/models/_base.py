"""The reflectance-model protocol: what a model must say so that the generic fit, render and
report serve it.

A model is a final `eqx.Module` that implements `AbstractReflectanceModel` (in the manner of
optimistix's `AbstractIterativeSolver`). Its parameters are a pytree (an `eqx.Module` whose
fields are arrays, RGB or scalar or per-light RGB); the flat vector the solver sees is
`jax.flatten_util.ravel_pytree` of it, and every name comes from the pytree's paths, so no
code indexes a flat vector by hand.
"""

from __future__ import annotations

import abc
import dataclasses
import functools
from collections.abc import Mapping
from typing import ClassVar

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._errors import InputError
from .._known import _known_rgb, _light_entries
from .._scene import Scene
from .._solve import Bounds
from ._normal import blockwise_normal_equations

# The maps the solver fits through: (0, 1) by the logistic function; [0, inf) and [1, inf)
# by softplus.
UNIT, POSITIVE, AT_LEAST_ONE = "unit", "positive", "at least one"
_LOWER = {UNIT: 0.0, POSITIVE: 0.0, AT_LEAST_ONE: 1.0}


class AbstractReflectanceModel(eqx.Module):
    """A reflectance model the generic fit can fit.

    - `name`: the model's name in the CLI, the result JSON and truth.json.
    - `params_type`: its parameter pytree (an `eqx.Module` with `Ia` and `IL` fields).
    - `ranges`: per parameter field, `UNIT` or `POSITIVE` (the map the solver fits through).
    - `terms(scene, index, valid)`: the per-pixel, per-light geometric terms, computed once
      per fit; a pytree whose leaves all have the pixel axis first.
    - `shade(params, terms, lights_on)`: colours `(images, pixels, 3)`.
    - `starts(data)`: data-driven starting parameter vectors `(starts, params)`.
    - `light_fields`: the fields of the terms that have a light axis (second, after pixels).

    Optional: `normal_equations` (a faster exact path than the default forward-mode blocks),
    `defaults` (values known unless the user frees them, e.g. Strauss's opaque t = 0),
    `gauge_candidates` (structural null directions with the value that fixes each),
    `with_pixels` (for terms that hold their pixels' flat indices),
    `highlight` (for the start's pixel subsample) and `highlight_fields` (what a missing
    highlight leaves undetermined), `channel_separable` (True where each RGB parameter's
    channel-c entry changes only channel c of the colour, as when every product is per
    channel: the default normal equations then need one tangent per RGB parameter, not
    three), `texture` (the RGB field a per-pixel colour map can replace: `shade` must then
    take that field per pixel, `(pixels, 3)`) with `texture_degree` (1 or 2: per channel the
    shading is a polynomial of that degree in the field's channel-c entry, so that the
    textured fit finds each pixel's colour exactly; `phongfit.fitting._texture_model`), and
    `texture_closed_form` (True where the textured fit's closed form for the Phong family's
    parameters, `phongfit.fitting._texture`, serves the model), and `lights_linear` with
    `light_response(params, terms)` (True where the colour is `Ia * ambient + sum_k
    lights_on_k IL_k * per_light_k`, `light_response` giving `ambient` `(3,)` or `(pixels,
    3)` and `per_light` `(pixels, lights, 3)`, neither depending on Ia or IL: the default
    normal equations then carry only the other parameters' tangents through the shading;
    `shade` may be `phongfit.models._normal.respond`).
    """

    name: ClassVar[str]
    params_type: ClassVar[type]
    ranges: ClassVar[dict[str, str]]
    defaults: ClassVar[dict] = {}
    highlight_fields: ClassVar[tuple[str, ...]] = ()
    texture: ClassVar[str | None] = None
    texture_degree: ClassVar[int] = 1
    texture_closed_form: ClassVar[bool] = False
    simpler: ClassVar[str | None] = None
    channel_separable: ClassVar[bool] = False
    gltf: ClassVar[bool] = False  # its parameters are glTF's metallic-roughness, as they are
    lights_linear: ClassVar[bool] = False
    light_fields: ClassVar[tuple[str, ...]]

    @abc.abstractmethod
    def terms(self, scene: Scene, index, valid):
        """Per-pixel terms at the flat pixel `index` (`valid` False on padding)."""

    @abc.abstractmethod
    def shade(self, params, terms, lights_on):
        """Colours `(images, pixels, 3)` at the terms' pixels; `lights_on` `(images, M)`."""

    @abc.abstractmethod
    def starts(self, data, search=None):
        """Starting physical parameter vectors `(starts, params)` from the data. `search`: a
        thinner sample of `data` (`phongfit.fitting._starts.coarse`) on which the shape
        parameters (h, roughness, smoothness) are searched, each trial a linear fit; the
        fits that factor the starts read `data` (default: `data` for both)."""

    # Everything below follows from the parameter pytree and `ranges`.

    def fields(self) -> tuple[str, ...]:
        return _layout(type(self), 0).fields

    def example(self, num_lights: int):
        """Parameters of the right shapes (every value 1/2, or 2 where the range starts at
        1), for laying out the flat vector."""
        return self.params_type(**{
            field: np.full(self._shape(field, num_lights),
                           2.0 if self.ranges[field] == AT_LEAST_ONE else 0.5)
            for field in self.fields()})

    def _shape(self, field: str, num_lights: int) -> tuple[int, ...]:
        return _layout(type(self), num_lights).shapes[field]

    def split(self, vector, num_lights: int) -> dict:
        """The flat `vector` (NumPy or JAX) cut into its fields, shaped as in the pytree."""
        layout = _layout(type(self), num_lights)
        return {field: vector[at: at + size].reshape(shape)
                for field, (at, size, shape) in layout.slices.items()}

    def highlight(self, terms):
        """`(weight, score)` per pixel and light, for picking the start's pixel subsample
        (every highlight pixel is kept): where a lobe can show, and how close to its peak.
        None: an even sample."""
        return None

    def light_response(self, params, terms):
        """`(ambient, per_light)` of a `lights_linear` model (see the class docstring): what
        Ia multiplies, `(3,)` or `(pixels, 3)`, and what each light's IL does, `(pixels,
        lights, 3)`."""
        raise NotImplementedError(f"the {self.name} model is not lights_linear")

    def normal_equations(self, phi, data):
        """`(J^T J, J^T r, |r|^2)` of the weighted residual at the physical vector `phi`; by
        default by forward-mode differentiation of `shade`, a block of pixels at a time."""
        return blockwise_normal_equations(self, phi, data)

    def with_pixels(self, terms, index):
        """The terms with `index` as their pixels' flat indices in the frame, for terms made
        from a column of the G-buffer's rows (`phongfit.fitting._observe.column_scene`),
        which name the column's rows. By default the terms name no pixel: as they are."""
        return terms

    def light_terms(self, terms, slots):
        """The terms of the lights `slots` only (their light axis cut to those; a field that
        is None, not held, stays so)."""
        fields = [f for f in self.light_fields if getattr(terms, f) is not None]
        return eqx.tree_at(lambda t: [getattr(t, f) for f in fields], terms,
                           [getattr(terms, f)[:, slots] for f in fields])

    def gauge_candidates(self, free, num_lights: int, lights_used) -> list:
        """Structural null directions, as `Gauge`s: along each the rendered images do not
        change, and the gauge fixes one entry to 1. None by default."""
        return []

    def ambient_gauges(self, free, num_lights: int, partner: str = "ra") -> list:
        """`Ia * partner` per channel: only the product shows."""
        out = []
        for c, channel in enumerate("rgb"):
            ia, other = self.index("Ia", num_lights)[c], self.index(partner, num_lights)[c]
            if free[ia] and free[other]:
                direction = np.zeros(free.size)
                direction[ia], direction[other] = 1, -1
                out.append(Gauge(direction, int(ia),
                                 f"Ia.{channel} = 1: only Ia*{partner} is determined in "
                                 f"channel {channel}; {partner}.{channel} reports "
                                 f"Ia*{partner} (make Ia or {partner} known to separate "
                                 "them)"))
        return out

    def index(self, field: str, num_lights: int) -> np.ndarray:
        """The flat-vector indices of `field`, shaped as the field (read-only)."""
        return _layout(type(self), num_lights).index[field]

    def to_vector(self, params):
        """The flat vector: the fields in declaration order, each flattened (the order of
        `jax.flatten_util.ravel_pytree`)."""
        return jnp.concatenate([jnp.ravel(getattr(params, f)) for f in self.fields()])

    def from_vector(self, vector, num_lights: int):
        if isinstance(vector, jax.Array) and not isinstance(vector, jax.core.Tracer):
            vector = np.asarray(vector)  # cut on the host: each slice of one would compile
        parts = self.split(vector, num_lights)
        treedef = _layout(type(self), num_lights).treedef
        return jax.tree_util.tree_unflatten(treedef, list(parts.values()))

    def names(self, num_lights: int) -> tuple[str, ...]:
        """One name per entry of the flat vector, from the pytree's paths (`base_color.r`,
        `roughness`, `IL[2].g`)."""
        return _layout(type(self), num_lights).names

    def bounds(self, num_lights: int) -> Bounds:
        """The solver's maps, per entry of the flat vector."""
        return _layout(type(self), num_lights).bounds

    def size(self, num_lights: int) -> int:
        return _layout(type(self), num_lights).size

    def parse_known(self, known, num_lights: int):
        """`(values, free)` over the flat vector: known values (NaN where free) and the mask
        of the entries to fit. Keys are the parameter fields; `IL` is a list (None where
        unknown) or a mapping `{k: value}`; RGB fields take a triple or a grey number."""
        if known is not None and not isinstance(known, Mapping):
            raise InputError(f"expected an object of known values, got {known!r}",
                             field="known")
        known = {**self.defaults, **(known or {})}
        relative = relative_intensities(known)
        unknown = sorted(set(known) - set(self.fields()) - {"IL_scale"})
        if unknown:
            raise InputError(f"unknown keys {unknown} for the {self.name} model; known values "
                             f"may be {list(self.fields())} (and IL_scale)", field="known")
        parts = []
        for field in self.fields():
            value = known.get(field)
            part = np.full(self._shape(field, num_lights), np.nan)
            if field == "IL":
                for k, entry in _light_entries(value, num_lights, None):
                    part[k] = self._checked(_known_rgb(entry, f"known.IL[{k}]", None), "IL")
            elif value is not None and field in self.params_type.SCALARS:
                part[...] = self._checked(_scalar(value, f"known.{field}"), field)
            elif value is not None:
                part[...] = self._checked(_known_rgb(value, f"known.{field}", None), field)
            parts.append(part.ravel())
        values = np.concatenate(parts)
        free = np.isnan(values)
        if relative:
            tie, _ = self.ties(known, num_lights)
            anchors = tie[tie >= 0]
            if not anchors.size:
                raise InputError('"IL_scale": "free" says the intensities are known relative '
                                 "to one another; known.IL must give them (one or more "
                                 "lights)", field="known.IL_scale")
            free[anchors] = True
        return values, free

    def ties(self, known, num_lights: int):
        """`(tie, ratio)` over the flat vector for intensities known only relative to one
        another (`"IL_scale": "free"`): per channel, the first light with a known non-zero
        intensity is fitted (its entry ties to itself) and every other known one follows
        it by the known ratio (`tie` its index; -1 for entries that are not tied)."""
        size = self.size(num_lights)
        tie, ratio = np.full(size, -1), np.zeros(size)
        if not relative_intensities(known or {}):
            return tie, ratio
        rows = np.full((num_lights, 3), np.nan)
        for k, entry in _light_entries(known.get("IL"), num_lights, None):
            rows[k] = _known_rgb(entry, f"known.IL[{k}]", None)
        where = self.index("IL", num_lights)
        for c in range(3):
            lit = np.flatnonzero(rows[:, c] > 0)
            if lit.size:
                anchor = where[lit[0], c]
                tie[where[lit, c]] = anchor
                ratio[where[lit, c]] = rows[lit, c] / rows[lit[0], c]
        return tie, ratio
    def _checked(self, value, field: str):
        array = np.asarray(value, float)
        if self.ranges[field] == UNIT and np.any((array < 0) | (array > 1)):
            raise InputError(f"expected values in [0, 1], got {array.tolist()}",
                             field=f"known.{field}")
        if np.any(~np.isfinite(array)) or np.any(array < 0):
            raise InputError(f"expected finite values >= 0, got {array.tolist()}",
                             field=f"known.{field}")
        if self.ranges[field] == AT_LEAST_ONE and np.any(array < 1):
            raise InputError(f"expected one number >= 1, got {array.tolist()}",
                             field=f"known.{field}")
        return value

    def to_dict(self, params) -> dict:
        """The parameter JSON: `{"model": name, field: value, ...}`."""
        out = {"model": self.name}
        for field in self.fields():
            value = np.asarray(getattr(params, field), float)
            out[field] = value.tolist() if value.ndim else float(value)
        return out

    def from_dict(self, data: dict, *, source: str | None = None):
        """Parameters from their JSON (what `to_dict` writes)."""
        fields = self.fields()
        missing = [k for k in fields if k not in data]
        if missing:
            raise InputError(f"missing {', '.join(missing)} for the {self.name} model",
                             file=source)
        unknown = sorted(set(data) - {*fields, "model"})
        if unknown:
            raise InputError(f"unknown keys {unknown} for the {self.name} model",
                             file=source)
        if not isinstance(data["IL"], list) or not data["IL"]:
            raise InputError("expected a list with one intensity per light", file=source,
                             field="IL")
        try:
            values, free = self.parse_known({k: data[k] for k in fields}, len(data["IL"]))
        except InputError as error:
            raise InputError(error.message, file=source, field=error.field) from None
        if free.any():
            raise InputError(f"every value of the {self.name} parameters must be given",
                             file=source)
        return self.from_vector(np.asarray(values, jnp.result_type(float)), len(data["IL"]))


class _Layout:
    """Where each field of a model's parameters lies in the flat vector, for `num_lights`
    lights: worked out once per model class and light count (`_layout`), as the fit asks
    for it many times over and an `eqx.Module`'s method calls are not free."""

    def __init__(self, model_type, num_lights: int):
        self._model_type, self._num_lights = model_type, num_lights
        params_type = model_type.params_type
        self.fields = tuple(f.name for f in dataclasses.fields(params_type))
        self.shapes = {field: ((num_lights, 3) if field == "IL" else ()
                               if field in params_type.SCALARS else (3,))
                       for field in self.fields}
        self.slices, at = {}, 0
        for field, shape in self.shapes.items():
            size = int(np.prod(shape))
            self.slices[field] = (at, size, shape)
            at += size
        self.size = at
        self.index = {}
        for field, (start, size, shape) in self.slices.items():
            index = np.arange(start, start + size).reshape(shape)
            index.flags.writeable = False
            self.index[field] = index
        ranges = [model_type.ranges[f] for f in self.fields
                  for _ in range(self.slices[f][1])]
        self.bounds = Bounds(tuple(_LOWER[r] for r in ranges), tuple(r == UNIT for r in ranges))

    @functools.cached_property
    def treedef(self):
        return jax.tree_util.tree_structure(self._example())

    @functools.cached_property
    def names(self) -> tuple[str, ...]:
        leaves = jax.tree_util.tree_flatten_with_path(self._example())[0]
        out = []
        for path, leaf in leaves:
            field = path[0].name
            if leaf.ndim == 0:
                out.append(field)
            elif leaf.ndim == 1:
                out += [f"{field}.{c}" for c in "rgb"]
            else:
                out += [f"{field}[{k}].{c}" for k in range(leaf.shape[0]) for c in "rgb"]
        return tuple(out)

    def _example(self):
        return self._model_type().example(self._num_lights)


@functools.cache
def _layout(model_type, num_lights: int) -> _Layout:
    return _Layout(model_type, num_lights)


@dataclasses.dataclass(frozen=True)
class Gauge:
    """A structural null direction of a model: moving the parameters by
    `phi * exp(t * direction)` leaves every rendered value unchanged; the gauge chooses the t
    that puts entry `fixes` at `value` (1 unless said). `sentence` tells the user."""

    direction: np.ndarray
    fixes: int
    sentence: str
    value: float = 1.0


def relative_intensities(known) -> bool:
    """Whether `known` gives the light intensities only relative to one another:
    `"IL_scale": "free"` (a common RGB scale is fitted); `"known"` or absent: absolute."""
    value = known.get("IL_scale", "known")
    if value not in ("free", "known"):
        raise InputError(f'expected "free" (intensities known relative to one another) or '
                         f'"known" (absolute), got {value!r}', field="known.IL_scale")
    return value == "free"


def _scalar(value, field: str) -> float:
    number = np.asarray(value, float) if isinstance(value, int | float) else None
    if number is None or isinstance(value, bool) or not np.isfinite(number):
        raise InputError(f"expected one number, got {value!r}", field=field)
    return float(number)
