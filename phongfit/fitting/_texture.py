"""Textured diffuse: a per-pixel diffuse colour fitted with the global ra, rs, h and intensities.

For given global parameters the model is linear in each pixel's own rd (per channel), so rd is
eliminated in closed form (variable projection, Golub and Pereyra 1973):

    rd[p, c] = sum_i w D[i,p,c] (y - Ia ra - rs S)[i,p,c] / sum_i w D[i,p,c]^2,

with D and S the diffuse and specular factors summed over the lights on in image i. The
solver then sees only the global parameters. It gets them through the same compressed
residual as the untextured fit (`phongfit._solve`), from:

- the exact gradient: by the envelope theorem, the gradient of the eliminated problem is the
  model's gradient with rd held at its optimum;
- Kaufman's J^T J (Kaufman 1975): the model's Jacobian with each pixel's rd direction
  (D over the images) projected out, formed from per-channel Gram matrices.

The Jacobian is pixels x globals, never pixels x pixels. Separating rd from the ambient term
needs images with different lights.
"""

from __future__ import annotations

import functools
import operator

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx

from .._custom_types import ChannelMajor, LightsOn, ParamVector
from .._data import ModelData
from .._errors import InputError
from .._geometry import ShadingGeometry
from .._params import H_INDEX, PhongParams, from_vector
from .._solve import default_tolerances, make_solver, solve_from
from .._start import start
from ..models import get_model
from ..models._base import relative_intensities
from . import _texture_model
from ._bounds import settle_bounds
from ._identify import analyse, apply_gauges, gauge_fixed, null_tolerance
from ._observe import as_images, lights_per_image, model_data, phong_data
from ._report import covariance as covariance_of
from ._report import left_out_notes, stderr_by_field
from ._result import FitResult

RD = slice(3, 6)
# A second colour within this many sigma^2 of a pixel's (3 standard errors) is not ruled out.
AMBIGUOUS = 9.0


class TexturedData(eqx.Module):
    """A textured fit's data, channel-major (the layout in which XLA on CPU forms the
    per-channel Gram matrices fastest): `observed[c, i, p]` and `weight[c, i, p]`, with
    the geometry, lights, known values and free pattern as in `ModelData` (rd not free)."""

    geometry: ShadingGeometry
    observed: ChannelMajor
    weight: ChannelMajor
    lights_on: LightsOn
    known: ParamVector
    free: tuple[bool, ...] = eqx.field(static=True)

    @property
    def num_lights(self) -> int:
        return self.lights_on.shape[1]


def _textured_data(data: ModelData) -> TexturedData:
    channel_major = lambda a: jnp.moveaxis(  # noqa: E731
        jnp.broadcast_to(a, data.observed.shape), -1, 0)
    free = list(data.free)
    free[RD] = [False] * 3
    return TexturedData(data.geometry, channel_major(data.observed),
                        channel_major(data.weight), data.lights_on,
                        data.known.at[RD].set(0.0), tuple(free))


# XLA on CPU reduces a short axis (images, lights) about ten times slower than it adds the
# slices, and stacks columns into a trailing axis slowly: so sums over images and lights are
# written out as chains of adds, and the Gram matrices as one long reduction per pair of
# columns. Shapes are static, so this unrolls over images and lights at trace time.


def _over_lights(weights, factor):
    """`sum_k weights[c, i, k] factor[p, k]`, `(channels, images, pixels)`."""
    return functools.reduce(operator.add, (weights[:, :, k, None] * factor[None, None, :, k]
                                           for k in range(factor.shape[1])))


def _over_images(values):
    """`values (channels, images, pixels)` summed over images."""
    return functools.reduce(operator.add, (values[:, i] for i in range(values.shape[1])))


def _total(values):
    """Per channel, the sum over everything else: `(channels,)`."""
    return jnp.sum(values.reshape(values.shape[0], -1), axis=1)


