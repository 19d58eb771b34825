"""Variable projection of the light intensities (Golub and Pereyra 1973, with Kaufman's 1975
Jacobian), for a model linear in them.

For a `lights_linear` model the colour is, per channel c, `Ia_c ambient_c + sum_k on_k IL_kc
per_light_kc`: at given material parameters m, the intensities x = (Ia, IL) that fit best
solve a linear least-squares problem, which falls apart into one per channel of 1 + M
unknowns. `Projected` is a normal-equations function of the material alone: at m it finds
x*(m) (at or above their lower bound, 0) from one pass over the pixels, and from a second,
at (m, x*(m)), returns the normal equations of the reduced residual r(m) = r(m, x*(m)):

    J_m^T J_m - J_m^T J_x G^-1 J_x^T J_m ,   J_m^T r - J_m^T J_x G^-1 J_x^T r ,   |r|^2,

with G = J_x^T J_x over the intensities not held at their bound: the Schur complement of
their block, which is (I - P) J_m's Gram matrix (Kaufman's Jacobian, P the projection onto
the intensities' columns). A solve on it moves the material only, its dense algebra over the
material's few parameters (GGX: 5) rather than over three more per light (p = 389 at 128
images with one light each), and each of its points has the best intensities for its
material. The race of starts (`phongfit.fitting._starts`) solves that reduced problem; the
refinement after it and the fit on every pixel solve the whole one, from its answer.
"""

from __future__ import annotations

import dataclasses

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ._data import ModelData, tie_up
from ._linalg import cholesky, eigh, lower_solve, lower_transpose_solve

# Rounds of the active-set solve for intensities at their bound: solve, hold the entries
# below the bound at it, and solve the others again. Where one light's intensity is in each
# image (one unknown per channel and light) the first round is already exact.
ROUNDS = 2


class Projected(eqx.Module):
    """The reduced problem's `(J^T J, J^T r, |r|^2)` at `phi`, over the same flat vector as
    `inner`'s (only the entries of the material are meaningful), for the data of
    `reduced`. `inner` is the whole problem's normal equations (`phongfit.models.
    NormalEquations`: a call, and `lights_only` for the intensities' block); `free` its free
    entries; `channels[c]` the flat indices of `Ia[c]` and of `IL[k][c]` for every light."""

    inner: eqx.Module
    free: tuple[bool, ...] = eqx.field(static=True)
    channels: tuple[tuple[int, ...], ...] = eqx.field(static=True)

    def linear(self) -> np.ndarray:
        """The free entries that the projection solves for."""
        out = np.zeros(len(self.free), bool)
        out[np.asarray(self.channels).ravel()] = True
        return out & np.asarray(self.free)

    def reduced(self, data: ModelData, phi) -> ModelData:
        """`data` for the solve of the material alone from `phi`: the intensities are
        known there, at `phi`'s values (from which each evaluation projects)."""
        material = np.asarray(self.free) & ~self.linear()
        return dataclasses.replace(data, known=phi, free=tuple(bool(f) for f in material))

    def best(self, phi, data: ModelData):
        """`(phi with the intensities that fit best at its material, which of each channel's
        are above their bound)`. Tied intensities (`"IL_scale": "free"`) follow their anchor
        in `phi` first, as each solve's points do: the solve moves them with it."""
        phi = tie_up(phi, data)
        whole = dataclasses.replace(data, free=self.free)
        jtj, jtr, _ = self.inner.lights_only(phi, whole)
        index = np.asarray(self.channels)
        gram = jtj[index[:, :, None], index[:, None, :]]
        start = phi[index]
        live = jnp.asarray(np.asarray(self.free)[index])
        # a light no pixel sees keeps its value: nothing tells it
        seen = jnp.diagonal(gram, axis1=1, axis2=2) > 0
        active = live & seen
        x, active = _round(gram, jtr[index], start, live, seen, active)
        for _ in range(ROUNDS - 1):  # again only where an intensity went below its bound
            x, active = jax.lax.cond(jnp.any(live & seen & ~active), _round,
                                     lambda *args: (x, active), gram, jtr[index], start,
                                     live, seen, active)
        return tie_up(phi.at[index].set(x), data), active

    def __call__(self, phi, data: ModelData):
        whole = dataclasses.replace(data, free=self.free)
        phi, active = self.best(phi, data)
        jtj, jtr, ssr = self.inner(phi, whole)
        index = np.asarray(self.channels)
        material = np.flatnonzero(np.asarray(data.free))
        schur, gradient = jtj[material][:, material], jtr[material]
        cross = jtj[index[:, :, None], material[None, None, :]]  # (3, 1 + M, material)
        both = jnp.concatenate([cross, jtr[index][:, :, None]], axis=2)
        solved = _channels_solve(jtj[index[:, :, None], index[:, None, :]], both, active)
        for c in range(index.shape[0]):
            schur = schur - cross[c].T @ solved[c, :, :-1]
            gradient = gradient - cross[c].T @ solved[c, :, -1]
        schur = (schur + schur.T) / 2
        jtj = jtj.at[material[:, None], material[None, :]].set(schur)
        return jtj, jtr.at[material].set(gradient), ssr


