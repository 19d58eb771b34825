"""From a solve to what the user reads: gauges applied, covariance and standard errors, what
the data leaves undetermined, parameters at a bound of their range, and warnings."""

from __future__ import annotations

import dataclasses

import equinox as eqx
import jax.numpy as jnp
import numpy as np
import optimistix as optx

from .._data import moving, spread_ties
from .._lookahead import NEAR_BOUND
from ..models import NormalEquations
from ._identify import (
    Identifiability,
    analyse,
    apply_gauges,
    gauge_fixed,
    null_tolerance,
    tied_gauges,
)

POOR = 0.5  # a standard error above this fraction of the value is "poorly determined"


def json_float(value: float):
    return float(value) if np.isfinite(value) else None


def information_inverse(jtj, phi, fitted, tol):
    """`((J^T J)^+, rank)` over the `fitted` entries, in the scaled coordinates where the null
    directions are found; entries along null directions get infinite variance."""
    scale = np.maximum(np.abs(phi[fitted]), 1e-3)
    scaled = jtj[np.ix_(fitted, fitted)] * scale[:, None] * scale[None, :]
    values, vectors = np.linalg.eigh(scaled)
    keep = np.sqrt(np.clip(values, 0, None)) > tol * np.sqrt(max(values.max(), 1e-300))
    inverse = (vectors[:, keep] / values[keep]) @ vectors[:, keep].T
    inverse = inverse * scale[:, None] * scale[None, :]
    # Any parameter with a part in a null direction has infinite variance; a part of 1% of
    # the direction (weight 1e-4) is far above rounding. A looser cut left parameters that
    # share a null direction with several others (Strauss's c, s and m without a highlight)
    # with a pseudo-inverse variance of 1e-26 instead.
    null_weight = np.sum(vectors[:, ~keep] ** 2, axis=1)
    undetermined = null_weight > 1e-4
    inverse[undetermined, :] = np.inf
    inverse[:, undetermined] = np.inf
    return inverse, int(keep.sum())


def covariance(jtj, ssr, values_used, phi, fitted, tol):
    """`sigma^2 (J^T J)^+` over the `fitted` entries (`information_inverse`), sigma^2 the
    residual variance."""
    inverse, rank = information_inverse(jtj, phi, fitted, tol)
    sigma2 = ssr / max(values_used - rank, 1)
    infinite = np.isinf(inverse)
    cov = sigma2 * np.where(infinite, 0, inverse)  # sigma^2 = 0 (exact data) times inf
    cov[infinite] = np.inf
    return cov, sigma2


def left_out_notes(counts: dict) -> list[str]:
    """Warnings for the pixels the observations left out."""
    return [f"{counts[key]} {what} left out" for key, what in
            (("saturated", "saturated pixel(s) (a channel >= the saturation level)"),
             ("nonfinite", "non-finite pixel(s) (NaN or Inf)")) if counts[key]]


def result_message(result) -> str:
    if result == optx.RESULTS.successful:
        return "successful"
    for name in ("nonlinear_max_steps_reached", "nonlinear_divergence",
                 "singular", "breakdown", "stagnation", "max_steps_reached"):
        member = getattr(optx.RESULTS, name, None)
        if member is not None and result == member:
            return name
    return "failed"


@eqx.filter_jit
def normal_matrix(model, phi, data):
    """`(J^T J, |r|^2)` at the physical `phi`."""
    jtj, _, ssr = NormalEquations(model)(phi, data)
    return jtj, ssr


def stderr_by_field(model, err: np.ndarray, num_lights: int) -> dict:
    """Standard errors in the shape of the parameter JSON (None where infinite)."""
    out = {}
    for field, value in model.split(err, num_lights).items():
        value = np.asarray(value)
        out[field] = (json_float(value) if value.ndim == 0 else
                      [json_float(x) for x in value] if value.ndim == 1 else
                      [[json_float(x) for x in row] for row in value])
    return out


@dataclasses.dataclass(frozen=True)
class Report:
    """What `report` works out; `fit` puts it into a `FitResult`."""

    phi: np.ndarray
    covariance: np.ndarray
    identifiability: object
    rmse: float
    converged: bool
    warnings: tuple[str, ...]


