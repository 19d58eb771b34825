"""Experiment 18: does `phongfit.plan` choose views as well as lights, on a multi-view scene?

The scene: the flat sample of experiment 14 (a 2x2 plane, normal +z, 32² points) seen by 6
pinhole cameras on a ring about its normal (every 60 degrees of azimuth, 2.5 units away,
alternately 30 and 60 degrees from the normal), one G-buffer per view
(`Scene.from_views`). Candidates: 60 directional lights on the hemisphere above the sample;
each candidate image is one of the 6 views with one light on (360 pairs).

Designs of 6 images each, for a glossy Phong, a rough Strauss and a metal GGX material (the
materials and targets of experiment 14: h and rs; s and m; roughness and metallic), noise
0.01, Ia and every IL known:

- planned: `plan` over the 360 (view, light) pairs;
- one view, planned lights: the lights planned for view 0 alone (the capture of a rig with
  one camera), the views left out of the choice;
- turntable: each view once, lit by a light at its camera (a co-located light, the common
  turntable set-up);
- random: a new random 6 of the 360 pairs for every draw.

Each design is rendered and fitted under the same noise draws. Per design the table gives
the realised relative error of the targets, (fitted - true) / true over the draws and target
entries: its median of absolute values and its RMS; the predicted RMS (the Cramer-Rao bound
of the design; for random designs the mean over draws); how many draws ended off, with some
target's error above 5 predicted standard errors (a fit that did not reach the optimum, or a
design that leaves the target undetermined); and the median's ratio to the planned design's.
The fit of a multi-view design sees each image at its own view's pixels (`fit(...,
views=...)`, as a multi-view dataset's fit; the bound takes the per-image masks of the views,
the same pixels).

Writes experiments/results/18_planning_views.md.
Run: `python experiments/18_planning_views.py` (about 10 minutes on 2 cores).
"""

import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from _results import commit as results_commit  # noqa: E402
from _results import publish  # noqa: E402

NOISE, IMAGES, SIZE, DRAWS = 0.01, 6, 32, 20


def views_scene(pf):
    """The flat sample seen from 6 pinholes on a ring about +z."""
    y, x = np.mgrid[1:-1:SIZE * 1j, -1:1:SIZE * 1j]
    position = np.stack([x, y, np.zeros_like(x)], -1)
    normal = np.broadcast_to([0.0, 0, 1], position.shape)
    gbuffer = pf.GBuffer(position, normal, np.ones((SIZE, SIZE), bool))
    cameras = []
    for v in range(6):
        azimuth, off = np.radians(60.0 * v), np.radians(30.0 if v % 2 == 0 else 60.0)
        eye = 2.5 * np.array([np.sin(off) * np.cos(azimuth), np.sin(off) * np.sin(azimuth),
                              np.cos(off)])
        cameras.append(pf.EyeCamera(eye))
    return pf.Scene.from_views([(c, gbuffer) for c in cameras],
                               [pf.DirectionalLight([0, 0, 1])]), cameras


def view_masks(scene, views):
    """Per image, the pixels of the stacked frame its view sees."""
    out = np.zeros((len(views), *scene.gbuffer.shape), bool)
    for i, v in enumerate(views):
        row, height, width = scene.views[v]
        out[i, row:row + height, :width] = True
    return out


def design(pf, scene, lights, params, model):
    """`(scene, truth, known)`: one image per light, at the prior's first intensity."""
    spec = pf.get_model(model)
    sc = pf.Scene(scene.camera, lights, scene.gbuffer, scene.views)
    fields = {f: getattr(params, f) for f in spec.fields()}
    truth = spec.params_type(**{**fields, "IL": np.tile(np.asarray(params.IL)[0],
                                                        (len(lights), 1))})
    known = {"Ia": np.asarray(truth.Ia).tolist(), "IL": np.asarray(truth.IL).tolist()}
    return sc, truth, known


def target_values(pf, model, params, target, num_lights):
    spec = pf.get_model(model)
    vector = np.asarray(spec.to_vector(params))
    return {n: vector[i] for i, n in enumerate(spec.names(num_lights))
            if n.split(".")[0] in target}


def predicted(pf, scene, lights, views, params, model, target):
    """`(RMS relative standard error over the targets, per target entry the standard
    error)` of the design's Cramer-Rao bound."""
    sc, truth, known = design(pf, scene, lights, params, model)
    bound = pf.cramer_rao_bound(sc, truth, sigma=NOISE, model=model,
                                lights=[[k] for k in range(len(lights))], known=known,
                                mask=view_masks(scene, views))
    names = pf.get_model(model).names(len(lights))
    values = target_values(pf, model, truth, target, len(lights))
    variance = {n: bound[names.index(n), names.index(n)] for n in values}
    rms = float(np.sqrt(np.mean([variance[n] / v**2 for n, v in values.items()])))
    return rms, {n: float(np.sqrt(variance[n])) for n in values}


