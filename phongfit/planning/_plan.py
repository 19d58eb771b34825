"""`plan`: choose the captures (lights, and views) that pin down what is uncertain, and say
in advance how certain the fit will be.

Each candidate is one image with one or several lights on, taken from one view (a
multi-view scene: every view the plan may use, with every candidate light). Its Fisher
information at a
material of the prior is `J_c^T J_c / sigma^2`, the per-image block of the model's normal
equations (one pass over the pixels for all candidates, no fit). A design S has the
information `F(S) = sum_c J_c^T J_c / sigma^2` and predicts the covariance `F(S)^-1` over the
free parameters (the Cramer-Rao bound of that design). The criterion, over the `target`
parameters, averaged over the prior's materials:

- `"A"`: the sum of relative variances, sum_t var_t / theta_t^2;
- `"D"`: the log determinant of the targets' relative covariance;
- `"minimax"`: the largest relative standard error.

Selection is greedy (each step adds the candidate that lowers the criterion most), then an
exchange pass swaps a pick for an unpicked candidate while that lowers it. While the design is
still too small to determine every target, the criterion is taken with a weak prior (a
relative standard deviation of `WEAK_PRIOR` on each parameter), so that the first picks are
compared by how much they tell; every reported figure is the exact bound, without it.

Shadows under a candidate light are not modelled: a G-buffer's visibility belongs to its
dataset's own lights, and is left out.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._data import light_slots
from .._errors import InputError
from .._scene import DirectionalLight, GBuffer, PointLight, Scene
from ..fitting._identify import null_tolerance
from ..fitting._observe import lights_per_image, model_data
from ..fitting._report import information_inverse
from ..models import NormalEquations, get_model, model_of

CRITERIA = ("A", "D", "minimax")
WEAK_PRIOR = 10.0


@dataclasses.dataclass(frozen=True)
class Plan:
    """What `plan` chose and predicts.

    - `chosen`: indices into the candidates, in the order they were added (after exchange,
      the final design in the order of its greedy build where kept). With several views, a
      light may be chosen for more than one view.
    - `views`: the view each chosen image is taken from (0 for a single-view scene).
    - `lights`: the chosen candidates' lights, one tuple per image.
    - `target`: the names of the target parameters; `names`: every free parameter.
    - `stderr`: per image added (row i: the first i + 1 picks), the predicted standard error
      of every free parameter (`inf` where undetermined), for the first prior material.
    - `determined`: per image added, the target parameters the design determines by then.
    - `criterion`, `scores`: the criterion's name, and its value after each image of the
      greedy build (with the weak prior); the last is the exact value of the final design.
    - `alone`: per candidate, the criterion with that candidate alone (with the weak prior;
      lower: more informative), from its best view, for the figure.
    """

    chosen: tuple[int, ...]
    lights: tuple[tuple, ...]
    target: tuple[str, ...]
    names: tuple[str, ...]
    stderr: np.ndarray
    determined: tuple[tuple[str, ...], ...]
    criterion: str
    scores: tuple[float, ...]
    alone: np.ndarray
    views: tuple[int, ...]

    def to_dict(self) -> dict:
        return {"chosen": list(self.chosen), "views": list(self.views),
                "target": list(self.target), "criterion": self.criterion,
                "scores": list(self.scores),
                "after_each_image": [
                    {"images": i + 1, "candidate": int(c), "view": int(v),
                     "stderr": {n: (float(e) if np.isfinite(e) else None)
                                for n, e in zip(self.names, row)},
                     "determined": list(d)}
                    for i, (c, v, row, d) in enumerate(zip(self.chosen, self.views,
                                                           self.stderr, self.determined))]}


def _candidate_lights(candidates) -> list[tuple]:
    if candidates is None or not isinstance(candidates, Sequence) or not len(candidates):
        raise InputError("no candidates: give one or more lights (or tuples of lights on "
                         "together), e.g. phongfit.hemisphere(100)", field="candidates")
    out = []
    for i, candidate in enumerate(candidates):
        lights = (candidate,) if isinstance(candidate, PointLight | DirectionalLight) \
            else tuple(candidate)
        if not lights or not all(isinstance(li, PointLight | DirectionalLight)
                                 for li in lights):
            raise InputError("expected a light, or a tuple of lights on together",
                             field=f"candidates[{i}]")
        out.append(lights)
    return out


def _priors(prior, spec):
    samples = list(prior) if isinstance(prior, list | tuple) else [prior]
    if not samples:
        raise InputError("the prior holds no material", field="prior")
    for i, sample in enumerate(samples):
        if not isinstance(sample, spec.params_type):
            raise InputError(f"expected {spec.name} parameters, got {type(sample).__name__}",
                             field=f"prior[{i}]")
        _check_in_range(spec, sample, i)
    return samples


def _check_in_range(spec, sample, i: int) -> None:
    """A prior material must lie inside the model's range (a fit could never reach it): the
    check `parse_known` makes of known values."""
    doc = spec.to_dict(sample)
    doc.pop("model")
    try:
        spec.parse_known(doc, len(doc["IL"]))
    except InputError as error:
        field = error.field.removeprefix("known.") if error.field else "value"
        raise InputError(f"outside the {spec.name} model's range: {error.message}",
                         field=f"prior[{i}].{field}") from None


@eqx.filter_jit
def _per_candidate(model, data, slots, slot_weight, lights_on):
    """`J_c^T J_c` of every candidate image `(candidates, p, p)`: the one-image data with
    its lights swapped in, one candidate at a time."""
    normal_fn = NormalEquations(model)

    def one(inputs):
        slot, weight, on = inputs
        single = eqx.tree_at(lambda d: (d.slots, d.slot_weight, d.lights_on), data,
                             (slot[None], weight[None], on[None]))
        return normal_fn(single.known, single)[0]

    return jax.lax.map(one, (slots, slot_weight, lights_on))


def _information(spec, scene, params, known, images_lights):
    """Per candidate, `J_c^T J_c` over the flat vector, at `params`."""
    num_lights = scene.num_lights
    values, free = spec.parse_known(known, num_lights)
    lights_on = lights_per_image(images_lights, len(images_lights), num_lights)
    zeros = np.zeros((*scene.gbuffer.shape, 3))
    data, _, _, _ = model_data(spec, scene, [zeros], lights_on[:1], values, free, None, None)
    phi = jnp.asarray(spec.to_vector(params), data.known.dtype)
    data = eqx.tree_at(lambda d: d.known, data, phi)
    slots, slot_weight = light_slots(lights_on)
    blocks = _per_candidate(spec, data, jnp.asarray(slots), jnp.asarray(slot_weight,
                                                                       phi.dtype),
                            jnp.asarray(lights_on, phi.dtype))
    return np.asarray(blocks, float), free, np.asarray(phi, float)


def _score(information, theta, target, criterion, weak: bool) -> float:
    """The criterion of one information matrix over the free entries."""
    if weak:
        information = information + np.diag(1 / (WEAK_PRIOR * np.maximum(np.abs(theta),
                                                                         1e-3)) ** 2)
    try:
        cov = np.linalg.inv(information)
    except np.linalg.LinAlgError:
        return np.inf
    size = np.maximum(np.abs(theta[target]), 1e-3)  # a prior value of 0 (ra = 0) as 1e-3
    relative = cov[np.ix_(target, target)] / np.outer(size, size)
    if criterion == "A":
        return float(np.trace(relative))
    if criterion == "D":
        sign, logdet = np.linalg.slogdet(relative)
        return float(logdet) if sign > 0 else np.inf
    return float(np.sqrt(np.max(np.diag(relative))))


def plan(scene: Scene, candidates, *, prior, images: int, model: str | None = None,
         target=None, criterion: str = "A", noise: float = 0.01, known=None,
         intensity=None, views=None) -> Plan:
    """Choose `images` captures from `candidates` for the scene's geometry and camera(s).

    **Arguments:**

    - `scene`: the geometry and camera (its own lights are ignored); a multi-view scene
      (`Scene.from_views`, a multi-view dataset's) also has the views chosen.
    - `candidates`: lights (`DirectionalLight`, `PointLight`), or tuples of lights on
      together, one per candidate image; `hemisphere(n)` and `ring(n, elevation)` make them.
    - `prior`: a material of the model (its parameter pytree, any number of lights: its
      `Ia` and first `IL` are used), or a list of them (a design good across them).
    - `images`: how many captures to choose.
    - `model`: default the prior's.
    - `target`: parameter names (`"h"`, `"rs"` for all three channels, `"rs.g"`) whose
      uncertainty matters (default: every free parameter).
    - `criterion`: `"A"`, `"D"` or `"minimax"` (module docstring); `noise`: the Gaussian
      noise sigma per value.
    - `known`: known values (default: `Ia` and every light's intensity, a calibrated rig).
    - `intensity`: each candidate light's intensity (default: the prior's first `IL`).
    - `views`: the views of a multi-view scene an image may be taken from (default all);
      each candidate image is one of them with one candidate's lights on.
    """
    lights = _candidate_lights(candidates)
    views = _views(scene, views)
    pairs = len(views) * len(lights)
    if isinstance(images, bool) or not isinstance(images, int) or not 1 <= images <= pairs:
        what = "the candidates" if len(views) == 1 else "candidates x views"
        raise InputError(f"expected 1 to {pairs} images ({what}), got {images!r}",
                         field="images")
    if criterion not in CRITERIA:
        raise InputError(f"unknown criterion {criterion!r}; choose one of "
                         f"{', '.join(CRITERIA)}", field="criterion")
    if not noise > 0:
        raise InputError(f"the noise must be > 0, got {noise!r}", field="noise")
    first = prior[0] if isinstance(prior, list | tuple) and prior else prior
    spec = model_of(first) if model is None else get_model(model)
    if spec is None:
        raise InputError("the prior is not parameters of any model", field="prior")
    samples = _priors(prior, spec)
    flat = [light for group in lights for light in group]
    index, at = [], 0
    for group in lights:
        index.append(list(range(at, at + len(group))))
        at += len(group)
    designs = [_unshadowed(scene.single_view(v), flat) for v in views]
    blocks, thetas, free = [], [], None
    for sample in samples:
        params = _with_lights(spec, sample, len(flat), intensity)
        given = known if known is not None else {
            "Ia": np.asarray(params.Ia).tolist(), "IL": np.asarray(params.IL).tolist()}
        # pair p: view views[p // len(lights)] with candidate p % len(lights)
        per_view = [_information(spec, design, params, given, index) for design in designs]
        free, phi = per_view[0][1], per_view[0][2]
        info = np.concatenate([block for block, _, _ in per_view])
        blocks.append(info[:, free][:, :, free] / noise**2)
        thetas.append(phi[free])
    names = tuple(np.asarray(spec.names(len(flat)))[free])
    chosen_target = _target(target, names)
    scores, chosen = _select(blocks, thetas, chosen_target, criterion, images)
    alone = _with_each(blocks, thetas, [], chosen_target, criterion)
    stderr, determined = _along_the_way(blocks[0], thetas[0], chosen, chosen_target, names,
                                        null_tolerance(np.float64))
    final = [_score(sum(b[chosen]), t, chosen_target, criterion, False)
             for b, t in zip(blocks, thetas)]
    scores = (*scores[:-1], float(np.mean(final)))
    picks = [c % len(lights) for c in chosen]
    return Plan(tuple(picks), tuple(lights[c] for c in picks),
                tuple(names[t] for t in chosen_target), names, stderr, determined, criterion,
                scores, alone.reshape(len(views), len(lights)).min(axis=0),
                tuple(views[c // len(lights)] for c in chosen))


def _views(scene: Scene, views) -> list[int]:
    """The views an image may be taken from (a single-view scene: its one, 0)."""
    count = len(scene.views)
    if views is None:
        return list(range(max(count, 1)))
    chosen = [views] if isinstance(views, int) else list(views)
    if not chosen or not all(isinstance(v, int | np.integer) and not isinstance(v, bool)
                             and 0 <= v < max(count, 1) for v in chosen):
        raise InputError(f"expected view indices 0 to {max(count, 1) - 1}, got {views!r}",
                         field="views")
    if len(set(chosen)) != len(chosen):
        raise InputError(f"a view is named twice: {views!r}", field="views")
    return [int(v) for v in chosen]


def _unshadowed(scene: Scene, lights) -> Scene:
    """One view's geometry and camera with the candidate lights, without the G-buffer's
    visibility (it belongs to the dataset's own lights)."""
    g = scene.gbuffer
    return Scene(scene.camera, lights, GBuffer(g.position, g.normal, g.mask))


def _with_lights(spec, sample, count: int, intensity):
    fields = {f: getattr(sample, f) for f in spec.fields()}
    value = (np.asarray(sample.IL, float)[0] if intensity is None
             else np.broadcast_to(np.asarray(intensity, float), (3,)))
    return spec.params_type(**{**fields, "IL": np.tile(value, (count, 1))})


def _target(target, names: tuple[str, ...]) -> list[int]:
    if target is None:
        return list(range(len(names)))
    wanted = [target] if isinstance(target, str) else list(target)
    out = []
    for name in wanted:
        hits = [i for i, n in enumerate(names) if n == name or n.split(".")[0] == name]
        if not hits:
            raise InputError(f"unknown target {name!r}; the free parameters are "
                             f"{', '.join(names)}", field="target")
        out += [i for i in hits if i not in out]
    return out


def _with_each(blocks, thetas, picks, target, criterion) -> np.ndarray:
    """Per candidate c, the mean (weakly regularised) criterion of `picks` plus c: one
    batched inverse over every candidate."""
    total = 0.0
    for b, theta in zip(blocks, thetas):
        weak = np.diag(1 / (WEAK_PRIOR * np.maximum(np.abs(theta), 1e-3)) ** 2)
        cov = np.linalg.inv(b[picks].sum(0) + weak + b)  # candidates, p, p
        size = np.maximum(np.abs(theta[target]), 1e-3)
        relative = cov[:, target][:, :, target] / np.outer(size, size)
        if criterion == "A":
            total = total + np.trace(relative, axis1=1, axis2=2)
        elif criterion == "D":
            sign, logdet = np.linalg.slogdet(relative)
            total = total + np.where(sign > 0, logdet, np.inf)
        else:
            total = total + np.sqrt(np.max(np.diagonal(relative, axis1=1, axis2=2), axis=1))
    return total / len(blocks)


def _select(blocks, thetas, target, criterion, images):
    """Greedy picks, then exchanges while the (weakly regularised) criterion drops."""
    chosen, scores = [], []
    for _ in range(images):
        trial = _with_each(blocks, thetas, chosen, target, criterion)
        trial[chosen] = np.inf
        chosen.append(int(np.argmin(trial)))
        scores.append(float(trial[chosen[-1]]))
    improved = True
    while improved:
        improved = False
        for i in range(len(chosen)):
            others = chosen[:i] + chosen[i + 1:]
            trial = _with_each(blocks, thetas, others, target, criterion)
            trial[chosen] = np.inf
            best = int(np.argmin(trial))
            if trial[best] < scores[-1] * (1 - 1e-9):
                chosen[i], scores[-1], improved = best, float(trial[best]), True
    return scores, chosen


def _along_the_way(blocks, theta, chosen, target, names, tol):
    """Per image added, the exact predicted standard errors (inf where undetermined) and
    the target parameters determined by then."""
    rows, determined = [], []
    fitted = np.ones(theta.size, bool)
    for i in range(len(chosen)):
        inverse, _ = information_inverse(blocks[chosen[: i + 1]].sum(0), theta, fitted, tol)
        err = np.sqrt(np.clip(np.diag(inverse), 0, None))
        err[np.isinf(np.diag(inverse))] = np.inf
        rows.append(err)
        determined.append(tuple(names[t] for t in target if np.isfinite(err[t])))
    return np.array(rows), tuple(determined)
