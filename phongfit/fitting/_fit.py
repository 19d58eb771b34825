"""`fit`: recover the unknown parameters of any reflectance model (`phongfit.MODELS`) from
observed images of a known scene. One pipeline for every model: the model's terms and start,
its normal equations (its own fast path, or forward-mode blocks), optimistix on the
compressed residual (`phongfit._solve`), and one report."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._data import per_view, weighted_energy
from .._errors import InputError
from .._known import merge_known
from .._mappings import make_room
from .._memory import array_bytes, release
from .._project import projection
from .._scene import Scene
from .._solve import Solved, default_tolerances, make_solver, solve_normals
from ..models import ModelData, NormalEquations, get_model
from . import _stored
from ._bounds import SOLVED, settle_bounds
from ._distributed import processes
from ._evaluate import evaluate
from ._observe import as_images, lights_per_image, usable_mask
from ._report import (
    common_scale,
    left_out_notes,
    report,
    result_message,
    stderr_by_field,
)
from ._result import FitResult
from ._robust import robust_scale, robust_weights
from ._shard import device_count, put_like, shard_pixels, to_host
from ._simpler import comparison_inputs, is_exact, sample_rmse, simpler_fit, simpler_warning
from ._starts import best_start, refines, start_lights, starts_of
from ._views import fit_data


@_stored.in_one_fit
def fit(scene, images=None, *, model: str = "phong", lights=None, known=None, mask=None,
        solver: str = "lm", gauge: bool = True, saturation="auto",
        loss: str = "linear", loss_scale: float | None = None, max_steps: int = 1024,
        rtol: float | None = None, atol: float | None = None,
        callback: Callable[[float], None] | None = None, compare: bool = True,
        texture: bool = False, holdout: int | None = None,
        devices: int | None = None, views=None, donate: bool = False) -> FitResult:
    """Fit the parameters of a reflectance model that are not known to observed images of a
    known scene.

    **Arguments:**

    - `scene`: a `Scene`, or a loaded `Dataset` (then its images, lights and known values are
      used and `images` is left out).
    - `images`: one linear `(H, W, 3)` image (or `(H, W)` grey), or a list of them.
    - `model`: the reflectance model, one of `phongfit.MODELS` (default `"phong"`).
    - `lights`: for each image, the indices of the lights that were on (default: all).
    - `known`: known values by parameter field, e.g. `{"Ia": 0.3, "IL": [[0.7, 0.7, 0.7],
      None]}` (`IL` a list with None where unknown, or `{k: value}`); the rest is fitted.
    - `mask`: optional `(H, W)` (or per image `(n, H, W)`) usable pixels, on top of the
      G-buffer's mask.
    - `views`: for a multi-view scene (`Scene.from_views`), per image the view it was taken
      from; each image is then its view's `(h, w, 3)` (or the stacked frame's, which is
      cropped to the view), and the fit reads each image at its own view's pixels only,
      so that its cost is linear in them. A `Dataset`'s images say their view.
    - `solver`: `"lm"` (Levenberg-Marquardt), `"gauss-newton"`, `"dogleg"` or `"bfgs"`.
    - `gauge`: apply the model's gauges (Ia = 1; for the Phong family IL of one light = 1)
      to directions the data cannot tell; if False, such parameters are reported
      undetermined instead.
    - `saturation`: values at or above this linear level are left out: one level, None
      (keep every value) or a list with one per image. `"auto"` (the default): a
      `Dataset`'s own levels (integer files saturate at their maximum code; float files,
      HDR, only at the scene's `saturation`, if it gives one), else 1.
    - `loss`: `"linear"` (least squares), or `"huber"` / `"cauchy"` for data with outliers
      (iteratively reweighted; see `phongfit.fitting._robust`). `loss_scale` fixes the
      residual scale (default: from the data, 1.4826 * MAD).
    - `max_steps`, `rtol`, `atol`: solver limits and tolerances (defaults by precision).
    - `callback`: called with the sum of squared residuals at each solver evaluation.
    - `compare`: for a model that names a simpler one (Strauss and GGX: Phong), fit that too
      when the residual is not negligible, and warn when this fit's residual is far above
      it (a poor optimum, or a known value or bound that constrains the fit). It reads its
      own copy of the masked pixels, or beyond `SIMPLER_VALUES` pixel-images (about a
      million) an even sample of them, on which this fit's residual is then measured too
      (`phongfit.fitting._simpler`).
    - `texture`: fit a per-pixel colour map with the global parameters (the model's
      `texture` field: rd for the Phong family, base_color for GGX; two or more images
      with different lights; `phongfit.fit_textured`, which takes `gauge`, `saturation` and
      `max_steps` only).

    - `devices`: how many devices the pixels are split over (default: every visible one,
      `jax.devices()`; the result records how many were used). After
      `phongfit.initialize_distributed`, every device of every process.
    - `holdout`: with a `Dataset`, leave every `holdout`-th image out of the fit (images
      holdout-1, 2 holdout-1, ...) and report how well the fit predicts them
      (`FitResult.holdout`, `phongfit.evaluate`'s overall metrics and the files).
    - `donate`: hand the images and the scene's G-buffer over to the fit (as `jax.jit`'s
      `donate_argnums`), which lets go of each once it has read it: the images once their
      values are taken (a `Dataset`'s entries' `pixels` become None), each G-buffer array
      once its masked pixels' rows are taken for the terms (deleted; the mask is kept). Neither
      may be used afterwards. For the largest fits, whose peak memory they would otherwise
      add to (4096² in float64); `phongfit fit` donates what it loaded for the fit alone.
      (The comparison's copy is taken first.) A hold-out or a textured fit keeps them.

    **Returns:** a `FitResult`. Non-convergence, undetermined parameters and parameters at a
    bound of their range are reported in it, not raised; bad input raises `InputError`.
    """
    make_room()  # for this fit's compiled solves, in a process that has compiled many
    if holdout is not None:  # the held-out images are judged on the scene: nothing donated
        options = dict(model=model, known=known, solver=solver, gauge=gauge,
                       saturation=saturation, loss=loss, loss_scale=loss_scale,
                       max_steps=max_steps, rtol=rtol, atol=atol, callback=callback,
                       compare=compare, texture=texture, devices=devices)
        return _holding_out(scene, images, lights, mask, holdout, options, views)
    spec = get_model(model)
    compared = compare and spec.simpler is not None
    donate = donate and not texture
    scene, images, lights, known, saturation, views = _unpack(scene, images, lights, known,
                                                              saturation, views, donate)
    if scene.views and views is None and mask is None:
        raise InputError("a multi-view scene's images each belong to one view: fit a "
                         "Dataset (phongfit.load_dataset), whose images say their view, or "
                         "give views, per image the view it was taken from", field="scene")
    if views is not None and not scene.views:
        raise InputError("views is for a multi-view scene (Scene.from_views); this scene has "
                         "one view", field="views")
    if texture and scene.views:
        raise InputError("a textured fit takes one view: a multi-view dataset's pixels are "
                         "different surface points in each view", field="texture")
    if texture:
        from ._texture import fit_textured

        for option, value, default in (("solver", solver, "lm"), ("loss", loss, "linear"),
                                       ("mask", mask, None), ("devices", devices, None)):
            if value != default if default is not None else value is not None:
                raise InputError(f"a textured fit takes no {option} option (it uses "
                                 "Levenberg-Marquardt on every pixel of the G-buffer's mask)",
                                 field=option)
        return fit_textured(scene, images, lights=lights, known=known, model=model,
                            saturation=saturation, gauge=gauge, max_steps=min(max_steps, 100))
    num_lights = scene.num_lights
    images = [] if images is None else images
    if isinstance(images, np.ndarray | jax.Array) and np.ndim(images) in (2, 3):
        images = [images]
    if views is None:
        images = as_images(images, scene.gbuffer.shape)
    elif not (images := list(images)):  # its own list, which a donated fit empties
        raise InputError("no observed image given", field="images")
    lights_on = lights_per_image(lights, len(images), num_lights)
    values, free = spec.parse_known(known, num_lights)
    if not free.any():
        raise InputError("every parameter is known: there is nothing to fit", field="known")
    usable = usable_mask(mask, scene.gbuffer.shape, len(images))
    ties = spec.ties(known, num_lights)
    arguments = dict(scene=scene, images=images, lights=lights, known=known, mask=usable,
                     views=views, saturation=saturation, max_steps=max_steps)
    # The simpler model's fit reads its own copy of the masked pixels, taken before this fit
    # lets go of the inputs.
    comparison = comparison_inputs(scene, images, usable, arguments) if compared else None
    data, start_data, counts, used = fit_data(spec, scene, images, lights_on, values, free,
                                              usable, saturation, ties, views, donate=donate)
    release(data)  # the host copies that building the data made and freed
    count = device_count(devices)
    data, count = shard_pixels(data, count)
    start_data, _ = shard_pixels(start_data, count)
    default_rtol, default_atol = default_tolerances(data.observed.dtype)
    rtol, atol = rtol or default_rtol, atol or default_atol
    optimiser = make_solver(solver, rtol, atol, polish=True)
    loose = make_solver(solver, max(rtol, 1e-6), max(atol, 1e-8))
    few = start_lights(spec, lights_on, free, ties, views)
    solved = _stored.call(_solve, (spec, data, start_data, optimiser, loose, max_steps,
                                   callback, few), SOLVED)
    notes = []
    if loss != "linear":
        solved, data, notes = _reweight(spec, solved, data, start_data, optimiser, loose, loss,
                                        loss_scale, max_steps=max_steps, callback=callback,
                                        few=few)
    solved, data, sentences, bound = settle_bounds(spec, solved, data, optimiser, rtol,
                                                    max_steps)
    # After the settle step, which waits for the solve's result (JAX dispatches it
    # asynchronously): what the solves freed is handed back, not what they still hold.
    release(size := array_bytes(data))
    notes = left_out_notes(counts) + notes + bound
    out = report(spec, solved, data, used, gauge=gauge, notes=notes, bound_sentences=sentences)
    warnings = out.warnings
    dtype = data.observed.dtype
    kept = dict(steps=int(solved.steps), result=result_message(solved.result),
                start=spec.from_vector(jnp.asarray(solved.start, dtype), num_lights),
                IL_scale=common_scale(spec, out.phi, data))
    if compared:
        scale = _data_rms(data)
        # This fit's arrays are let go before the simpler model's are made, so that the peak
        # memory is the larger of the two fits, not their sum.
        del data, start_data, solved
        release(size)
        rmse, simpler = out.rmse, None
        if not is_exact(rmse, scale):
            simpler = simpler_fit(spec, dict(comparison.arguments))
            if comparison.sampled:  # this fit's residual, on the sample
                rmse = sample_rmse(spec, out.phi, comparison, lights_on, values, free, ties)
        warnings += simpler_warning(spec, rmse, scale, simpler, comparison)
    err = np.sqrt(np.clip(np.diag(out.covariance), 0, None))
    err[np.diag(out.covariance) == np.inf] = np.inf
    return FitResult(
        params=spec.from_vector(np.asarray(out.phi, dtype), num_lights), model=spec.name,
        stderr=stderr_by_field(spec, err, num_lights), covariance=out.covariance,
        param_names=spec.names(num_lights), rmse=out.rmse, converged=out.converged,
        identifiability=out.identifiability, pixels={**counts, "values_used": used},
        warnings=warnings, devices=count, processes=processes(), **kept)


def _holding_out(dataset, images, lights, mask, every, options, views=None) -> FitResult:
    """The fit of a dataset without every `every`-th image, judged on those."""
    if images is not None or not hasattr(dataset, "images") or lights is not None \
            or mask is not None or views is not None:
        raise InputError("holdout splits a Dataset's images: pass the Dataset alone",
                         field="holdout")
    count = len(dataset.images)
    if isinstance(every, bool) or not isinstance(every, int) or not 2 <= every <= count:
        raise InputError(f"expected holdout to be an integer from 2 to the number of images "
                         f"({count}), got {every!r}", field="holdout")
    held = [i for i in range(count) if i % every == every - 1]
    train = dataclasses.replace(dataset, images=tuple(e for i, e in enumerate(dataset.images)
                                                      if i not in held))
    test = dataclasses.replace(dataset, images=tuple(dataset.images[i] for i in held))
    result = fit(train, **options)
    measured = evaluate(test, result)
    return dataclasses.replace(result, holdout={
        "every": every, "images": [e["file"] for e in measured.images], **measured.overall})


def _data_rms(data) -> float:
    """The weighted RMS of the observed values."""
    energy, weight = weighted_energy(data)
    return float(jnp.sqrt(energy / jnp.maximum(weight, 1)))


def _unpack(scene, images, lights, known, saturation="auto", views=None, donate=False):
    """`(scene, images, lights, known, saturation, views)`, from a `Dataset` when one is
    given (`"auto"` saturation: its images' own levels; else 1; `donate`: its images
    handed over). `views`: per image, the view it was taken from, for a multi-view
    dataset; else as given."""
    if images is None and hasattr(scene, "images") and hasattr(scene, "scene"):
        dataset = scene
        if views is not None:
            raise InputError("a Dataset's images say their view: leave out views",
                             field="views")
        pixels = (dataset.hand_over_pixels() if donate
                  else [entry.pixels for entry in dataset.images])
        return (dataset.scene, pixels,
                [entry.lights for entry in dataset.images], merge_known(dataset.known, known),
                dataset.saturation if saturation == "auto" else saturation,
                [entry.view for entry in dataset.images] if dataset.scene.views else None)
    if not isinstance(scene, Scene):
        raise InputError("expected a Scene or a Dataset", field="scene")
    return (scene, images, lights, known, 1.0 if saturation == "auto" else saturation,
            None if views is None else list(views))


@eqx.filter_jit
def _solve(model, data: ModelData, start_data: ModelData, solver, loose_solver,
           max_steps: int, callback=None, few=None) -> Solved:
    """From the model's start (several: `best_start`, the winner refined on the start's
    subsample where it is a small part of the pixels), solved on every pixel; the normal
    equations there. `few`: the images and lights the starts are made from
    (`start_lights`; None: every one)."""
    normal_fn = NormalEquations(model)
    bounds = model.bounds(data.num_lights)
    project = projection(model, start_data, normal_fn)
    starts = starts_of(model, start_data, few, project)
    phi0 = starts[0] if starts.shape[0] == 1 else best_start(
        starts, start_data, loose_solver, max_steps, normal_fn, bounds,
        highlight=model.highlight, project=project, refine=refines(data, start_data))[0]
    phi, result, steps, (jtj, _, ssr) = solve_normals(phi0, data, solver, max_steps=max_steps,
                                                      callback=callback, normal_fn=normal_fn,
                                                      bounds=bounds)
    return Solved(phi0, phi, result, steps, jtj, ssr)


@eqx.filter_jit
def _residuals(model, phi, data: ModelData):
    params = model.from_vector(phi, data.num_lights)
    return per_view(lambda d: model.shade(params, d.terms, d.lights_on) - d.observed, data)


ROBUST_ROUNDS = 20


def _reweight(model, solved, data, start_data, optimiser, loose, loss, loss_scale, *,
              max_steps, callback, few=None):
    """Iteratively reweighted least squares from the plain least-squares solution."""
    base = np.broadcast_to(to_host(data.weight), data.observed.shape) > 0
    weights = base.astype(float)
    for rounds in range(1, ROBUST_ROUNDS + 1):
        residual = to_host(_residuals(model, solved.phi, data))
        scale = loss_scale or robust_scale(residual[base])
        new = robust_weights(residual, loss, scale) * base
        data = eqx.tree_at(lambda d: d.weight, data,
                           put_like(np.asarray(new, data.observed.dtype), data.observed))
        solved = _stored.call(_solve, (model, data, start_data, optimiser, loose, max_steps,
                                       callback, few), SOLVED)
        change, weights = np.max(np.abs(new - weights)), new
        if change < 1e-3:
            break
    down = int(((weights < 0.5) & base).sum())
    return solved, data, [f"{loss} loss: residual scale {scale:.3g}, {rounds} reweighting "
                          f"rounds, {down} values down-weighted below 1/2"]
