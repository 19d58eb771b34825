"""`fit`: recover the unknown parameters from observed images of a known scene."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import equinox as eqx
import jax.numpy as jnp
import numpy as np
import optimistix as optx

from ._errors import InputError
from ._geometry import padded_size, shading_geometry, take_pixels
from ._identify import Identifiability, analyse, apply_gauges, gauge_fixed, null_tolerance
from ._known import merge_known, parse_known
from ._params import PhongParams, from_vector, param_names, to_vector
from ._render import lights_on_vector
from ._robust import robust_scale, robust_weights
from ._scene import Scene
from ._solve import default_tolerances, make_solver, normal_matrix, residuals, solve
from ._stats import FitData


@dataclasses.dataclass(frozen=True)
class FitResult:
    """The outcome of `fit`.

    - `params`: the fitted `PhongParams` (known values as given, gauges applied).
    - `model`: the reflectance model fitted (see `phongfit.MODELS`).
    - `stderr`: standard errors in the shape of the parameter JSON (0 for known and
      gauge-fixed values, `inf` for undetermined ones).
    - `covariance`: `sigma^2 (J^T J)^-1` over the flat parameter vector (`param_names`),
      with sigma^2 the residual variance; rows of fixed values are 0.
    - `rmse`: root mean square residual over the values used.
    - `steps`, `converged`, `result`: solver steps, whether optimistix reported success, and
      its result message.
    - `identifiability`: what the data determines, the gauges applied, what to make known.
    - `pixels`: counts of pixels (over all images) used and left out (saturated in any
      channel, non-finite, masked out).
    - `warnings`: anything the user should know about this fit.
    - `start`: the data-driven starting parameters.
    """

    params: PhongParams
    model: str
    stderr: dict
    covariance: np.ndarray
    param_names: tuple[str, ...]
    rmse: float
    steps: int
    converged: bool
    result: str
    identifiability: Identifiability
    pixels: dict
    warnings: tuple[str, ...]
    start: PhongParams

    @property
    def ok(self) -> bool:
        """Converged, and every parameter is determined (or gauged)."""
        return self.converged and self.identifiability.determined

    def table(self) -> list[tuple[str, float, float]]:
        """`(name, value, stderr)` per parameter (stderr 0 for known values)."""
        values = np.asarray(to_vector(self.params))
        errors = np.sqrt(np.diag(self.covariance))
        return [(n, float(v), float(e)) for n, v, e in zip(self.param_names, values, errors)]

    def to_dict(self) -> dict:
        """The result JSON: `params` in the spec's parameter format, `stderr` alike, and the
        rest of the report."""
        return {"params": {"model": self.model, **self.params.to_dict()},
                "stderr": self.stderr, "rmse": self.rmse,
                "converged": self.converged, "steps": self.steps, "result": self.result,
                "identifiability": self.identifiability.to_dict(), "pixels": self.pixels,
                "warnings": list(self.warnings), "param_names": list(self.param_names),
                "covariance": [[_json_float(v) for v in row] for row in self.covariance]}


def _json_float(value: float):
    return float(value) if np.isfinite(value) else None


def _as_images(images, shape: tuple[int, int]) -> list[np.ndarray]:
    if isinstance(images, np.ndarray | jnp.ndarray) and np.ndim(images) in (2, 3):
        images = [images]
    out = []
    for i, image in enumerate(images):
        array = np.asarray(image, dtype=np.float64)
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


def _lights_per_image(lights, count: int, num_lights: int) -> np.ndarray:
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


def _fit_data(scene, images, lights_on, known_values, free, usable, saturation,
              model="phong"):
    """`(data, start_data, counts, values_used)`: the fit's data over every usable pixel, and
    the subsample the start searches h on."""
    geometry = shading_geometry(scene, model=model)
    observed, weight, counts = observations(images, np.asarray(geometry.index),
                                            np.asarray(geometry.valid), usable, saturation)
    dtype = jnp.result_type(float)
    data = FitData(geometry, jnp.asarray(observed, dtype), jnp.asarray(weight[..., None], dtype),
                   jnp.asarray(lights_on, dtype),
                   jnp.asarray(np.nan_to_num(known_values), dtype),
                   tuple(bool(f) for f in free))
    return data, _start_data(data, weight.any(axis=0)), counts, int(weight.sum()) * 3


def observations(images, index, valid, usable, saturation):
    """`(observed, weight, counts)` at the pixels `index` (`valid` False on padding):
    the values `(images, pixels, 3)` (0 where not finite), which pixels of which image are
    used, and how many were left out and why. A pixel with any channel saturated or
    non-finite is left out whole."""
    observed = np.stack([im.reshape(-1, 3)[index] for im in images])
    inside = valid[None, :] & np.ones(observed.shape[:2], bool)
    if usable is not None:
        inside &= np.asarray(usable).reshape(len(images) if np.ndim(usable) == 3 else 1,
                                             -1)[:, index]
    finite = np.all(np.isfinite(observed), axis=-1)
    saturated = (np.any(np.where(np.isfinite(observed), observed, 0) >= saturation, axis=-1)
                 if saturation is not None else np.zeros_like(finite))
    weight = inside & finite & ~saturated
    counts = {"used": int(weight.sum()), "saturated": int((saturated & inside).sum()),
              "nonfinite": int((~finite & inside).sum()),
              "masked_out": int((valid[None] & ~inside).sum())}
    if not weight.any():
        raise InputError("no usable pixel: every masked pixel is saturated, non-finite or "
                         "masked out", field="images")
    return np.where(np.isfinite(observed), observed, 0), weight, counts


def _start_data(data: FitData, used: np.ndarray) -> FitData:
    """The pixels the start searches h on: every pixel when there are few, else the
    brightest-highlight pixels (largest R.V) and an even sample of the rest."""
    geometry = data.geometry
    chosen = start_rows(used, geometry.spec_weight, geometry.log_base)
    if chosen is None:
        return data
    take, valid = chosen
    return _take(data, jnp.asarray(take), jnp.asarray(valid))


def start_rows(used: np.ndarray, spec_weight, log_base):
    """`(take, valid)`, rows of a pixel subsample padded to a bucketed size, or None where
    there are few pixels: the `START_HIGHLIGHT_PIXELS` of the highest lobe cosine
    (`log_base`, where `spec_weight` > 0) and an even sample of the rest."""
    rows = np.flatnonzero(used)
    if rows.size <= START_PIXELS:
        return None
    spec_weight, log_base = np.asarray(spec_weight), np.asarray(log_base)
    base = np.max(np.where(spec_weight > 0, log_base, -np.inf), axis=1)[rows]
    top = np.argpartition(-base, START_HIGHLIGHT_PIXELS)[:START_HIGHLIGHT_PIXELS]
    rest = np.setdiff1d(np.arange(rows.size), top, assume_unique=True)
    stride = -(-rest.size // (START_PIXELS - START_HIGHLIGHT_PIXELS))
    chosen = np.sort(rows[np.concatenate([top, rest[::stride]])])
    size = padded_size(chosen.size)
    take = np.zeros(size, dtype=np.int32)
    take[: chosen.size] = chosen
    return take, np.arange(size) < chosen.size


@eqx.filter_jit
def _take(data: FitData, take, valid) -> FitData:
    keep = valid.astype(data.weight.dtype)[None, :, None]
    return FitData(take_pixels(data.geometry, take, valid), data.observed[:, take],
                   data.weight[:, take] * keep, data.lights_on, data.known, data.free)


def _covariance(jtj, ssr, values_used, phi, fitted, tol):
    """`sigma^2 (J^T J)^+` over the `fitted` entries, in the scaled coordinates where the null
    directions were found; entries along null directions get infinite variance."""
    scale = np.maximum(np.abs(phi[fitted]), 1e-3)
    scaled = jtj[np.ix_(fitted, fitted)] * scale[:, None] * scale[None, :]
    values, vectors = np.linalg.eigh(scaled)
    keep = np.sqrt(np.clip(values, 0, None)) > tol * np.sqrt(max(values.max(), 1e-300))
    sigma2 = ssr / max(values_used - int(keep.sum()), 1)
    inverse = (vectors[:, keep] / values[keep]) @ vectors[:, keep].T
    cov = sigma2 * inverse * scale[:, None] * scale[None, :]
    # Any parameter with a part in a null direction has infinite variance; a part of 1% of
    # the direction (weight 1e-4) is far above rounding. A looser cut left parameters that
    # share a null direction with several others (Strauss's c, s and m without a highlight)
    # with a pseudo-inverse variance of 1e-26 instead.
    null_weight = np.sum(vectors[:, ~keep] ** 2, axis=1)
    undetermined = null_weight > 1e-4
    cov[undetermined, :] = np.inf
    cov[:, undetermined] = np.inf
    return cov, sigma2


def _stderr_dict(variance: np.ndarray, num_lights: int) -> dict:
    err = np.sqrt(variance)
    out = {"ra": err[0:3], "rd": err[3:6], "rs": err[6:9], "h": err[9], "Ia": err[10:13],
           "IL": err[13:].reshape(num_lights, 3)}
    return {k: (_json_float(v) if np.ndim(v) == 0 else
                [[_json_float(x) for x in row] for row in v] if np.ndim(v) == 2 else
                [_json_float(x) for x in v]) for k, v in out.items()}


def fit(scene, images=None, *, lights=None, known=None, mask=None, model: str = "phong",
        solver: str = "lm",
        gauge: bool = True, saturation: float | None = 1.0, loss: str = "linear",
        loss_scale: float | None = None, max_steps: int = 256,
        rtol: float | None = None, atol: float | None = None,
        callback: Callable[[float], None] | None = None) -> FitResult:
    """Fit the Phong parameters that are not known to observed images of a known scene.

    **Arguments:**

    - `scene`: a `Scene`, or a loaded `Dataset` (then its images, lights and known values are
      used and `images` is left out).
    - `images`: one linear `(H, W, 3)` image (or `(H, W)` grey), or a list of them.
    - `lights`: for each image, the indices of the lights that were on (default: all).
    - `known`: known values, `{"Ia": 0.3, "IL": [[0.7, 0.7, 0.7], None]}`; the rest is fitted.
    - `mask`: optional `(H, W)` (or per image `(n, H, W)`) usable pixels, on top of the
      G-buffer's mask.
    - `model`: the reflectance model, one of `phongfit.MODELS` (default `"phong"`).
    - `solver`: `"lm"` (Levenberg-Marquardt), `"gauss-newton"`, `"dogleg"` or `"bfgs"`.
    - `gauge`: apply the documented gauges (Ia = 1, IL of one light = 1) to directions the
      data cannot tell; if False, such parameters are reported undetermined instead.
    - `saturation`: values at or above this (linear) are left out; None keeps them.
    - `loss`: `"linear"` (least squares), or `"huber"` / `"cauchy"` for data with outliers
      (iteratively reweighted; see `phongfit._robust`). `loss_scale` fixes the residual scale
      (default: from the data, 1.4826 * MAD).
    - `max_steps`, `rtol`, `atol`: solver limits and tolerances (defaults by precision).
    - `callback`: called with the sum of squared residuals at each solver evaluation.

    **Returns:** a `FitResult`. Non-convergence and undetermined parameters are reported in
    it, not raised; bad input raises `InputError`.
    """
    if images is None and hasattr(scene, "images") and hasattr(scene, "scene"):
        dataset = scene
        scene = dataset.scene
        images = [entry.pixels for entry in dataset.images]
        lights = [entry.lights for entry in dataset.images]
        known = merge_known(dataset.known, known)
    if not isinstance(scene, Scene):
        raise InputError("expected a Scene or a Dataset", field="scene")
    num_lights = scene.num_lights
    images = _as_images([] if images is None else images, scene.gbuffer.shape)
    lights_on = _lights_per_image(lights, len(images), num_lights)
    known_values, free = parse_known(known, num_lights)
    if not free.any():
        raise InputError("every parameter is known: there is nothing to fit", field="known")
    usable = None if mask is None else np.asarray(mask, bool)
    data, start_data, counts, values_used = _fit_data(scene, images, lights_on, known_values,
                                                      free, usable, saturation, model)
    dtype = data.observed.dtype
    default_rtol, default_atol = default_tolerances(dtype)
    optimiser = make_solver(solver, rtol or default_rtol, atol or default_atol)
    solved = solve(data, start_data, optimiser, max_steps=max_steps, callback=callback)
    notes = []
    if loss != "linear":
        solved, data, notes = _reweight(solved, data, start_data, optimiser, loss, loss_scale,
                                        max_steps=max_steps, callback=callback)
    notes = _left_out_notes(counts) + notes
    return _report(solved, data, counts, values_used, gauge=gauge, notes=notes)


def _left_out_notes(counts: dict) -> list[str]:
    """Warnings for the pixels `_fit_data` left out."""
    return [f"{counts[key]} {what} left out" for key, what in
            (("saturated", "saturated pixel(s) (a channel >= the saturation level)"),
             ("nonfinite", "non-finite pixel(s) (NaN or Inf)")) if counts[key]]


ROBUST_ROUNDS = 20


def _reweight(solved, data: FitData, start_data: FitData, optimiser, loss, loss_scale, *,
              max_steps, callback):
    """Iteratively reweighted least squares from the plain least-squares solution."""
    base = np.broadcast_to(np.asarray(data.weight), data.observed.shape) > 0
    used = base
    weights = base.astype(float)
    for rounds in range(1, ROBUST_ROUNDS + 1):
        residual = np.asarray(residuals(solved.phi, data))
        scale = loss_scale or robust_scale(residual[used])
        new = robust_weights(residual, loss, scale) * base
        data = eqx.tree_at(lambda d: d.weight, data, jnp.asarray(new, data.observed.dtype))
        solved = solve(data, start_data, optimiser, max_steps=max_steps, callback=callback)
        change, weights = np.max(np.abs(new - weights)), new
        if change < 1e-3:
            break
    down = int(((weights < 0.5) & base).sum())
    return solved, data, [f"{loss} loss: residual scale {scale:.3g}, {rounds} reweighting "
                          f"rounds, {down} values down-weighted below 1/2"]


def _report(solved, data: FitData, counts: dict, values_used: int, *, gauge: bool,
            notes=()):
    free = np.asarray(data.free)
    num_lights = data.num_lights
    lights_used = np.asarray(data.lights_on).any(axis=0)
    phi = np.asarray(solved.phi, dtype=float)
    tol = null_tolerance(data.observed.dtype)
    warnings = list(notes)
    moved = False
    if not np.all(np.isfinite(phi)):
        warnings.append("the solver produced non-finite parameters; the start is reported")
        phi, moved = np.asarray(solved.start, dtype=float), True
    report, applied = analyse(np.asarray(solved.jtj), phi, free, lights_used, tol=tol,
                              gauge=gauge)
    phi = apply_gauges(phi, applied, lights_used)
    fitted = free.copy()
    fitted[gauge_fixed(applied, lights_used)] = False
    if applied or moved:  # the normal matrix is needed where the parameters now are
        jtj, ssr = normal_matrix(jnp.asarray(phi, data.observed.dtype), data)
    else:
        jtj, ssr = solved.jtj, solved.ssr
    jtj, ssr = np.asarray(jtj, dtype=float), float(ssr)
    cov_fitted, _ = _covariance(jtj, ssr, values_used, phi, fitted, tol)
    covariance = np.zeros((free.size, free.size))
    covariance[np.ix_(fitted, fitted)] = cov_fitted
    stderr = _stderr_dict(np.diag(covariance), num_lights)
    names = param_names(num_lights)
    converged = bool(solved.result == optx.RESULTS.successful)
    message = _result_message(solved.result)
    if not converged:
        warnings.append(f"the solver did not converge ({message})")
    relative = np.sqrt(np.diag(covariance)) / np.maximum(np.abs(phi), 1e-12)
    poor = [names[i] for i in np.flatnonzero(fitted) if np.isfinite(relative[i])
            and relative[i] > 0.5]
    if poor:
        warnings.append("poorly determined (standard error over half the value): "
                        + ", ".join(poor))
    warnings.extend(report.messages)
    params = from_vector(jnp.asarray(phi, data.observed.dtype))
    start = from_vector(jnp.asarray(np.asarray(solved.start), data.observed.dtype))
    return FitResult(
        params=params, model=data.geometry.model, stderr=stderr, covariance=covariance,
        param_names=names,
        rmse=float(np.sqrt(ssr / max(values_used, 1))), steps=int(solved.steps),
        converged=converged, result=message,
        identifiability=report, pixels=counts, warnings=tuple(warnings), start=start,
    )


def _result_message(result) -> str:
    if result == optx.RESULTS.successful:
        return "successful"
    for name in ("nonlinear_max_steps_reached", "nonlinear_divergence",
                 "singular", "breakdown", "stagnation", "max_steps_reached"):
        member = getattr(optx.RESULTS, name, None)
        if member is not None and result == member:
            return name
    return "failed"

