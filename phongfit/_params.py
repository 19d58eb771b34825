"""The Phong parameters, and their flat vector form used by the fit."""

from __future__ import annotations

import gc
from typing import ClassVar

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ._custom_types import RGB, LightsRGB, Scalar
from ._errors import InputError

_LARGE = 1 << 24  # bytes (16 MiB): a transfer this large is waited for (`to_device`)
_ALIGN = 64  # bytes: the alignment at which device_put on the CPU shares a host array's memory


def to_device(value, dtype=None) -> jax.Array:
    """`value` as a JAX array of `dtype` (JAX's precision of its type if None): a host value
    by device_put, as jnp.asarray of one compiles a program for each new shape and dtype
    (some 15 ms each at the start of every process); a JAX array or tracer by jnp.asarray.

    On the CPU, device_put shares the memory of a 64-byte-aligned NumPy array instead of
    copying it, even with may_alias=False (jax-ml/jax#37830): the caller changing its array
    afterwards would change the JAX array, and the host array would outlive the JAX array
    until a full garbage collection (a reference cycle holds it). Such an array is first
    copied to memory that is not so aligned, which device_put copies as it copies any other."""
    if isinstance(value, jax.Array):
        return jnp.asarray(value, dtype)
    array = np.asarray(value, dtype)
    array = array.astype(jax.dtypes.canonicalize_dtype(array.dtype), copy=False)
    if array.ctypes.data % _ALIGN == 0 and array.size and jax.default_backend() == "cpu":
        array = _unaligned_copy(array)
    del value
    out = jax.device_put(array)
    if array.nbytes >= _LARGE:
        # The transfer keeps the host array alive through a reference cycle of its own,
        # freed only by the next garbage collection: a large array (a G-buffer, the
        # observations) would be held twice until then. Once the copy is done, collecting
        # the youngest generation (well under a millisecond) lets it go with its last owner.
        out.block_until_ready()
        del array
        gc.collect(0)
    return out


def _unaligned_copy(array: np.ndarray) -> np.ndarray:
    """A C-ordered copy of `array` starting 16 bytes past a 64-byte boundary."""
    raw = np.empty(array.nbytes + 2 * _ALIGN, np.uint8)
    start = -raw.ctypes.data % _ALIGN + 16
    copy = raw[start:start + array.nbytes].view(array.dtype).reshape(array.shape)
    copy[...] = array
    return copy


CHANNELS = ("r", "g", "b")
COEFFICIENTS = ("ra", "rd", "rs")


def _rgb(value, name: str) -> np.ndarray:
    """An RGB triple from a triple or a grey scalar."""
    try:
        array = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise InputError(f"expected a number or an RGB triple, got {value!r}",
                         field=name) from None
    if array.ndim == 0:
        array = np.full(3, array)
    if array.shape != (3,):
        raise InputError(f"expected a number or an RGB triple, got shape {array.shape}",
                         field=name)
    return array


def _check_range(array: np.ndarray, name: str, low: float) -> None:
    if not np.all(np.isfinite(array)) or np.any(array < low):
        raise InputError(f"expected finite values >= {low:g}, got {np.round(array, 6).tolist()}",
                         field=name)


def _is_traced(*values) -> bool:
    return any(isinstance(v, jax.core.Tracer) for v in values)


