"""Fitting the Strauss model (`phongfit._strauss`) to images of a known scene.

The model is not linear in a small coefficient vector, as the Phong family is, so J^T J is
formed by forward-mode differentiation a block of pixels at a time; optimistix then solves the
same compressed residual as the Phong fit (`phongfit._solve`). The start uses what is linear:
for fixed smoothness, metalness and transparency the model is linear, per channel, in
(Ia c, IL c, IL).
"""

from __future__ import annotations

import dataclasses

import equinox as eqx
import jax
import jax.numpy as jnp
import lineax as lx
import numpy as np
import optimistix as optx

from ._custom_types import LightsOn, Observed, ParamVector, Weight
from ._errors import InputError
from ._fit import (
    _as_images,
    _covariance,
    _left_out_notes,
    _lights_per_image,
    observations,
    start_rows,
)
from ._geometry import padded_size
from ._identify import null_tolerance
from ._known import _known_rgb, _light_entries
from ._scene import Scene
from ._solve import Bounds, default_tolerances, solve_from
from ._start import golden_section, solve_per_channel
from ._stats import channel_grams
from ._strauss import (
    StraussGeometry,
    StraussParams,
    from_vector,
    names,
    reflectivity,
    strauss_geometry,
    strauss_shade,
    to_vector,
)

S, M, T = 3, 4, 5  # indices of smoothness, metalness, transparency in the vector


def _bounds(num_lights: int) -> Bounds:
    """c, s, m and t through the logistic map onto (0, 1); intensities softplus onto
    [0, inf)."""
    size = 9 + 3 * num_lights
    return Bounds((0.0,) * size, (True,) * 6 + (False,) * (size - 6))


class StraussData(eqx.Module):
    """What a Strauss fit reads, laid out as `phongfit._stats.FitData` (so the same solver
    path applies): `observed[i, p, c]`, `weight[i, p, 1]`, `lights_on[i, k]`, the physical
    vector of known values and the static free pattern."""

    geometry: StraussGeometry
    observed: Observed
    weight: Weight
    lights_on: LightsOn
    known: ParamVector
    free: tuple[bool, ...] = eqx.field(static=True)


CHUNK = 16384  # pixels per block when forming J^T J


