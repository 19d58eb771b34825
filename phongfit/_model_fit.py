"""The generic fit: any model of the protocol (`phongfit.models.AbstractReflectanceModel`)
fitted to observed images of a known scene.

J^T J, J^T r and |r|^2 are formed by forward-mode differentiation of the model's `shade`, a
block of pixels at a time (memory: free parameters x block), and optimistix solves the same
compressed residual as the Phong fit (`phongfit._solve`). The starts are the model's own; each
is refined on a pixel subsample and the best is solved on every pixel.
"""

from __future__ import annotations

import dataclasses

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx

from ._custom_types import LightsOn, Observed, ParamVector, Weight
from ._errors import InputError
from ._fit import (
    _as_images,
    _covariance,
    _json_float,
    _left_out_notes,
    _lights_per_image,
    _result_message,
    observations,
    start_rows,
)
from ._geometry import padded_size
from ._identify import null_tolerance
from ._scene import Scene
from ._solve import default_tolerances, make_solver, solve_from
from .models import AbstractReflectanceModel, get_model

CHUNK = 16384  # pixels per block when forming J^T J


class ModelData(eqx.Module):
    """What a generic fit reads: the model's per-pixel `terms`, `observed[i, p, c]`,
    `weight[i, p, 1]`, `lights_on[i, k]`, the physical vector of known values and the static
    free pattern (the layout of `phongfit._stats.FitData`, so the solver path applies)."""

    terms: object
    observed: Observed
    weight: Weight
    lights_on: LightsOn
    known: ParamVector
    free: tuple[bool, ...] = eqx.field(static=True)


class NormalEquations(eqx.Module):
    """`(J^T J, J^T r, |r|^2)` of the weighted residual over the physical parameters, by
    forward-mode differentiation of `model.shade`, one block of pixels at a time."""

    model: AbstractReflectanceModel

    def __call__(self, phi, data: ModelData):
        free = np.flatnonzero(np.asarray(data.free))
        tangents = jnp.eye(phi.size, dtype=phi.dtype)[free]
        num_lights = data.lights_on.shape[1]

        def block(totals, chunk):
            terms, observed, weight = chunk

            def shade(v):
                return self.model.shade(self.model.from_vector(v, num_lights), terms,
                                        data.lights_on)

            value, linear = jax.linearize(shade, phi)
            root = jnp.sqrt(weight)
            jac = (jax.vmap(linear)(tangents) * root).reshape(free.size, -1)
            residual = ((value - observed) * root).reshape(-1)
            jtj, jtr, ssr = totals
            return (jtj + jac @ jac.T, jtr + jac @ residual, ssr + residual @ residual), None

        init = (jnp.zeros((free.size, free.size), phi.dtype),
                jnp.zeros(free.size, phi.dtype), jnp.zeros((), phi.dtype))
        (jtj, jtr, ssr), _ = jax.lax.scan(block, init, _blocks(data))
        full = jnp.zeros((phi.size, phi.size), phi.dtype).at[np.ix_(free, free)].set(jtj)
        return full, jnp.zeros(phi.size, phi.dtype).at[free].set(jtr), ssr