def _round(gram, jtr, start, live, seen, active):
    """One round of the active-set solve: `(x, active)` with the intensities not `active`
    (that are `live` and `seen`) at their bound and the active ones solved given them, then
    those that fell below the bound held there."""
    held = live & seen & ~active
    delta = jnp.where(held, -start, 0)
    rhs = -(jtr + jnp.einsum("cij,cj->ci", gram, delta))
    step = _channels_solve(gram, rhs[:, :, None], active)[:, :, 0]
    x = start + jnp.where(active, step, delta)
    return jnp.where(live, jnp.maximum(x, 0), start), active & (x > 0)


def projection(model, data: ModelData, normal_fn) -> Projected | None:
    """The projection of `model`'s intensities out of its fit on `data` (`normal_fn` the
    whole problem's normal equations), or None where it does not apply: a model not linear in
    its lights, no free intensity, or no free material parameter."""
    if not model.lights_linear:
        return None
    num_lights = data.num_lights
    ia, il = model.index("Ia", num_lights), model.index("IL", num_lights)
    channels = tuple(tuple(int(i) for i in (ia[c], *il[:, c])) for c in range(3))
    project = Projected(normal_fn, tuple(bool(f) for f in data.free), channels)
    linear = project.linear()
    if not linear.any() or not (np.asarray(data.free) & ~linear).any():
        return None
    return project


def _channels_solve(grams, rhs, live):
    """`_psd_solve` of each channel's `(grams[c], rhs[c], live[c])`, one channel after
    another (`lax.map`): one solve in the program, not three, for the projection is
    compiled in full wherever a solve evaluates it (each evaluation held nine such solves:
    three here and three in each round of `best`), and a map keeps each channel's choice
    between Cholesky and eigen-decomposition a branch (under `vmap` both would run)."""
    return jax.lax.map(lambda each: _psd_solve(*each), (grams, rhs, live))


def _psd_solve(gram, rhs, live):
    """`G^+ B` over the `live` rows and columns of the symmetric positive semi-definite
    `gram` (0 elsewhere), after Jacobi scaling: by its Cholesky factor where that holds, by
    its eigen-decomposition without the directions rounding cannot resolve where not (lights
    whose responses are nearly proportional)."""
    diag = jnp.diagonal(gram)
    norm = jnp.sqrt(jnp.where(live & (diag > 0), diag, 1))
    both = live[:, None] & live[None, :]
    scaled = jnp.where(both, gram / norm[:, None] / norm[None, :],
                       jnp.eye(live.size, dtype=gram.dtype))
    right = jnp.where(live[:, None], rhs / norm[:, None], 0)
    cut = live.size * 100 * jnp.finfo(gram.dtype).eps  # 100 eps x the trace
    lower = cholesky(scaled)
    well = jnp.all(jnp.isfinite(lower)) & (jnp.min(jnp.diagonal(lower)) ** 2 >= cut)
    cut = cut / live.size  # eigh's, relative to the largest eigenvalue

    def by_cholesky():
        return lower_transpose_solve(lower, lower_solve(lower, right))

    def by_eigh():
        values, vectors = eigh(scaled)
        keep = values > values[-1] * cut
        inverse = jnp.where(keep, 1 / jnp.where(keep, values, 1), 0)
        return vectors @ (inverse[:, None] * (vectors.T @ right))

    solved = jax.lax.cond(well, by_cholesky, by_eigh)
    return jnp.where(live[:, None], solved / norm[:, None], 0)
