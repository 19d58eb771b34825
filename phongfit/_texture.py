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

import dataclasses

import equinox as eqx
import jax.numpy as jnp
import numpy as np
import optimistix as optx

from ._errors import InputError
from ._fit import _as_images, _fit_data, _lights_per_image, fit
from ._known import parse_known
from ._params import H_INDEX, PhongParams, from_vector, param_names, to_vector
from ._solve import default_tolerances, make_solver, solve_from
from ._stats import FitData

RD = slice(3, 6)


@dataclasses.dataclass(frozen=True)
class TexturedResult:
    """A textured fit: the global parameters (`params.rd` holds the albedo's inverse-variance
    weighted mean), the albedo
    map `(H, W, 3)` with its standard errors (`inf` where no light reaches the pixel), the
    global parameters' standard errors (by name), the RMS residual, and the solver's
    convergence and steps."""

    params: PhongParams
    albedo: np.ndarray
    albedo_stderr: np.ndarray
    stderr: dict
    rmse: float
    converged: bool
    steps: int

    model = "phong"

    @property
    def ok(self) -> bool:
        return self.converged

    def table(self) -> list[tuple[str, float, float]]:
        """`(name, value, stderr)` of the global parameters (rd: the mean albedo, its stderr
        not given)."""
        values = np.asarray(to_vector(self.params))
        names = param_names(self.params.num_lights)
        return [(n, float(v), self.stderr.get(n, 0.0 if not n.startswith("rd") else np.nan))
                for n, v in zip(names, values)]

    def to_dict(self) -> dict:
        finite = lambda v: v if np.isfinite(v) else None  # noqa: E731
        return {"params": {"model": self.model, **self.params.to_dict()},
                "texture": {"rd": "per-pixel albedo map; params.rd is its mean"},
                "stderr": {n: finite(e) for n, e in self.stderr.items()},
                "rmse": self.rmse, "converged": self.converged, "steps": self.steps,
                "warnings": []}


def _factors(phi, data: FitData):
    """(ambient (3,), D and S (images, pixels, 3)) at the global parameters `phi`."""
    params = from_vector(phi)
    weights = data.lights_on[:, :, None] * params.IL[None]
    diffuse = jnp.einsum("pk,ikc->ipc", data.geometry.diffuse, weights)
    specular = jnp.einsum("pk,ikc->ipc", data.geometry.specular(params.h), weights)
    return params.Ia * params.ra, diffuse, params.rs * specular


def _albedo(phi, data: FitData):
    ambient, diffuse, specular = _factors(phi, data)
    rest = data.observed - ambient - specular
    num = jnp.sum(data.weight * diffuse * rest, axis=0)
    den = jnp.sum(data.weight * diffuse**2, axis=0)
    return jnp.where(den > 0, num / jnp.where(den > 0, den, 1), 0), den


def textured_normal_equations(phi, data: FitData):
    """`(J^T J, J^T r, |r|^2)` of the eliminated problem (see the module docstring).

    Per channel the model's Jacobian has 3 + M distinct columns F: the ambient term, the
    specular sum S (for rs), its h-derivative (for h), and one per light (for IL_k). With
    b[p] = sum_i w D F and den[p] = sum_i w D^2, Kaufman's projected Gram matrix is
    sum_ip w F F^T - sum_p b b^T / den: no Jacobian of pixels x parameters is formed."""
    params = from_vector(phi)
    albedo, den = _albedo(phi, data)
    geometry, on = data.geometry, data.lights_on
    spec, spec_dh = geometry.specular(params.h), geometry.specular_dh(params.h)
    weights = on[:, :, None] * params.IL[None]  # images, lights, 3
    diffuse = jnp.einsum("pk,ikc->ipc", geometry.diffuse, weights)
    s_sum = jnp.einsum("pk,ikc->ipc", spec, weights)
    s_dh = jnp.einsum("pk,ikc->ipc", spec_dh, weights)
    per_light = on[:, None, None, :] * (albedo[None, :, :, None] * geometry.diffuse[None, :, None]
                                        + params.rs[None, None, :, None] * spec[None, :, None])
    features = jnp.concatenate([jnp.broadcast_to(jnp.ones_like(s_sum)[..., None],
                                                 s_sum.shape + (1,)),
                                s_sum[..., None], s_dh[..., None], per_light], axis=-1)
    residual = params.Ia * params.ra + albedo * diffuse + params.rs * s_sum - data.observed
    w = data.weight
    gram = jnp.einsum("ipc,ipca,ipcb->cab", w, features, features)
    along = jnp.einsum("ipc,ipca->pca", w * diffuse, features)
    inv_den = jnp.where(den > 0, 1 / jnp.where(den > 0, den, 1), 0)
    gram = gram - jnp.einsum("pca,pcb,pc->cab", along, along, inv_den)
    grad = jnp.einsum("ipc,ipca->ca", w * residual, features)
    mapping = _column_map(params, data.num_lights)  # channels, 3 + M, params
    jtj = jnp.einsum("caj,cab,cbk->jk", mapping, gram, mapping)
    jtr = jnp.einsum("caj,ca->j", mapping, grad)
    return jtj, jtr, jnp.sum(w * residual**2)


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


