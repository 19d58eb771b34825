"""Experiment 23: the compressed residual by a Cholesky factor instead of an
eigen-decomposition.

Each evaluation of the compressed residual (`phongfit._solve`) factors the Jacobi-scaled
J^T J of the free parameters, p x p; with one light per image p grows as three per image
(GGX and Strauss, 128 images: p = 389 and 388). The eigen-decomposition did that for every
evaluation; since this change a Cholesky factor does where it holds (`_solve._cholesky`:
finite, every pivot above the eigen-decomposition's cut-off, parameters flat at a bound left
out) and the eigen-decomposition only where it does not.

For GGX and Strauss, float64 and float32, N = 8, 32 and 128 images of a 128² sphere with one
directional light each (experiment 11's problems, Gaussian noise 0.001, Ia and IL[0] known):

- **per evaluation**: the compressed residual on the coarse subsample the starts race on, at
  each of the model's starts, both ways (median of 10 calls each, then the median over the
  starts), and the normal equations alone, which both ways share;
- **per fit**: a warm `fit` both ways (one timed fit after one that compiles), the largest
  difference of the two fits' parameters (relative to max(|value|, 1e-3)), and the share of
  the evaluations of a fit that the Cholesky factor served (counted in a third fit, whose
  recorder is not timed).

Each precision runs in its own process. Timings on the 2-core development machine vary from
run to run by up to 2x: compare the two ways within a row.

Writes experiments/results/23_compress_factor.md.
Run: `python experiments/23_compress_factor.py` (about 20 minutes on 2 cores).
"""

import json
import statistics
import subprocess
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
from _results import commit as results_commit  # noqa: E402
from _results import publish  # noqa: E402

COUNTS = (8, 32, 128)
MODELS = ("ggx", "strauss")
SIZE = 128
NOISE = 1e-3


def _problem(pf, ds, np, model: str, count: int):
    synth = ds.make_scene("sphere", size=SIZE, num_lights=count, seed=1,
                          light_kind="directional")
    scene = synth.phongfit_scene()
    rng = np.random.default_rng(0)
    intensities = [0.3] * 3, rng.uniform(0.3, 0.8, (count, 3))
    truth = (pf.GGXParams([0.8, 0.5, 0.3], 0.3, 0.4, [0.2, 0.15, 0.1], *intensities)
             if model == "ggx" else pf.StraussParams([0.8, 0.5, 0.3], 0.8, 0.4, 0.0,
                                                      *intensities))
    lights = [[k] for k in range(count)]
    noisy = np.random.default_rng(1)
    images = []
    for on in lights:
        image = np.asarray(pf.render(truth, scene, lights=on))
        images.append((image + NOISE * noisy.standard_normal(image.shape)).astype(image.dtype))
    known = {"Ia": [0.3] * 3, "IL": [np.asarray(truth.IL[0]).tolist()] + [None] * (count - 1)}
    return scene, images, lights, known


