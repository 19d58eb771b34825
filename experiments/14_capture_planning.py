"""Experiment 14: does `phongfit.plan` predict how certain a fit will be, and do its designs
beat the ones users pick without it?

1. Predicted against realised: a 32² glossy Phong sphere (data_synth, pinhole camera), 60
   hemisphere candidates, 6 planned images for h and rs (criterion A, noise 0.01, Ia and IL
   known); the design is rendered and fitted under 200 noise draws, and the spread of every
   target parameter is set against the predicted standard error (goal: within 10%).
2. Planned against a ring (6 lights at 45 degrees) and against random designs (a new random 6
   of the candidates for every draw), same images, noise and known values, for a glossy Phong,
   a rough Strauss and a metal GGX material, on the sphere and on a flat sample (a 2x2 plane
   seen from 2.5 units at 30 degrees, pinhole, where a highlight shows only for lights near
   the mirror direction): the realised RMS relative error of the targets (h and rs; Strauss s
   and m; GGX roughness and metallic) over the draws, the predicted one (the Cramer-Rao bound
   of each design; for random designs the mean over draws), and the ratios to the planned
   design's.
3. Cost: planning time for 50 and 200 candidates on 32² and 64², against one warm fit of the
   planned design.

Writes experiments/results/14_capture_planning.md.
Run: `python experiments/14_capture_planning.py` (several minutes on 2 cores).
"""

import datetime
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from _results import commit as results_commit  # noqa: E402
from _results import publish  # noqa: E402

NOISE, IMAGES = 0.01, 6


def materials(pf):
    return {
        "phong": (pf.PhongParams([0.1, 0.08, 0.06], [0.5, 0.35, 0.25], [0.45, 0.45, 0.5], 60.0,
                                 0.3, [[1.0] * 3]), ["h", "rs"]),
        "strauss": (pf.StraussParams([0.8, 0.5, 0.3], 0.35, 0.2, 0.0, 0.3, [[1.0] * 3]),
                    ["s", "m"]),
        "ggx": (pf.GGXParams([0.9, 0.7, 0.4], 0.3, 0.9, [0.05] * 3, 0.3, [[1.0] * 3]),
                ["roughness", "metallic"]),
    }


def design(pf, scene, lights, params, model):
    """`(scene, truth, known)` of a design: one image per light, each light at the prior's
    first intensity, Ia and every IL known."""
    spec = pf.get_model(model)
    sc = pf.Scene(scene.camera, lights, scene.gbuffer)
    fields = {f: getattr(params, f) for f in spec.fields()}
    truth = spec.params_type(**{**fields, "IL": np.tile(np.asarray(params.IL)[0],
                                                        (len(lights), 1))})
    known = {"Ia": np.asarray(truth.Ia).tolist(), "IL": np.asarray(truth.IL).tolist()}
    return sc, truth, known


def design_fit(pf, scene, lights, params, model, rng):
    """Render the design (one image per light), add noise, fit with Ia and IL known."""
    sc, truth, known = design(pf, scene, lights, params, model)
    on = [[k] for k in range(len(lights))]
    images = [np.asarray(pf.render(truth, sc, lights=o, model=model))
              + rng.normal(0, NOISE, (*scene.gbuffer.shape, 3)) for o in on]
    result = pf.fit(sc, images, lights=on, model=model, known=known, saturation=None,
                    compare=False)
    return result, truth


def flat_sample(pf, size=32):
    """A 2x2 plane (z = 0), normal +z, seen by a pinhole at 30 degrees from the normal."""
    y, x = np.mgrid[1:-1:size * 1j, -1:1:size * 1j]
    position = np.stack([x, y, np.zeros_like(x)], -1)
    normal = np.broadcast_to([0.0, 0, 1], position.shape)
    eye = 2.5 * np.array([0, -np.sin(np.radians(30)), np.cos(np.radians(30))])
    gbuffer = pf.GBuffer(position, normal, np.ones((size, size), bool))
    return pf.Scene(pf.EyeCamera(eye), [pf.DirectionalLight([0, 0, 1])], gbuffer)


def predicted_rms(pf, scene, lights, params, model, target):
    """The Cramer-Rao bound's RMS relative standard error over the target entries."""
    spec = pf.get_model(model)
    sc, truth, known = design(pf, scene, lights, params, model)
    bound = pf.cramer_rao_bound(sc, truth, sigma=NOISE, model=model,
                                lights=[[k] for k in range(len(lights))], known=known)
    values = target_values(pf, model, truth, target, len(lights))
    names = spec.names(len(lights))
    rel = [bound[names.index(n), names.index(n)] / v**2 for n, v in values.items()]
    return float(np.sqrt(np.mean(rel)))


def target_values(pf, model, params, target, num_lights):
    spec = pf.get_model(model)
    names = spec.names(num_lights)
    vector = np.asarray(spec.to_vector(params))
    return {n: vector[i] for i, n in enumerate(names) if n.split(".")[0] in target}


