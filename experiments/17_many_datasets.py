"""Experiment 17: many same-shaped datasets, one after another (what `phongfit fit D1 D2 ...`
does) against one batched solve (`vmap` over the datasets).

N datasets of one scene (a sphere, 3 point lights, one image each, noise 0.01), each its
own material, all of the same shapes: the solves of `phongfit.fit` (the model's start, the
refinement and the final solve, what a compiled fit runs) one dataset after another, warm,
against the same solve `vmap`ped over the N datasets stacked, warm (the first call of each
compiles, and is reported apart). Both from the same data, in float64, the same solver and
tolerances; the batched results are checked against the sequential ones. Medians of 5.
Models: phong (one start) and ggx (four starts, refined one after another).

Writes experiments/results/17_many_datasets.md.
Run: `python experiments/17_many_datasets.py` (a few minutes on 2 cores).
"""

import sys
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)
import equinox as eqx  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).parent))
from _results import median_time, publish  # noqa: E402

import data_synth as ds  # noqa: E402
import phongfit as pf  # noqa: E402
from phongfit._solve import default_tolerances, make_solver  # noqa: E402
from phongfit.fitting import _fit  # noqa: E402
from phongfit.fitting._observe import as_images, lights_per_image, model_data  # noqa: E402

COUNTS = (1, 4, 16)
SIZE = 64
REPEATS = 5


def _truth(model: str, rng, num_lights: int):
    lights = [0.3] * 3, rng.uniform(0.3, 0.8, (num_lights, 3))
    if model == "ggx":
        return pf.GGXParams(rng.uniform(0.2, 0.9, 3), float(rng.uniform(0.2, 0.6)),
                            float(rng.uniform(0, 1)), [0.2, 0.15, 0.1], *lights)
    return pf.PhongParams([0.2, 0.15, 0.1], rng.uniform(0.2, 0.7, 3), [0.4, 0.4, 0.45],
                          float(rng.uniform(10, 60)), *lights)


def datasets(model: str, count: int):
    """`count` (data, start_data) pairs of one scene, each its own material and noise."""
    scene = ds.make_scene("sphere", size=SIZE, num_lights=3, seed=1).phongfit_scene()
    spec = pf.get_model(model)
    out = []
    for seed in range(count):
        rng = np.random.default_rng(seed)
        truth = _truth(model, rng, 3)
        image = np.asarray(pf.render(truth, scene))
        image = image + np.asarray(scene.gbuffer.mask)[..., None] * rng.normal(0, 0.01,
                                                                                image.shape)
        known = {"Ia": [0.3] * 3, "IL": [np.asarray(truth.IL[0]).tolist(), None, None]}
        values, free = spec.parse_known(known, 3)
        images = as_images([image], scene.gbuffer.shape)
        data, start, _, _ = model_data(spec, scene, images, lights_per_image(None, 1, 3),
                                       values, free, None, None, spec.ties(known, 3))
        out.append((data, start))
    return spec, out


def measure(model: str, count: int) -> dict:
    spec, pairs = datasets(model, count)
    rtol, atol = default_tolerances(jnp.float64)
    solver = make_solver("lm", rtol, atol, polish=True)
    loose = make_solver("lm", max(rtol, 1e-6), max(atol, 1e-8))

    def one(data, start):
        return _fit._solve(spec, data, start, solver, loose, 1024)

    def sequential():
        return [jax.block_until_ready(one(d, s)) for d, s in pairs]

    stack = lambda *leaves: jnp.stack(leaves)  # noqa: E731
    data = jax.tree_util.tree_map(stack, *[d for d, _ in pairs])
    start = jax.tree_util.tree_map(stack, *[s for _, s in pairs])
    batched_fn = eqx.filter_jit(eqx.filter_vmap(one))

    def batched():
        return jax.block_until_ready(batched_fn(data, start))

    begin = time.perf_counter()
    alone = sequential()
    first_sequential = time.perf_counter() - begin
    begin = time.perf_counter()
    together = batched()
    first_batched = time.perf_counter() - begin
    worst = max(float(np.max(np.abs(np.asarray(together.phi[i]) / np.asarray(a.phi) - 1)))
                for i, a in enumerate(alone))
    return {"model": model, "count": count, "first_sequential": first_sequential,
            "first_batched": first_batched, "sequential": median_time(sequential, REPEATS),
            "batched": median_time(batched, REPEATS), "worst": worst,
            "steps": [int(a.steps) for a in alone]}


def main() -> None:
    rows = []
    for model in ("phong", "ggx"):
        for count in COUNTS:
            r = measure(model, count)
            rows.append(f"| {model} | {count} | {1e3 * r['sequential']:.0f} | "
                        f"{1e3 * r['batched']:.0f} | {r['batched'] / r['sequential']:.2f} | "
                        f"{r['first_sequential']:.1f} | {r['first_batched']:.1f} | "
                        f"{min(r['steps'])}-{max(r['steps'])} | {r['worst']:.1e} |")
            print(rows[-1], flush=True)
    publish("17_many_datasets", [
        f"# Many same-shaped datasets: one after another against one vmap ({SIZE}², 3 point "
        "lights, float64)", "",
        f"The solve of each dataset (start, refinement, final solve), warm, median of "
        f"{REPEATS}; first calls (compilation included) apart; max rel. difference: the "
        "largest relative difference of any parameter between the batched and the "
        "sequential solves.", "",
        "| model | datasets | one after another (ms) | vmap (ms) | vmap / sequential | "
        "first, sequential (s) | first, vmap (s) | final steps | max rel. difference |",
        "|---|---|---|---|---|---|---|---|---|", *rows])


if __name__ == "__main__":
    main()