def _gram(columns, weight, total=_total):
    """`G[c, a, b] = total(weight columns[a] columns[b])`, one reduction per pair."""
    size = len(columns)
    entries = {}
    for a in range(size):
        for b in range(a, size):
            entries[a, b] = entries[b, a] = total(weight * columns[a] * columns[b])
    return jnp.stack([jnp.stack([entries[a, b] for b in range(size)], -1)
                      for a in range(size)], -2)


def _factors(params: PhongParams, data: TexturedData):
    """The diffuse and specular sums over the lights on, and d specular / dh: each
    `(channels, images, pixels)`; and the per-light specular factor `(pixels, lights)`."""
    geometry = data.geometry
    spec = geometry.specular(params.h)
    weights = data.lights_on[None] * params.IL.T[:, None, :]  # channels, images, lights
    sums = [_over_lights(weights, f)
            for f in (geometry.diffuse, spec, geometry.specular_dh(params.h))]
    return (*sums, spec)


def _albedo(params: PhongParams, data: TexturedData, diffuse, specular):
    """Each pixel's least-squares rd, `(channels, pixels)`, and `den = sum_i w D^2`."""
    rest = (data.observed - (params.Ia * params.ra)[:, None, None]
            - params.rs[:, None, None] * specular)
    num = _over_images(data.weight * diffuse * rest)
    den = _over_images(data.weight * diffuse**2)
    return jnp.where(den > 0, num / jnp.where(den > 0, den, 1), 0), den


class _Terms(eqx.Module):
    """The pieces of the eliminated problem at one point (see `textured_normal_equations`)."""

    params: PhongParams
    albedo: jax.Array  # channels, pixels
    den: jax.Array  # channels, pixels
    columns: list  # 3 + M of (channels, images, pixels)
    along: list  # 3 + M of (channels, pixels)
    residual: jax.Array  # channels, images, pixels


def _terms(phi, data: TexturedData) -> _Terms:
    params = from_vector(phi)
    diffuse, s_sum, s_dh, spec = _factors(params, data)
    albedo, den = _albedo(params, data, diffuse, s_sum)
    on, w = data.lights_on, data.weight
    columns = [jnp.ones_like(s_sum), s_sum, s_dh] + [
        on[None, :, k, None] * (albedo * data.geometry.diffuse[:, k]
                                + params.rs[:, None] * spec[:, k])[:, None]
        for k in range(data.num_lights)]
    residual = ((params.Ia * params.ra)[:, None, None] + albedo[:, None] * diffuse
                + params.rs[:, None, None] * s_sum - data.observed)
    along = [_over_images(w * diffuse * f) for f in columns]
    return _Terms(params, albedo, den, columns, along, residual)


def _inverse(den):
    return jnp.where(den > 0, 1 / jnp.where(den > 0, den, 1), 0)


def textured_normal_equations(phi, data: TexturedData):
    """`(J^T J, J^T r, |r|^2)` of the eliminated problem (see the module docstring).

    Per channel the model's Jacobian has 3 + M distinct columns F: the ambient term, the
    specular sum S (for rs), its h-derivative (for h), and one per light (for IL_k). With
    b[p] = sum_i w D F and den[p] = sum_i w D^2, Kaufman's projected Gram matrix is
    sum_ip w F F^T - sum_p b b^T / den: no Jacobian of pixels x parameters is formed."""
    return _normal_equations(_terms(phi, data), data)


def _normal_equations(t: _Terms, data: TexturedData):
    w = data.weight
    gram = (_gram(t.columns, w)
            - _gram(t.along, _inverse(t.den), total=lambda v: jnp.sum(v, axis=1)))
    grad = jnp.stack([_total(w * t.residual * f) for f in t.columns], -1)
    mapping = _column_map(t.params, data.num_lights)  # channels, 3 + M, params
    jtj = jnp.einsum("caj,cab,cbk->jk", mapping, gram, mapping)
    jtr = jnp.einsum("caj,ca->j", mapping, grad)
    return jtj, jtr, jnp.sum(w * t.residual**2)