def fit_error(pf, scene, lights, views, params, model, target, stderr, rng):
    """`(relative errors, the largest error in predicted standard errors)` of the targets
    in one noisy fit of the design (`stderr`: per target entry, the predicted one)."""
    sc, truth, known = design(pf, scene, lights, params, model)
    on = [[k] for k in range(len(lights))]
    images = [np.asarray(pf.render(truth, sc, lights=o, model=model))
              + rng.normal(0, NOISE, (*scene.gbuffer.shape, 3)) for o in on]
    images = [np.where(np.isfinite(im), im, 0.0) for im in images]
    result = pf.fit(sc, images, lights=on, model=model, known=known, saturation=None,
                    compare=False, views=list(views))
    got = target_values(pf, model, result.params, target, len(lights))
    true = target_values(pf, model, truth, target, len(lights))
    return ([(got[n] - true[n]) / true[n] for n in got],
            max(abs(got[n] - true[n]) / stderr[n] for n in got))


def main():
    code = results_commit()
    import jax

    jax.config.update("jax_enable_x64", True)
    import phongfit as pf

    exp14 = __import__("importlib").import_module("14_capture_planning")
    scene, cameras = views_scene(pf)
    candidates = pf.hemisphere(60)
    turntable = ([pf.DirectionalLight(np.asarray(c.eye) / np.linalg.norm(c.eye))
                  for c in cameras], list(range(6)))
    lines = ["# Experiment 18: planning views and lights on a multi-view scene", "",
             f"commit {code}; the flat sample seen from 6 views, {SIZE}² points each, 60 "
             f"hemisphere lights (360 view-light pairs), {IMAGES} images per design, noise "
             f"{NOISE}, {DRAWS} draws per material, float64.", "",
             "| model | targets | design | realised median | realised RMS | predicted RMS | "
             "draws off | median / planned's | views |",
             "|---|---|---|---|---|---|---|---|---|"]
    for model, (params, target) in exp14.materials(pf).items():
        start = time.perf_counter()
        plan = pf.plan(scene, candidates, prior=params, images=IMAGES, target=target,
                       noise=NOISE, model=model)
        planning = time.perf_counter() - start
        one = pf.plan(scene, candidates, prior=params, images=IMAGES, target=target,
                      noise=NOISE, model=model, views=[0])
        designs = {"planned": ([candidates[c] for c in plan.chosen], list(plan.views)),
                   "one view, planned lights": ([candidates[c] for c in one.chosen],
                                                list(one.views)),
                   "turntable": turntable}
        bounds = {k: predicted(pf, scene, *d, params, model, target)
                  for k, d in designs.items()}
        expected = {k: b[0] for k, b in bounds.items()}
        expected["random"] = []
        errors = {k: [] for k in (*designs, "random")}
        off = dict.fromkeys(errors, 0)
        rng = np.random.default_rng(1)
        for _ in range(DRAWS):
            pairs = rng.choice(6 * len(candidates), IMAGES, replace=False)
            pick = ([candidates[p % len(candidates)] for p in pairs],
                    [int(p // len(candidates)) for p in pairs])
            bounds["random"] = predicted(pf, scene, *pick, params, model, target)
            expected["random"].append(bounds["random"][0])
            for name, d in (*designs.items(), ("random", pick)):
                relative, worst = fit_error(pf, scene, *d, params, model, target,
                                            bounds[name][1], rng)
                errors[name] += relative
                off[name] += worst > 5
        expected["random"] = float(np.mean(expected["random"]))
        median = {k: float(np.median(np.abs(v))) for k, v in errors.items()}
        for name in errors:
            views = ",".join(map(str, designs[name][1])) if name in designs else "random"
            lines.append(f"| {model} | {', '.join(target)} | {name} | {median[name]:.3g} | "
                         f"{np.sqrt(np.mean(np.square(errors[name]))):.3g} | "
                         f"{expected[name]:.3g} | {off[name]} of {DRAWS} | "
                         f"{median[name] / median['planned']:.3g} | {views} |")
        lines.append(f"| {model} | | planning time | {planning:.2f} s | | | | | |")
    lines += ["", "Realised: over draws and target entries of (fitted - true) / true. Draws "
                  "off: some target more than 5 predicted standard errors from the truth. "
                  "Planning time: over 360 pairs, compilation included."]
    publish("18_planning_views", lines)


if __name__ == "__main__":
    main()