@eqx.filter_jit
def _solve(phi0, data: FitData, solver, max_steps: int):
    phi, result, steps = solve_from(phi0, data, solver, max_steps=max_steps,
                                    normal_fn=textured_normal_equations)
    jtj, _, ssr = textured_normal_equations(phi, data)
    return phi, result == optx.RESULTS.successful, steps, jtj, ssr


def fit_textured(scene, images, *, lights=None, known=None, max_steps: int = 100):
    """Fit a per-pixel diffuse colour with the global Phong parameters.

    Takes the scene, two or more images with different lights on (`lights`, per image) and
    the known values (`rd` may not be among them). The start is the untextured fit.
    """
    images = _as_images(images, scene.gbuffer.shape)
    if len(images) < 2:
        raise InputError("a textured fit needs two or more images with different lights on: "
                         "with one, each pixel's rd absorbs the ambient term", field="images")
    known = dict(known or {})
    if known.get("rd") is not None:
        raise InputError("rd is the texture being fitted; it cannot be known", field="known")
    lights = lights or [None] * len(images)
    base = fit(scene, images, lights=lights, known=known, saturation=None)
    lights_on = _lights_per_image(lights, len(images), scene.num_lights)
    values, free = parse_known(known, scene.num_lights)
    free[RD] = False
    values[RD] = 0.0
    data, _, _, used = _fit_data(scene, images, lights_on, values, free, None, None)
    data = eqx.tree_at(lambda d: d.weight, data, jnp.broadcast_to(data.weight,
                                                                  data.observed.shape))
    phi0 = jnp.asarray(to_vector(base.params), data.observed.dtype).at[RD].set(0.0)
    rtol, atol = default_tolerances(data.observed.dtype)
    solver = make_solver("lm", rtol, atol)
    phi, converged, steps, jtj, ssr = _solve(phi0, data, solver, max_steps)
    albedo, den = _albedo(phi, data)
    ssr = float(ssr)
    pixels = int(np.asarray(data.geometry.valid).sum())
    sigma2 = ssr / max(used - int(free.sum()) - 3 * pixels, 1)
    variance = np.zeros(phi.size)
    variance[free] = np.diag(np.linalg.pinv(np.asarray(jtj)[np.ix_(free, free)],
                                            hermitian=True)) * sigma2
    # The summary rd is the inverse-variance weighted mean: barely lit pixels, whose albedo
    # is poorly known, would dominate a plain mean.
    weights = np.asarray(den)
    mean_albedo = (np.sum(weights * np.asarray(albedo), axis=0)
                   / np.maximum(np.sum(weights, axis=0), 1e-300))
    params = from_vector(jnp.asarray(np.asarray(phi)).at[RD].set(mean_albedo))
    # A pixel that no light reaches in any image says nothing of its albedo.
    den = np.asarray(den)
    albedo_err = np.where(den > 0, np.sqrt(sigma2 / np.where(den > 0, den, 1)), np.inf)
    return TexturedResult(
        params, _image(albedo, data, scene), _image(albedo_err, data, scene),
        {n: float(np.sqrt(v)) for n, v, f in zip(param_names(scene.num_lights), variance, free)
         if f},
        float(np.sqrt(ssr / max(used, 1))), bool(converged), int(steps))


def _image(values, data: FitData, scene) -> np.ndarray:
    height, width = scene.gbuffer.shape
    out = np.zeros((height * width, 3))
    valid = np.asarray(data.geometry.valid)
    out[np.asarray(data.geometry.index)[valid]] = np.asarray(values)[valid]
    return out.reshape(height, width, 3)