def _albedo_jacobian(t: _Terms, data: TexturedData):
    """`d albedo[c, p] / d phi`, `(channels, pixels, params)`: from the albedo's normal
    equation, `-b[p] . (d F / d phi) / den[p]`."""
    mapping = _column_map(t.params, data.num_lights)
    along = jnp.stack(t.along, -1)  # channels, pixels, 3 + M
    return -jnp.einsum("cpa,caj->cpj", along, mapping) * _inverse(t.den)[..., None]


def _column_map(params: PhongParams, num_lights: int):
    """d I / d phi_j = F[a] * mapping[c, a, j]: which parameter each column belongs to."""
    size = 13 + 3 * num_lights
    rows = []
    for c in range(3):
        ambient = jnp.zeros(size).at[c].set(params.Ia[c]).at[10 + c].set(params.ra[c])
        specular = jnp.zeros(size).at[6 + c].set(1.0)
        exponent = jnp.zeros(size).at[H_INDEX].set(params.rs[c])
        lights = [jnp.zeros(size).at[13 + 3 * k + c].set(1.0) for k in range(num_lights)]
        rows.append(jnp.stack([ambient, specular, exponent, *lights]))
    return jnp.stack(rows).astype(params.IL.dtype)


def _solve_textured(phi0, data: TexturedData, solver, max_steps: int):
    return solve_from(phi0.at[RD].set(0.0), data, solver, max_steps=max_steps,
                      normal_fn=textured_normal_equations)


@eqx.filter_jit
def _solve(data: ModelData, start_data: ModelData, solver, loose_solver, max_steps: int):
    """The untextured linear start on the start subsample, the textured fit there (to the
    looser tolerances of `loose_solver`: it only has to reach the basin), then on every
    pixel: `(phi, converged, steps, textured data, what `_at` gives at phi)`."""
    first = start(start_data)
    phi0, _, _ = _solve_textured(first, _textured_data(start_data), loose_solver, max_steps)
    textured = _textured_data(data)
    phi, result, steps = _solve_textured(phi0, textured, solver, max_steps)
    return (phi, result == optx.RESULTS.successful, steps, textured, _at(phi, textured),
            first)


@eqx.filter_jit
def _at(phi, data: TexturedData):
    """J^T J, |r|^2, the albedo, den and the albedo's Jacobian, each pixels first."""
    t = _terms(phi, data)
    jtj, _, ssr = _normal_equations(t, data)
    return jtj, ssr, t.albedo.T, t.den.T, jnp.swapaxes(_albedo_jacobian(t, data), 0, 1)


@eqx.filter_jit
def _spread(albedo_jac, covariance):
    """`J C J^T` per albedo value; `inf` where it depends on an undetermined parameter (an
    infinite variance in `covariance`)."""
    undetermined = ~jnp.isfinite(jnp.diagonal(covariance))
    finite = jnp.where(undetermined[:, None] | undetermined[None, :], 0, covariance)
    spread = jnp.sum((albedo_jac @ finite) * albedo_jac, axis=-1)
    return jnp.where(jnp.any((albedo_jac != 0) & undetermined, axis=-1), jnp.inf, spread)


def _problem(scene, images, lights, known, saturation, model="phong"):
    """`(spec, data, start_data, counts, values_used)`, the texture field free in the data,
    after checking what a textured fit needs: for the Phong family `phong_data`'s, for
    every other model `model_data`'s."""
    spec = get_model(model)
    if spec.texture is None:
        raise InputError(f"a texture is a per-pixel map of one of a model's colours; the "
                         f"{model} model has none that this fit can map", field="model")
    images = as_images(images, scene.gbuffer.shape)
    if len(images) < 2:
        raise InputError(f"a textured fit needs two or more images with different lights on: "
                         f"with one, each pixel's {spec.texture} absorbs the ambient term",
                         field="images")
    known = dict(known or {})
    if relative_intensities(known):
        raise InputError("a textured fit takes absolute light intensities; with "
                         '"IL_scale": "free" the common scale trades against the albedo map',
                         field="known.IL_scale")
    if known.get(spec.texture) is not None:
        raise InputError(f"{spec.texture} is the texture being fitted; it cannot be known",
                         field="known")
    lights_on = lights_per_image(lights, len(images), scene.num_lights)
    values, free = spec.parse_known(known, scene.num_lights)
    if spec.texture_closed_form:
        return (spec, *phong_data(scene, images, lights_on, values, free, None, saturation,
                                  model))
    return spec, *model_data(spec, scene, images, lights_on, values, free, None, saturation)