def _blocks(data: StraussData):
    """The data as blocks of at most CHUNK pixels, stacked on a leading axis."""
    size = data.observed.shape[1]
    count = -(-size // CHUNK)
    chunk = size // count  # `_strauss_data` pads longer pixel lists to whole blocks
    split = lambda a, axis: jnp.moveaxis(  # noqa: E731
        a.reshape(*a.shape[:axis], count, chunk, *a.shape[axis + 1:]), axis, 0)
    geometry = jax.tree_util.tree_map(lambda a: split(a, 0), data.geometry)
    return geometry, split(data.observed, 1), split(data.weight, 1)


def strauss_normal_equations(phi, data: StraussData):
    """`(J^T J, J^T r, |r|^2)` of the weighted residual over the physical parameters.

    The model is not linear in a small coefficient vector, so J is formed by forward-mode
    differentiation, one column per free parameter, a block of pixels at a time: memory is
    (free parameters x block), never (free parameters x every value)."""
    free = np.flatnonzero(np.asarray(data.free))
    tangents = jnp.eye(phi.size, dtype=phi.dtype)[free]

    def block(totals, chunk):
        geometry, observed, weight = chunk

        def shade(v):
            return strauss_shade(from_vector(v), geometry, data.lights_on)

        value, linear = jax.linearize(shade, phi)
        root = jnp.sqrt(weight)
        jac = jax.vmap(linear)(tangents) * root  # free, images, pixels, channels
        jac = jac.reshape(free.size, -1)
        residual = ((value - observed) * root).reshape(-1)
        jtj, jtr, ssr = totals
        return (jtj + jac @ jac.T, jtr + jac @ residual, ssr + residual @ residual), None

    zero = jnp.zeros((), phi.dtype)
    init = (jnp.zeros((free.size, free.size), phi.dtype), jnp.zeros(free.size, phi.dtype),
            zero)
    (jtj, jtr, ssr), _ = jax.lax.scan(block, init, _blocks(data))
    full = jnp.zeros((phi.size, phi.size), phi.dtype).at[np.ix_(free, free)].set(jtj)
    return full, jnp.zeros(phi.size, phi.dtype).at[free].set(jtr), ssr


# The start. For fixed s, m and t the model is linear, per channel, in
#   x = [Ia c, IL_k c (per light), IL_k (per light)],
# with features u = [rd, N.L d rd + lobe rj m (1 - F), lobe rj (1 - m (1 - F))] per pixel and
# light: the structure of the Phong start, so the same per-channel linear solve applies.
GRID_S = (0.2, 0.45, 0.65, 0.78, 0.86, 0.91, 0.95)  # exponents 3.75 to 60
GRID_M = (0.0, 0.3, 0.6, 0.9)
GOLDEN_S_STEPS = 12


def _linear_features(geometry: StraussGeometry, s, m, t):
    rd, d, fresnel, lobe = reflectivity(geometry, s, m, t)
    metal = m * (1 - fresnel)
    tinted = geometry.n_dot_l * d * rd + lobe * metal
    return jnp.concatenate([jnp.broadcast_to(rd, tinted[:, :1].shape), tinted,
                            lobe * (1 - metal)], axis=1)


def _linear_fit(data: StraussData, s, m, t):
    u = _linear_features(data.geometry, s, m, t)
    weighted = data.weight * data.observed
    return solve_per_channel(channel_grams(data.weight, u),
                             jnp.einsum("ipc,pa->ica", weighted, u),
                             jnp.sum(weighted * data.observed, axis=1), data.lights_on)


def _factor(x, s, m, t, data: StraussData):
    """Physical parameters from the linear solution `x` (3, 1 + 2M) at (s, m, t)."""
    num_lights = data.lights_on.shape[1]
    free, known = np.asarray(data.free), data.known
    floor = 1e-3 * jnp.max(jnp.abs(x))
    light_free = free[9::3]
    lights = jnp.where(jnp.asarray(light_free)[:, None], jnp.maximum(x[:, 1 + num_lights:].T,
                                                                      floor),
                       known[9:].reshape(-1, 3))
    used = jnp.any(data.lights_on > 0, axis=0)[:, None].astype(x.dtype)
    tinted = x[:, 1: 1 + num_lights].T  # IL_k c
    colour = jnp.sum(used * tinted * lights, 0) / jnp.maximum(jnp.sum(used * lights**2, 0),
                                                               floor**2)
    colour = jnp.where(jnp.asarray(free[0:3]), jnp.clip(colour, 0.02, 0.98), known[0:3])
    ambient = jnp.maximum(x[:, 0] / colour, floor)
    ambient = jnp.where(jnp.asarray(free[6:9]), ambient, known[6:9])
    return jnp.concatenate([colour, jnp.stack([s, m, t]), ambient, lights.reshape(-1)])


def _log_exponent(s):
    return jnp.log(3 / (1 - s))


def _smoothness(log_exponent):
    return 1 - 3 / jnp.exp(log_exponent)


def _starts(data: StraussData):
    """One start per metalness of the grid: the smoothness of least linear-fit residual
    (grid, then golden section in the log of the exponent 3 / (1 - s)), factored. The
    linear fit tells s well (it sets the lobe's width) but m hardly (the IL, free per
    channel, absorb most of the highlight's colour), so every m is kept as a start."""
    free, known = np.asarray(data.free), data.known
    t = jnp.where(free[T], 0.05, known[T])
    grid = jnp.asarray(GRID_S, known.dtype)

    def for_metalness(m):
        if free[S]:
            ssr = jax.vmap(lambda s: _linear_fit(data, s, m, t)[1])(grid)
            best = jnp.argmin(ssr)
            low = _log_exponent(grid[jnp.maximum(best - 1, 0)])
            high = _log_exponent(grid[jnp.minimum(best + 1, grid.size - 1)])
            cost = lambda e: _linear_fit(data, _smoothness(e), m, t)[1]  # noqa: E731
            s = _smoothness(golden_section(cost, low, high, GOLDEN_S_STEPS)[0])
        else:
            s = known[S]
        return _factor(_linear_fit(data, s, m, t)[0], s, m, t, data)

    metalness = GRID_M if free[M] else (known[M],)
    return jax.vmap(for_metalness)(jnp.asarray(metalness, known.dtype))


def _solver(dtype, loose: bool = False):
    rtol, atol = default_tolerances(dtype)
    if loose:  # the subsample only has to pick the basin; the solve on every pixel polishes
        rtol, atol = max(rtol, 1e-6), max(atol, 1e-8)
    return optx.LevenbergMarquardt(rtol=rtol, atol=atol, linear_solver=lx.QR())


@eqx.filter_jit
def _solve(data: StraussData, start_data: StraussData, max_steps: int):
    """Multi-start on the subsample, then the best on every pixel; with J^T J there."""
    bounds = _bounds(data.lights_on.shape[1])
    dtype = data.observed.dtype

    def from_start(phi0):
        phi, _, _ = solve_from(phi0, start_data, _solver(dtype, loose=True),
                               max_steps=max_steps,
                               normal_fn=strauss_normal_equations, bounds=bounds)
        model = strauss_shade(from_vector(phi), start_data.geometry, start_data.lights_on)
        return phi, jnp.sum(start_data.weight * (model - start_data.observed) ** 2)

    # One after another, not vmapped: a vmapped solve runs every start for as many steps as
    # the slowest needs.
    phis, ssr = jax.lax.map(from_start, _starts(start_data))
    phi, result, steps = solve_from(phis[jnp.argmin(ssr)], data, _solver(dtype),
                                    max_steps=max_steps, normal_fn=strauss_normal_equations,
                                    bounds=bounds)
    jtj, _, ssr = strauss_normal_equations(phi, data)
    return phi, result == optx.RESULTS.successful, steps, jtj, ssr


@dataclasses.dataclass(frozen=True)
class StraussResult:
    """A Strauss fit: parameters, standard errors (by name; 0 for known values, `inf` for
    undetermined ones), RMS residual, convergence and steps, the parameters the data leaves
    undetermined with what to do about it, and warnings."""

    params: StraussParams
    stderr: dict
    rmse: float
    converged: bool
    steps: int
    undetermined: tuple[str, ...]
    values_used: int
    fitted: int
    messages: tuple[str, ...] = ()
    warnings: tuple[str, ...] = ()

    @property
    def model(self) -> str:
        return "strauss"

    @property
    def ok(self) -> bool:
        return self.converged and not self.undetermined

    def table(self) -> list[tuple[str, float, float]]:
        """`(name, value, stderr)` per parameter (stderr 0 for known values)."""
        values = np.asarray(to_vector(self.params))
        return [(n, float(v), self.stderr[n]) for n, v in zip(self.stderr, values)]

    def to_dict(self) -> dict:
        """The result JSON, with the keys of a Phong fit's where they mean the same."""
        finite = lambda v: v if np.isfinite(v) else None  # noqa: E731
        return {"params": self.params.to_dict(),
                "stderr": {n: finite(e) for n, e in self.stderr.items()},
                "rmse": self.rmse, "converged": self.converged, "steps": self.steps,
                "identifiability": {"determined": not self.undetermined,
                                    "undetermined": list(self.undetermined),
                                    "messages": list(self.messages)},
                "pixels": {"values_used": self.values_used}, "warnings": list(self.warnings)}


def _parse_known(known, num_lights: int):
    """`(values, free)` over the Strauss vector; t is 0 (opaque) unless given."""
    known = {"t": 0.0, **(known or {})}
    values = np.full(9 + 3 * num_lights, np.nan)
    for key, value in known.items():
        if value is None:
            continue
        if key == "IL":
            for k, v in _light_entries(value, num_lights, None):
                values[9 + 3 * k: 12 + 3 * k] = _known_rgb(v, f"known.IL[{k}]", None)
        elif key in ("c", "Ia"):
            values[slice(0, 3) if key == "c" else slice(6, 9)] = _known_rgb(
                value, f"known.{key}", None)
        elif key in ("s", "m", "t"):
            number = np.asarray(value, float) if np.ndim(value) == 0 else None
            if number is None or not 0 <= number <= (1 - 1e-9 if key == "s" else 1):
                raise InputError(f"expected one number in [0, 1], got {value!r}",
                                 field=f"known.{key}")
            values["smt".index(key) + S] = number
        else:
            raise InputError(f"unknown key {key!r} for the Strauss model; known values may "
                             "be c, s, m, t, Ia and IL", field="known")
    if known.get("c") is not None and np.any(values[0:3] > 1):
        raise InputError("the Strauss colour c is in [0, 1]", field="known.c")
    return values, np.isnan(values)


def _strauss_data(scene, images, lights_on, values, free, saturation):
    index = np.flatnonzero(np.asarray(scene.gbuffer.mask).reshape(-1))
    size = padded_size(index.size)
    if size > CHUNK:  # whole blocks of at most CHUNK for `strauss_normal_equations`
        count = -(-size // CHUNK)
        size = count * (-(-size // (64 * count)) * 64)
    take = np.zeros(size, np.int32)
    take[: index.size] = index
    valid = np.arange(size) < index.size
    observed, weight, counts = observations(images, take, valid, None, saturation)
    geometry = _strauss_geometry_jit(scene, jnp.asarray(take), jnp.asarray(valid))
    dtype = jnp.result_type(float)
    data = StraussData(geometry, jnp.asarray(observed, dtype),
                       jnp.asarray(weight[..., None], dtype), jnp.asarray(lights_on, dtype),
                       jnp.asarray(np.nan_to_num(values), dtype), tuple(bool(f) for f in free))
    chosen = start_rows(weight.any(axis=0), geometry.spec_weight, geometry.log_rv)
    start_data = data if chosen is None else _take(data, *map(jnp.asarray, chosen))
    return data, start_data, counts, int(weight.sum()) * 3


@eqx.filter_jit
def _take(data: StraussData, take, valid) -> StraussData:
    keep = valid[:, None]
    geometry = StraussGeometry(*(jnp.where(keep if a.ndim == 2 else valid, a[take], 0)
                                 for a in (data.geometry.n_dot_l, data.geometry.incidence,
                                           data.geometry.view_angle,
                                           data.geometry.spec_weight, data.geometry.log_rv)),
                               valid)
    return StraussData(geometry, data.observed[:, take],
                       data.weight[:, take] * keep.astype(data.weight.dtype)[None],
                       data.lights_on, data.known, data.free)


def fit_strauss(scene: Scene, images, *, lights=None, known=None,
                saturation: float | None = 1.0, max_steps: int = 200) -> StraussResult:
    """Fit the Strauss model's unknowns to observed linear images of a known scene.

    `known` maps `c`, `s`, `m`, `t`, `Ia` and `IL` (a list, None where unknown) to values;
    the transparency `t` is 0 (opaque) unless given. Saturated and non-finite pixels are left
    out as in `fit`. The start: for fixed smoothness and metalness the model is linear in
    (Ia c, IL c, IL). On a pixel subsample, for each metalness of a grid the smoothness of
    least linear residual is found (grid, then golden section), and the factored solution is
    refined by the nonlinear fit there; the best of those is solved on every pixel.

    No parameter combination is structurally unidentifiable: the white part of the specular
    colour separates IL from c, and the diffuse term separates c from Ia. So there are no
    gauges; parameters the data does not determine (no highlight leaves s and m free) are
    reported, with what to make known.
    """
    num_lights = scene.num_lights
    images = _as_images(images, scene.gbuffer.shape)
    lights_on = _lights_per_image(lights, len(images), num_lights)
    values, free = _parse_known(known, num_lights)
    if not free.any():
        raise InputError("every parameter is known: there is nothing to fit", field="known")
    data, start_data, counts, used = _strauss_data(scene, images, lights_on, values, free,
                                                   saturation)
    phi, converged, steps, jtj, ssr = _solve(data, start_data, max_steps)
    phi, ssr = np.asarray(phi, dtype=float), float(ssr)
    cov, _ = _covariance(np.asarray(jtj, dtype=float), ssr, used, phi, free,
                         null_tolerance(data.observed.dtype))
    labels = names(num_lights)
    err = np.zeros(phi.size)
    err[free] = np.sqrt(np.clip(np.diag(cov), 0, None))
    undetermined = tuple(n for n, e in zip(labels, err) if not np.isfinite(e))
    messages = _messages(undetermined, np.asarray(lights_on).any(axis=0))
    warnings = _left_out_notes(counts)
    if not converged:
        warnings.append("the solver did not converge")
    return StraussResult(from_vector(jnp.asarray(phi, data.observed.dtype)),
                         {n: float(e) for n, e in zip(labels, err)},
                         float(np.sqrt(ssr / max(used, 1))), bool(converged), int(steps),
                         undetermined, used, int(free.sum()), messages,
                         tuple(warnings) + messages)


def _messages(undetermined, lights_used) -> tuple[str, ...]:
    if not undetermined:
        return ()
    out = []
    unused = [k for k, on in enumerate(lights_used) if not on]
    if unused:
        out.append(f"light(s) {unused} are on in no image: their IL cannot be determined "
                   "(make them known, or add an image with them on)")
    if {"s", "m"} & set(undetermined):
        out.append("s and m are not determined: they show mostly in the highlight (make "
                   "them known, or add a view or light that shows one)")
    rest = [n for n in undetermined if n not in ("s", "m") and not
            any(n.startswith(f"IL[{k}]") for k in unused)]
    if rest:
        out.append("not determined by the data: " + ", ".join(rest)
                   + "; make one of them known")
    return tuple(out)


_strauss_geometry_jit = eqx.filter_jit(strauss_geometry)