def report(model, solved, data, values_used: int, *, gauge: bool, notes=(),
           bound_sentences=()) -> Report:
    """Gauges, covariance and warnings at the solution `solved` (`phongfit._solve.Solved`)."""
    free = np.asarray(data.free)
    num_lights = data.num_lights
    lights_used = np.asarray(data.image_lights).any(axis=0)
    tol = null_tolerance(data.observed.dtype)
    warnings = list(notes)
    phi, jtj, ssr = (np.asarray(solved.phi, dtype=float), np.asarray(solved.jtj, dtype=float),
                     float(solved.ssr))
    moved = False
    if not np.all(np.isfinite(phi)):
        warnings.append("the solver produced non-finite parameters: the fit failed, and the "
                        "start is reported")
        phi, moved = np.asarray(solved.start, dtype=float), True
        jtj, ssr = map(np.asarray, normal_matrix(model, jnp.asarray(phi, data.known.dtype),
                                                 data))
        jtj, ssr = jtj.astype(float), float(ssr)
    names = model.names(num_lights)
    if not (np.all(np.isfinite(jtj)) and np.isfinite(ssr)):
        return _failed(model, phi, free, names, ssr, values_used, warnings)
    candidates = tied_gauges(model.gauge_candidates(moving(data), num_lights, lights_used),
                             data, names)
    identifiability, applied = analyse(
        jtj, phi, free, names=names, candidates=candidates,
        lights_used=lights_used, highlight_fields=model.highlight_fields, tol=tol, gauge=gauge)
    identifiability = dataclasses.replace(
        identifiability, gauges=identifiability.gauges + tuple(bound_sentences))
    phi = apply_gauges(phi, applied)
    fitted = free.copy()
    fitted[gauge_fixed(applied)] = False
    if applied:  # the normal matrix where the parameters now are
        jtj, ssr = normal_matrix(model, jnp.asarray(phi, data.known.dtype), data)
        jtj, ssr = np.asarray(jtj, dtype=float), float(ssr)
    cov = np.zeros((free.size, free.size))
    cov[np.ix_(fitted, fitted)], _ = covariance(jtj, ssr, values_used, phi, fitted, tol)
    cov = spread_ties(cov, data.tie, data.tie_ratio)
    converged = bool(solved.result == optx.RESULTS.successful) and not moved
    if not converged and not moved:
        warnings.append(f"the solver did not converge ({result_message(solved.result)})")
    relative = np.sqrt(np.diag(cov)) / np.maximum(np.abs(phi), 1e-12)
    poor = [names[i] for i in np.flatnonzero(fitted) if np.isfinite(relative[i])
            and relative[i] > POOR]
    if poor:
        warnings.append("poorly determined (standard error over half the value): "
                        + ", ".join(poor))
    warnings.extend(identifiability.messages)
    warnings.extend(bound_notes(model, phi, fitted, num_lights))
    return Report(phi, cov, identifiability, float(np.sqrt(ssr / max(values_used, 1))),
                  converged, tuple(warnings))


def _failed(model, phi, free, names, ssr, values_used, warnings) -> Report:
    cov = np.zeros((free.size, free.size))
    cov[np.ix_(free, free)] = np.inf
    undetermined = tuple(n for n, f in zip(names, free) if f)
    warnings.append("the normal equations are not finite there: nothing about the fitted "
                    "parameters is known")
    identifiability = Identifiability((), (), undetermined, ())
    rmse = float(np.sqrt(ssr / max(values_used, 1))) if np.isfinite(ssr) else float("nan")
    return Report(phi, cov, identifiability, rmse, False, tuple(warnings))


def at_bound(model, phi, free, num_lights: int) -> np.ndarray:
    """Free unit-range entries within `NEAR_BOUND` of 0 or 1, and free entries on a softplus
    map within `NEAR_BOUND**3` of its lower bound, where its slope is too small for a solve
    to move them: a light's intensity that the projection's linear solve held at 0."""
    bounds = model.bounds(num_lights)
    unit, lower = np.asarray(bounds.unit), np.asarray(bounds.lower)
    return free & np.where(unit, (phi < NEAR_BOUND) | (phi > 1 - NEAR_BOUND),
                           phi - lower < NEAR_BOUND**3)


def bound_of(model, phi, num_lights: int) -> np.ndarray:
    """The bound each entry at one lies at (`at_bound`): 0 or 1 on the unit range, else the
    softplus map's lower bound."""
    bounds = model.bounds(num_lights)
    return np.where(np.asarray(bounds.unit), np.round(phi), np.asarray(bounds.lower))


def bound_notes(model, phi, fitted, num_lights: int) -> list[str]:
    """Warnings for fitted parameters that ended at a bound of their range."""
    notes = []
    values, fitted_parts = model.split(phi, num_lights), model.split(fitted, num_lights)
    for field in model.fields():
        value, mask = np.ravel(values[field]), np.ravel(fitted_parts[field])
        low = mask & (value < 1e-4) if model.ranges[field] == "unit" else mask & False
        high = mask & (value > 1 - 1e-4) if model.ranges[field] == "unit" else low
        for side, hit in (("0", low), ("1", high)):
            if hit.any():
                notes.append(f"{field} ended at the bound {side} of its range: the data may "
                             "want a value beyond it (check the known values that constrain "
                             "it, such as absolute light intensities), or another model")
    return notes


def common_scale(spec, phi, data) -> tuple[float, ...] | None:
    """Per channel, the tied lights' fitted intensity over their given one (None without
    ties; NaN in a channel where no intensity is given above 0)."""
    if not data.tie:
        return None
    tie, known = np.asarray(data.tie), np.asarray(data.known, float)
    out = []
    for column in spec.index("IL", data.num_lights).T:
        anchors = [int(tie[i]) for i in column if tie[i] >= 0]
        out.append(float(phi[anchors[0]] / known[anchors[0]]) if anchors else float("nan"))
    return tuple(out)