def fit_textured(scene, images, *, lights=None, known=None, model: str = "phong",
                 saturation=1.0, gauge: bool = True,
                 max_steps: int = 100):
    """Fit a per-pixel colour map (the model's `texture` field: rd for the Phong family,
    base_color for GGX) with the global parameters.

    Takes the scene, two or more images with different lights on (`lights`, per image), the
    known values (the texture field may not be among them), the model (one of
    `phongfit.MODELS` that names a texture), the saturation level and `gauge` (as in `fit`:
    with no Ia or IL known, the documented gauges fix the scales). The start is the
    untextured start (for models other than the Phong family, the untextured fit), refined
    by the textured fit on a pixel subsample (the one `fit` searches h on); the fit on every
    pixel then takes a few steps from there.
    """
    spec, data, start_data, counts, used = _problem(scene, images, lights, known, saturation,
                                                    model)
    rtol, atol = default_tolerances(data.observed.dtype)
    solver, loose = make_solver("lm", rtol, atol), make_solver("lm", max(rtol, 1e-6),
                                                               max(atol, 1e-8))
    notes = []
    if spec.texture_closed_form:  # the Phong family's closed form
        phi, converged, steps, fixed, at_phi, phi0 = _solve(data, start_data, solver, loose,
                                                            max_steps)
        again = lambda phi: _at(phi, fixed)  # noqa: E731
    else:
        solved, fixed = _texture_model.solve(spec, data, start_data, solver, loose,
                                             max_steps)
        # A unit-range parameter heading for a bound (metallic = 0) is settled there.
        solved, fixed, sentences, bound = settle_bounds(
            spec, solved, fixed, solver, rtol, max_steps,
            _texture_model.TexturedNormalEquations(spec))
        notes = list(sentences) + list(bound)
        phi, phi0, steps = solved.phi, solved.start, solved.steps
        converged = solved.result == optx.RESULTS.successful
        again = lambda phi: _texture_model.at(spec, phi, fixed)  # noqa: E731
        at_phi = again(phi)
    num_lights = scene.num_lights
    start_params = spec.from_vector(jnp.asarray(phi0, data.observed.dtype), num_lights)
    lights_used = np.asarray(data.lights_on).any(axis=0)
    tol = null_tolerance(data.observed.dtype)
    phi = np.asarray(phi, dtype=float)
    free = np.asarray(fixed.free)
    report, applied = analyse(
        np.asarray(at_phi[0]), phi, free, names=spec.names(num_lights),
        candidates=spec.gauge_candidates(free, num_lights, lights_used),
        lights_used=lights_used, highlight_fields=spec.highlight_fields, tol=tol, gauge=gauge)
    if applied:  # the same images in the gauge; the albedo follows the colour's scale
        phi = apply_gauges(phi, applied)
        at_phi = again(jnp.asarray(phi, data.observed.dtype))
    fitted = free.copy()
    fitted[gauge_fixed(applied)] = False
    params, albedo, albedo_err, covariance, rmse, ambiguous = _estimates(
        spec, phi, at_phi, fitted, used, tol, num_lights)
    if ambiguous:
        lit = int(np.sum(np.isfinite(albedo_err))) + ambiguous
        notes.append(f"{ambiguous} of {lit} albedo values have a second {spec.texture} that "
                     f"fits within {AMBIGUOUS:g} sigma^2 of theirs (for a metal the diffuse "
                     "term peaks inside the range, and where no highlight shows only it tells "
                     "the colour); their stderr is inf" + (
                         "; with this many, the global parameters (metallic most) can be "
                         "biased beyond their stderr: images with highlights on more of the "
                         "surface tell the colours apart" if ambiguous > 0.1 * lit else ""))
    warnings = left_out_notes(counts) + (["the solver did not converge"] if not converged
                                          else []) + notes + list(report.messages)
    err = np.sqrt(np.diag(covariance))
    err[spec.index(spec.texture, num_lights)] = np.nan  # the albedo map has its own
    return FitResult(
        params=params, model=spec.name, stderr=stderr_by_field(spec, err, num_lights),
        covariance=covariance, param_names=spec.names(num_lights), rmse=rmse,
        steps=int(steps), converged=bool(converged),
        result="successful" if converged else "failed", identifiability=report,
        pixels={**counts, "values_used": used}, warnings=tuple(warnings), start=start_params,
        albedo=_image(albedo, scene), albedo_stderr=_image(albedo_err, scene, np.inf))