def main():
    code = results_commit()
    import jax

    jax.config.update("jax_enable_x64", True)
    import data_synth as ds
    import phongfit as pf

    scene = ds.make_scene("sphere", size=32, num_lights=1, seed=0).phongfit_scene()
    axis = pf.planning._candidates.view_axis(scene)
    candidates = pf.hemisphere(60, axis=axis)
    lines = ["# Experiment 14: capture planning", "",
             f"commit {code}, {platform.machine()} {platform.system()} ({os.cpu_count()} "
             f"cores), JAX {jax.__version__}, float64, {datetime.date.today()}", "",
             "## 1. Predicted against realised (phong, 200 noise draws)", "",
             "| parameter | predicted stderr | realised spread | ratio |", "|---|---|---|---|"]
    params, target = materials(pf)["phong"]
    plan = pf.plan(scene, candidates, prior=params, images=IMAGES, target=target, noise=NOISE)
    lights = [candidates[c] for c in plan.chosen]
    rng = np.random.default_rng(0)
    draws = []
    for _ in range(200):
        result, truth = design_fit(pf, scene, lights, params, "phong", rng)
        draws.append(target_values(pf, "phong", result.params, target, IMAGES))
    predicted = dict(zip(plan.names, plan.stderr[-1]))
    worst = 0.0
    for name in draws[0]:
        spread = float(np.std([d[name] for d in draws], ddof=1))
        ratio = spread / predicted[name]
        worst = max(worst, abs(ratio - 1))
        lines.append(f"| {name} | {predicted[name]:.4g} | {spread:.4g} | {ratio:.3f} |")
    lines += ["", f"Largest departure from 1: {worst:.3f} (goal <= 0.10: "
                  f"{'met' if worst <= 0.10 else 'not met'}; with 200 draws a spread has a "
                  "sampling error near 5%).", "",
              "## 2. Planned against a ring and random designs (6 images each)", "",
              "| geometry | model | targets | draws | planned | ring 45° | random | "
              "ring / planned | random / planned |", "|---|---|---|---|---|---|---|---|---|"]
    for geometry, where in (("sphere", scene), ("flat sample", flat_sample(pf))):
        where_axis = pf.planning._candidates.view_axis(where)
        where_candidates = pf.hemisphere(60, axis=where_axis)
        ring = pf.ring(IMAGES, 45.0, axis=where_axis)
        for model, (params, target) in materials(pf).items():
            draws = 100 if model == "phong" else 20
            plan = pf.plan(where, where_candidates, prior=params, images=IMAGES,
                           target=target, noise=NOISE, model=model)
            planned = [where_candidates[c] for c in plan.chosen]
            errors = {"planned": [], "ring": [], "random": []}
            predicted = {"planned": predicted_rms(pf, where, planned, params, model, target),
                         "ring": predicted_rms(pf, where, ring, params, model, target),
                         "random": []}
            rng = np.random.default_rng(1)
            for _ in range(draws):
                pick = [where_candidates[c] for c in rng.choice(len(where_candidates), IMAGES,
                                                                replace=False)]
                predicted["random"].append(predicted_rms(pf, where, pick, params, model,
                                                         target))
                for name, lights in (("planned", planned), ("ring", ring), ("random", pick)):
                    result, truth = design_fit(pf, where, lights, params, model, rng)
                    got = target_values(pf, model, result.params, target, IMAGES)
                    true = target_values(pf, model, truth, target, IMAGES)
                    errors[name] += [(got[n] - true[n]) / true[n] for n in got]
            predicted["random"] = float(np.mean(predicted["random"]))
            rms = {k: float(np.sqrt(np.mean(np.square(v)))) for k, v in errors.items()}
            cell = {k: f"{rms[k]:.3g} ({predicted[k]:.3g})" for k in rms}
            lines.append(f"| {geometry} | {model} | {', '.join(target)} | {draws} | "
                         f"{cell['planned']} | {cell['ring']} | {cell['random']} | "
                         f"{rms['ring'] / rms['planned']:.2f} | "
                         f"{rms['random'] / rms['planned']:.2f} |")
    lines += ["", "Realised RMS over draws and target entries of (fitted - true) / true; in "
                  "brackets the predicted one (Cramer-Rao bound of the design).", "",
              "## 3. Planning time (phong, 6 images, targets h and rs)", "",
              "| size | candidates | plan (s) | one warm fit of the design (s) |",
              "|---|---|---|---|"]
    params, target = materials(pf)["phong"]
    for size in (32, 64):
        sized = ds.make_scene("sphere", size=size, num_lights=1, seed=0).phongfit_scene()
        for count in (50, 200):
            cands = pf.hemisphere(count, axis=axis)
            pf.plan(sized, cands, prior=params, images=IMAGES, target=target)  # compile
            start = time.perf_counter()
            plan = pf.plan(sized, cands, prior=params, images=IMAGES, target=target)
            planning = time.perf_counter() - start
            lights = [cands[c] for c in plan.chosen]
            design_fit(pf, sized, lights, params, "phong", np.random.default_rng(2))
            start = time.perf_counter()
            design_fit(pf, sized, lights, params, "phong", np.random.default_rng(3))
            fitting = time.perf_counter() - start
            lines.append(f"| {size}² | {count} | {planning:.2f} | {fitting:.2f} |")
    publish("14_capture_planning", lines)


if __name__ == "__main__":
    main()