class PhongParams(eqx.Module):
    """Material and lighting of the Phong model.

    `I = Ia*ra + sum_k IL_k * (rd * max(L_k.N, 0) + rs * max(R_k.V, 0)^h)`, per channel.

    **Arguments:**

    - `ra`, `rd`, `rs`: ambient, diffuse and specular RGB coefficients (>= 0); a single number
      stands for grey.
    - `h`: the specular exponent (>= 1).
    - `Ia`: the ambient RGB intensity (>= 0), or a grey number.
    - `IL`: one RGB intensity (>= 0) per light, shape `(M, 3)`; entries may be grey numbers.
    """

    SCALARS: ClassVar[tuple[str, ...]] = ("h",)

    ra: RGB
    rd: RGB
    rs: RGB
    h: Scalar
    Ia: RGB
    IL: LightsRGB

    def __init__(self, ra, rd, rs, h, Ia, IL):
        if _is_traced(ra, rd, rs, h, Ia, IL):
            self.ra, self.rd, self.rs, self.h, self.Ia, self.IL = ra, rd, rs, h, Ia, IL
            return
        values = {name: _rgb(v, name) for name, v in (("ra", ra), ("rd", rd), ("rs", rs),
                                                       ("Ia", Ia))}
        h_array = np.asarray(h, dtype=np.float64)
        if h_array.shape != ():
            raise InputError(f"expected one number, got shape {h_array.shape}", field="h")
        _check_range(h_array, "h", 1.0)
        if isinstance(IL, str) or not hasattr(IL, "__len__") or len(IL) == 0:
            raise InputError("expected a list with one intensity per light", field="IL")
        lights = np.stack([_rgb(v, f"IL[{k}]") for k, v in enumerate(IL)])
        for name, array in (*values.items(), ("IL", lights)):
            _check_range(array, name, 0.0)
        dtype = jnp.result_type(float)
        self.ra, self.rd, self.rs, self.Ia = (to_device(values[n], dtype) for n in
                                              ("ra", "rd", "rs", "Ia"))
        self.h = to_device(h_array, dtype)
        self.IL = to_device(lights, dtype)

    @property
    def num_lights(self) -> int:
        return self.IL.shape[0]

    def to_dict(self) -> dict:
        """The spec's parameter JSON (`truth.json`, a fit result's `params`)."""
        return {
            "ra": _floats(self.ra), "rd": _floats(self.rd), "rs": _floats(self.rs),
            "h": float(self.h), "Ia": _floats(self.Ia),
            "IL": [_floats(row) for row in self.IL],
        }

    @classmethod
    def from_dict(cls, data: dict, *, source: str | None = None) -> PhongParams:
        """Parameters from the spec's parameter JSON; `source` names the file for errors."""
        if not isinstance(data, dict):
            raise InputError("expected a JSON object with ra, rd, rs, h, Ia, IL", file=source)
        missing = [k for k in ("ra", "rd", "rs", "h", "Ia", "IL") if k not in data]
        if missing:
            raise InputError(f"missing {', '.join(missing)}", file=source)
        unknown = sorted(set(data) - {"ra", "rd", "rs", "h", "Ia", "IL", "model"})
        if unknown:
            raise InputError(f"unknown keys {unknown}", file=source)
        if not isinstance(data["IL"], list | tuple):
            raise InputError("expected a list with one intensity per light", file=source,
                             field="IL")
        try:
            return cls(data["ra"], data["rd"], data["rs"], data["h"], data["Ia"], data["IL"])
        except InputError as error:
            raise InputError(error.message, file=source, field=error.field) from None


def _floats(array) -> list[float]:
    return [float(x) for x in np.asarray(array)]


def param_names(num_lights: int) -> tuple[str, ...]:
    """Names of the entries of the flat parameter vector, in order."""
    names = [f"{n}.{c}" for n in COEFFICIENTS for c in CHANNELS] + ["h"]
    names += [f"Ia.{c}" for c in CHANNELS]
    names += [f"IL[{k}].{c}" for k in range(num_lights) for c in CHANNELS]
    return tuple(names)


H_INDEX = 9


def to_vector(params: PhongParams) -> jax.Array:
    """`[ra, rd, rs, h, Ia, IL...]` as one flat vector of length 13 + 3M."""
    return jnp.concatenate([params.ra, params.rd, params.rs, params.h[None], params.Ia,
                            params.IL.reshape(-1)])


def from_vector(vector: jax.Array) -> PhongParams:
    """The inverse of `to_vector`."""
    return PhongParams(vector[0:3], vector[3:6], vector[6:9], vector[9], vector[10:13],
                       vector[13:].reshape(-1, 3))
