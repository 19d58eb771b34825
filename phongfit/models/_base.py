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
from typing import ClassVar

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._errors import InputError
from .._known import _known_rgb, _light_entries
from .._scene import Scene
from .._solve import Bounds

UNIT, POSITIVE = "unit", "positive"  # (0, 1) by the logistic map; [0, inf) by softplus


class AbstractReflectanceModel(eqx.Module):
    """A reflectance model the generic fit can fit.

    - `name`: the model's name in the CLI, the result JSON and truth.json.
    - `params_type`: its parameter pytree (an `eqx.Module` with `Ia` and `IL` fields).
    - `ranges`: per parameter field, `UNIT` or `POSITIVE` (the map the solver fits through).
    - `terms(scene, index, valid)`: the per-pixel, per-light geometric terms, computed once
      per fit; a pytree whose leaves all have the pixel axis first.
    - `shade(params, terms, lights_on)`: colours `(images, pixels, 3)`.
    - `starts(data)`: data-driven starting parameter vectors `(starts, params)`.
    """

    name: ClassVar[str]
    params_type: ClassVar[type]
    ranges: ClassVar[dict[str, str]]

    @abc.abstractmethod
    def terms(self, scene: Scene, index, valid):
        """Per-pixel terms at the flat pixel `index` (`valid` False on padding)."""

    @abc.abstractmethod
    def shade(self, params, terms, lights_on):
        """Colours `(images, pixels, 3)` at the terms' pixels; `lights_on` `(images, M)`."""

    @abc.abstractmethod
    def starts(self, data):
        """Starting physical parameter vectors `(starts, params)` from the data."""

    # Everything below follows from the parameter pytree and `ranges`.

    def fields(self) -> tuple[str, ...]:
        return tuple(f.name for f in dataclasses.fields(self.params_type))

    def example(self, num_lights: int):
        """Parameters of the right shapes (every value 1/2), for laying out the flat
        vector."""
        return self.params_type(**{field: np.full(self._shape(field, num_lights), 0.5)
                                   for field in self.fields()})

    def _shape(self, field: str, num_lights: int) -> tuple[int, ...]:
        return ((num_lights, 3) if field == "IL" else () if field in self.params_type.SCALARS
                else (3,))

    def split(self, vector, num_lights: int) -> dict:
        """The flat `vector` (NumPy or JAX) cut into its fields, shaped as in the pytree."""
        out, at = {}, 0
        for field in self.fields():
            shape = self._shape(field, num_lights)
            size = int(np.prod(shape))
            out[field] = vector[at: at + size].reshape(shape)
            at += size
        return out

    def highlight(self, terms):
        """`(weight, score)` per pixel and light, for picking the start's pixel subsample
        (every highlight pixel is kept): where a lobe can show, and how close to its peak.
        None: an even sample."""
        return None

    def gauges(self, free: dict) -> dict:
        """Values to fix where the data cannot tell them apart, `{field: value}`, given the
        free pattern by field; none by default."""
        return {}

    def to_vector(self, params):
        """The flat vector: the fields in declaration order, each flattened (the order of
        `jax.flatten_util.ravel_pytree`)."""
        return jnp.concatenate([jnp.ravel(getattr(params, f)) for f in self.fields()])

    def from_vector(self, vector, num_lights: int):
        parts = self.split(vector, num_lights)
        treedef = jax.tree_util.tree_structure(self.example(num_lights))
        return jax.tree_util.tree_unflatten(treedef, [parts[f] for f in self.fields()])

    def names(self, num_lights: int) -> tuple[str, ...]:
        """One name per entry of the flat vector, from the pytree's paths (`base_color.r`,
        `roughness`, `IL[2].g`)."""
        leaves = jax.tree_util.tree_flatten_with_path(self.example(num_lights))[0]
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

    def bounds(self, num_lights: int) -> Bounds:
        """The solver's maps, per entry of the flat vector."""
        unit = [self.ranges[f] == UNIT for f in self.fields()
                for _ in range(int(np.prod(self._shape(f, num_lights))))]
        return Bounds((0.0,) * len(unit), tuple(unit))

    def size(self, num_lights: int) -> int:
        return sum(int(np.prod(self._shape(f, num_lights))) for f in self.fields())

    def parse_known(self, known, num_lights: int):
        """`(values, free)` over the flat vector: known values (NaN where free) and the mask
        of the entries to fit. Keys are the parameter fields; `IL` is a list (None where
        unknown) or a mapping `{k: value}`; RGB fields take a triple or a grey number."""
        known = dict(known or {})
        unknown = sorted(set(known) - set(self.fields()))
        if unknown:
            raise InputError(f"unknown keys {unknown} for the {self.name} model; known values "
                             f"may be {list(self.fields())}", field="known")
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
        return values, np.isnan(values)

    def _checked(self, value, field: str):
        array = np.asarray(value, float)
        if self.ranges[field] == UNIT and np.any((array < 0) | (array > 1)):
            raise InputError(f"expected values in [0, 1], got {array.tolist()}",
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
        num_lights = len(data["IL"]) if isinstance(data["IL"], list) else 0
        values, free = self.parse_known({k: data[k] for k in fields}, num_lights)
        if free.any():
            raise InputError(f"every value of the {self.name} parameters must be given",
                             file=source)
        return self.from_vector(jnp.asarray(values, jnp.result_type(float)), num_lights)


def _scalar(value, field: str) -> float:
    number = np.asarray(value, float) if isinstance(value, int | float) else None
    if number is None or isinstance(value, bool) or not np.isfinite(number):
        raise InputError(f"expected one number, got {value!r}", field=field)
    return float(number)