def worker(precision: str) -> list:
    import jax

    jax.config.update("jax_enable_x64", precision == "float64")
    import equinox as eqx
    import numpy as np

    import data_synth as ds
    import phongfit as pf
    from phongfit import _solve
    from phongfit.fitting._observe import lights_per_image, usable_mask
    from phongfit.fitting._starts import COARSE_VALUES, coarse
    from phongfit.fitting._views import fit_data
    from phongfit.models import NormalEquations

    factor = _solve._factor
    eigen = lambda scaled, jtr, ssr, norm: _solve._by_eigh(scaled, jtr, ssr, norm)  # noqa: E731
    shares = []

    def recording(scaled, jtr, ssr, norm):
        well = _solve._cholesky(scaled, jtr / norm, ssr)[3]
        jax.debug.callback(lambda w: shares.append(bool(w)), well)
        return factor(scaled, jtr, ssr, norm)

    def use(fn):
        _solve._factor = fn
        jax.clear_caches()

    def timed(f, repeats):
        jax.block_until_ready(f())
        times = []
        for _ in range(repeats):
            begin = time.perf_counter()
            jax.block_until_ready(f())
            times.append(time.perf_counter() - begin)
        return statistics.median(times)

    rows = []
    for model in MODELS:
        spec = pf.get_model(model)
        for count in COUNTS:
            scene, images, lights, known = _problem(pf, ds, np, model, count)
            values, free = spec.parse_known(known, count)
            _, start_data, _, _ = fit_data(
                spec, scene, images, lights_per_image(lights, count, count), values, free,
                usable_mask(None, scene.gbuffer.shape, count), None,
                spec.ties(known, count), None)
            thin = coarse(start_data, COARSE_VALUES, spec.highlight)
            starts = spec.starts(start_data)
            normal_fn, bounds = NormalEquations(spec), spec.bounds(count)
            thetas = [_solve.to_unconstrained(s, thin, bounds) for s in starts]
            row = {"model": model, "precision": precision, "images": count,
                   "p": int(np.sum(free))}
            normal = eqx.filter_jit(lambda t, d: normal_fn(_solve.to_physical(t, d, bounds), d))
            row["normal_ms"] = 1e3 * statistics.median(
                timed(lambda t=t: normal(t, thin), 10) for t in thetas)
            for name, fn in (("eigh", eigen), ("cholesky", factor)):
                use(fn)
                compress = eqx.filter_jit(
                    lambda t, d: _solve._compress(t, d, normal_fn, bounds)[:2])
                row[f"{name}_ms"] = 1e3 * statistics.median(
                    timed(lambda t=t: compress(t, thin), 10) for t in thetas)
            options = dict(model=model, lights=lights, known=known, saturation=None,
                           compare=False)
            vectors = {}
            for name, fn in (("eigh", eigen), ("cholesky", factor)):
                use(fn)
                pf.fit(scene, images, **options)  # compiles
                begin = time.perf_counter()
                result = pf.fit(scene, images, **options)
                row[f"{name}_fit_s"] = time.perf_counter() - begin
                row[f"{name}_rmse"] = float(result.rmse)
                vectors[name] = np.asarray(spec.to_vector(result.params), float)
            a, b = vectors["cholesky"], vectors["eigh"]
            row["difference"] = float(np.max(np.abs(a - b) / np.maximum(np.abs(b), 1e-3)))
            use(recording)
            shares.clear()
            pf.fit(scene, images, **options)
            row["evaluations"] = len(shares)
            row["cholesky_share"] = sum(shares) / max(len(shares), 1)
            use(factor)
            rows.append(row)
            print(json.dumps(row), file=sys.stderr, flush=True)
    return rows


def main() -> None:
    commit = results_commit()
    lines = [f"# The compressed residual by a Cholesky factor or an eigen-decomposition "
             f"(commit {commit})", "",
             f"{SIZE}² sphere, N images of one directional light each, Gaussian noise "
             f"{NOISE:g}, Ia and IL[0] known. Per evaluation: the compressed residual on the "
             "coarse subsample the starts race on (median over the model's starts of the "
             "median of 10 calls), and the normal equations alone, part of both. Per fit: "
             "one warm fit each way, the largest relative difference of their parameters, "
             "and the share of a fit's evaluations the Cholesky factor served.", "",
             "| model | precision | images | p | normal equations (ms) | compressed, eigh "
             "(ms) | compressed, Cholesky (ms) | fit, eigh (s) | fit, Cholesky (s) | "
             "parameters differ by | evaluations | Cholesky share |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for precision in ("float64", "float32"):
        done = subprocess.run([sys.executable, __file__, "--worker", precision],
                              capture_output=True, text=True)
        if done.returncode != 0:
            lines.append(f"| {precision} | failed: "
                         f"{done.stderr.strip().splitlines()[-1][:160]} |")
            continue
        for row in json.loads(done.stdout):
            lines.append(
                f"| {row['model']} | {row['precision']} | {row['images']} | {row['p']} | "
                f"{row['normal_ms']:.2f} | {row['eigh_ms']:.2f} | {row['cholesky_ms']:.2f} | "
                f"{row['eigh_fit_s']:.2f} | {row['cholesky_fit_s']:.2f} | "
                f"{row['difference']:.1e} | {row['evaluations']} | "
                f"{100 * row['cholesky_share']:.1f}% |")
    publish("23_compress_factor", lines)


if __name__ == "__main__":
    if len(sys.argv) > 1 and sys.argv[1] == "--worker":
        print(json.dumps(worker(sys.argv[2])))
    else:
        main()