def _blocks(data: ModelData):
    """The terms, observations and weights as blocks of at most CHUNK pixels, stacked on a
    leading axis (`_model_data` pads longer pixel lists to whole blocks)."""
    size = data.observed.shape[1]
    count = -(-size // CHUNK)
    chunk = size // count
    split = lambda a, axis: jnp.moveaxis(  # noqa: E731
        a.reshape(*a.shape[:axis], count, chunk, *a.shape[axis + 1:]), axis, 0)
    terms = jax.tree_util.tree_map(lambda a: split(a, 0), data.terms)
    return terms, split(data.observed, 1), split(data.weight, 1)


def _pixel_count(count: int) -> int:
    size = padded_size(count)
    if size > CHUNK:  # whole blocks of at most CHUNK
        blocks = -(-size // CHUNK)
        size = blocks * (-(-size // (64 * blocks)) * 64)
    return size


@eqx.filter_jit
def _terms(model, scene, take, valid):
    return model.terms(scene, take, valid)


@eqx.filter_jit
def _take(data: ModelData, take, valid) -> ModelData:
    pick = lambda a: jnp.where(valid.reshape(-1, *[1] * (a.ndim - 1)), a[take],  # noqa: E731
                               jnp.zeros((), a.dtype))
    keep = valid.astype(data.weight.dtype)[None, :, None]
    return ModelData(jax.tree_util.tree_map(pick, data.terms), data.observed[:, take],
                     data.weight[:, take] * keep, data.lights_on, data.known, data.free)


def _model_data(model, scene, images, lights_on, values, free, saturation):
    index = np.flatnonzero(np.asarray(scene.gbuffer.mask).reshape(-1))
    size = _pixel_count(index.size)
    take = np.zeros(size, np.int32)
    take[: index.size] = index
    valid = np.arange(size) < index.size
    observed, weight, counts = observations(images, take, valid, None, saturation)
    terms = _terms(model, scene, jnp.asarray(take), jnp.asarray(valid))
    dtype = jnp.result_type(float)
    data = ModelData(terms, jnp.asarray(observed, dtype), jnp.asarray(weight[..., None], dtype),
                     jnp.asarray(lights_on, dtype), jnp.asarray(np.nan_to_num(values), dtype),
                     tuple(bool(f) for f in free))
    highlight = model.highlight(terms)
    used = weight.any(axis=0)
    chosen = (start_rows(used, *map(np.asarray, highlight)) if highlight is not None
              else start_rows(used, np.zeros((size, 1)), np.zeros((size, 1))))
    start_data = data if chosen is None else _take(data, *map(jnp.asarray, chosen))
    return data, start_data, counts, int(weight.sum()) * 3


@eqx.filter_jit
def _solve(model, data: ModelData, start_data: ModelData, solver, loose_solver, max_steps):
    """Every start refined on the subsample (one after another: a vmapped solve runs each
    for the slowest one's steps), the best solved on every pixel; J^T J there."""
    normal_fn = NormalEquations(model)
    bounds = model.bounds(data.lights_on.shape[1])
    num_lights = data.lights_on.shape[1]

    def from_start(phi0):
        phi, _, _ = solve_from(phi0, start_data, loose_solver, max_steps=max_steps,
                               normal_fn=normal_fn, bounds=bounds)
        shaded = model.shade(model.from_vector(phi, num_lights), start_data.terms,
                             start_data.lights_on)
        return phi, jnp.sum(start_data.weight * (shaded - start_data.observed) ** 2)

    phis, ssr = jax.lax.map(from_start, model.starts(start_data))
    phi, result, steps = solve_from(phis[jnp.argmin(ssr)], data, solver, max_steps=max_steps,
                                    normal_fn=normal_fn, bounds=bounds)
    jtj, _, ssr = normal_fn(phi, data)
    return phi, result, steps, jtj, ssr


@dataclasses.dataclass(frozen=True)
class ModelResult:
    """A fit of a protocol model: the parameter pytree, standard errors by name (0 for known
    and gauge-fixed values, `inf` for undetermined ones), the covariance over the flat vector
    (`param_names`), RMS residual, convergence, steps, the gauges applied, what the data left
    undetermined, pixel counts and warnings."""

    model: str
    params: object
    param_names: tuple[str, ...]
    stderr: dict
    covariance: np.ndarray
    rmse: float
    converged: bool
    steps: int
    result: str
    gauges: tuple[str, ...]
    undetermined: tuple[str, ...]
    pixels: dict
    warnings: tuple[str, ...]

    @property
    def ok(self) -> bool:
        return self.converged and not self.undetermined

    def table(self) -> list[tuple[str, float, float]]:
        """`(name, value, stderr)` per parameter."""
        values = np.asarray(get_model(self.model).to_vector(self.params))
        return [(n, float(v), self.stderr[n]) for n, v in zip(self.param_names, values)]

    def to_dict(self) -> dict:
        """The result JSON, with the keys of a Phong fit's where they mean the same."""
        return {"params": get_model(self.model).to_dict(self.params),
                "stderr": {n: _json_float(e) for n, e in self.stderr.items()},
                "rmse": self.rmse, "converged": self.converged, "steps": self.steps,
                "result": self.result,
                "identifiability": {"determined": not self.undetermined,
                                    "undetermined": list(self.undetermined),
                                    "gauges": list(self.gauges)},
                "pixels": self.pixels, "warnings": list(self.warnings),
                "param_names": list(self.param_names),
                "covariance": [[_json_float(v) for v in row] for row in self.covariance]}


def fit_model(scene: Scene, images, *, model: str, lights=None, known=None,
              gauge: bool = True, solver: str = "lm", saturation: float | None = 1.0,
              max_steps: int = 256) -> ModelResult:
    """Fit the unknowns of a protocol model (`phongfit.models.MODELS`, e.g. `"ggx"`) to
    observed linear images of a known scene.

    `known` maps the model's parameter fields to values (`IL` a list with None where unknown,
    or `{k: value}`); saturated and non-finite pixels are left out as in `fit`. With `gauge`,
    the model's gauges are applied (GGX: Ia = 1 when Ia and ra are both free); otherwise the
    parameters they fix are reported undetermined.
    """
    spec = get_model(model)
    num_lights = scene.num_lights
    images = _as_images(images, scene.gbuffer.shape)
    lights_on = _lights_per_image(lights, len(images), num_lights)
    values, free = spec.parse_known(known, num_lights)
    gauges = _apply_gauges(spec, values, free, num_lights) if gauge else ()
    if not free.any():
        raise InputError("every parameter is known: there is nothing to fit", field="known")
    data, start_data, counts, used = _model_data(spec, scene, images, lights_on, values, free,
                                                 saturation)
    rtol, atol = default_tolerances(data.observed.dtype)
    optimiser = make_solver(solver, rtol, atol)
    phi, result, steps, jtj, ssr = _solve(spec, data, start_data, optimiser,
                                          make_solver(solver, max(rtol, 1e-6), max(atol, 1e-8)),
                                          max_steps)
    phi, ssr = np.asarray(phi, dtype=float), float(ssr)
    at_bound = _at_bound(spec, phi, free, num_lights)
    if at_bound.any():  # fix them there and solve the rest; keep that if it fits as well
        fixed = np.where(at_bound, np.round(phi), phi)
        data_b = ModelData(data.terms, data.observed, data.weight, data.lights_on,
                           jnp.asarray(fixed, data.known.dtype),
                           tuple(bool(f) for f in free & ~at_bound))
        solved = _polish(spec, jnp.asarray(fixed, data.known.dtype), data_b, optimiser,
                         max_steps)
        floor = rtol**2 * float(jnp.sum(data.weight * data.observed**2))
        if float(solved[4]) <= ssr * (1 + 1e-6) + floor:
            phi, result, steps, jtj, ssr = (np.asarray(solved[0], dtype=float), solved[1],
                                            steps + int(solved[2]), solved[3],
                                            float(solved[4]))
            free = free & ~at_bound
            gauges += tuple(f"{n} = {phi[i]:g} (at the bound of its range, where the fit with "
                            f"it free was heading)"
                            for i, n in zip(np.flatnonzero(at_bound),
                                            np.asarray(spec.names(num_lights))[at_bound]))
    covariance = np.zeros((free.size, free.size))
    jtj = np.asarray(jtj, dtype=float)
    finite = bool(np.all(np.isfinite(phi)) and np.all(np.isfinite(jtj)) and np.isfinite(ssr))
    if finite:
        covariance[np.ix_(free, free)], _ = _covariance(jtj, ssr, used, phi, free,
                                                        null_tolerance(data.observed.dtype))
    else:  # reported, not raised: nothing about the parameters is known then
        covariance[np.ix_(free, free)] = np.inf
    names = spec.names(num_lights)
    err = np.sqrt(np.clip(np.diag(covariance), 0, None))
    err[np.diag(covariance) == np.inf] = np.inf
    undetermined = tuple(n for n, e in zip(names, err) if not np.isfinite(e))
    converged = bool(result == optx.RESULTS.successful) and finite
    warnings = _left_out_notes(counts) + _bound_notes(spec, phi, free, num_lights)
    if not finite:
        warnings.append("the solver produced non-finite values: the fit failed")
    if not converged:
        warnings.append(f"the solver did not converge ({_result_message(result)})")
    if undetermined:
        warnings.append("not determined by the data: " + ", ".join(undetermined)
                        + "; make one of them known, or add images that show them")
    params = spec.from_vector(jnp.asarray(phi, data.observed.dtype), num_lights)
    return ModelResult(spec.name, params, names, {n: float(e) for n, e in zip(names, err)},
                       covariance, float(np.sqrt(ssr / max(used, 1))), converged, int(steps),
                       _result_message(result), gauges, undetermined,
                       {**counts, "values_used": used}, tuple(warnings))


def _at_bound(spec, phi, free, num_lights: int) -> np.ndarray:
    """Free unit-range entries within 1e-3 of 0 or 1."""
    unit = np.asarray(spec.bounds(num_lights).unit)
    return free & unit & ((phi < 1e-3) | (phi > 1 - 1e-3))


@eqx.filter_jit
def _polish(model, phi0, data: ModelData, solver, max_steps):
    normal_fn = NormalEquations(model)
    bounds = model.bounds(data.lights_on.shape[1])
    phi, result, steps = solve_from(phi0, data, solver, max_steps=max_steps,
                                    normal_fn=normal_fn, bounds=bounds)
    jtj, _, ssr = normal_fn(phi, data)
    return phi, result, steps, jtj, ssr


def _apply_gauges(spec, values, free, num_lights: int) -> tuple[str, ...]:
    """Fix the model's gauges in place in `values`/`free`; their descriptions."""
    fixed = spec.gauges(spec.split(free, num_lights))
    value_parts, free_parts = spec.split(values, num_lights), spec.split(free, num_lights)
    for field, value in fixed.items():
        value_parts[field][...] = value
        free_parts[field][...] = False
    return tuple(f"{field} = {value:g} (the data shows only its product with another "
                 "parameter)" for field, value in fixed.items())


def _bound_notes(spec, phi, free, num_lights: int) -> list[str]:
    """Warnings for free parameters that ended at a bound of their range."""
    notes = []
    values, free_parts = spec.split(phi, num_lights), spec.split(free, num_lights)
    for field in spec.fields():
        value, fitted = np.ravel(values[field]), np.ravel(free_parts[field])
        low = fitted & (value < 1e-4)
        high = fitted & (value > 1 - 1e-4) if spec.ranges[field] == "unit" else low & False
        for side, hit in (("0", low), ("1", high)):
            if hit.any():
                notes.append(f"{field} ended at the bound {side} of its range: the data may "
                             "want a value beyond it (check the known values that constrain "
                             "it, such as absolute light intensities), or another model")
    return notes