def _estimates(spec, phi, at_phi, fitted, used: int, tol: float, num_lights: int):
    """`(params, albedo, albedo stderr, global stderr, rmse, ambiguous)` from what `_at` (or
    `_texture_model.at`) gave at `phi`; `ambiguous` counts the albedo values with a second
    colour that fits within `AMBIGUOUS` sigma^2 of theirs (their stderr is then inf)."""
    jtj, ssr, albedo, den, albedo_jac = at_phi[:5]
    den, albedo, ssr = np.asarray(den), np.asarray(albedo), float(ssr)
    # Each albedo value some light reaches is one more fitted unknown.
    cov_fitted, sigma2 = covariance_of(np.asarray(jtj, dtype=float), ssr,
                                     used - int(np.sum(den > 0)), phi, fitted, tol)
    covariance = np.zeros((fitted.size, fitted.size))
    covariance[np.ix_(fitted, fitted)] = cov_fitted
    # The albedo's variance: its own (sigma^2 / den) plus the globals' through d albedo/d phi.
    # A pixel that no light reaches in any image says nothing of its albedo.
    spread = np.asarray(_spread(albedo_jac, jnp.asarray(covariance, albedo_jac.dtype)))
    albedo_err = np.where(den > 0, np.sqrt(sigma2 / np.where(den > 0, den, 1) + spread), np.inf)
    rival = np.asarray(at_phi[5]) if len(at_phi) > 5 else np.full(den.shape, np.inf)
    ambiguous = (rival < AMBIGUOUS * sigma2) & (den > 0)
    albedo_err[ambiguous] = np.inf
    # The summary rd is the inverse-variance weighted mean: barely lit pixels, whose albedo
    # is poorly known, would dominate a plain mean.
    mean_albedo = np.sum(den * albedo, axis=0) / np.maximum(np.sum(den, axis=0), 1e-300)
    where = spec.index(spec.texture, num_lights)
    params = spec.from_vector(jnp.asarray(phi, albedo_jac.dtype).at[where].set(mean_albedo),
                              num_lights)
    return (params, albedo, albedo_err, covariance, float(np.sqrt(ssr / max(used, 1))),
            int(ambiguous.sum()))


def _image(values, scene, fill: float = 0.0) -> np.ndarray:
    """Pixel values `(pixels, 3)`, the mask's pixels in order (then padding), as an
    `(H, W, 3)` image, `fill` outside the mask."""
    height, width = scene.gbuffer.shape
    out = np.full((height * width, 3), fill)
    index = np.flatnonzero(np.asarray(scene.gbuffer.mask).reshape(-1))
    out[index] = np.asarray(values)[: index.size]
    return out.reshape(height, width, 3)
