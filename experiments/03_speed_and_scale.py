"""Experiment 3: speed and scale.

Time to converge against image size (64^2 to 2048^2, 3 point lights) and number of lights
(1-8 at 256^2), for phongfit in float64 and float32: the warm fit (median of 5 after the
first call, with min and max), the first result (that first call, compilation included: the
cost of a one-off fit), both against one render (median of 5); peak memory (resident set of
a fresh process doing one fit, less that of a process that only renders). Each
configuration runs in its own process, which runs nothing but phongfit.

The comparisons with other solvers (scipy, optimistix and jaxopt on the dense residual,
Adam) are experiment 00's, on equal terms: the same start, pixels, precision and target.

Writes experiments/results/03_speed_and_scale.md and .png.
Run: `python experiments/03_speed_and_scale.py` (a few minutes).
"""

import json
import resource
import subprocess
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
from _results import median_time, publish, pyplot  # noqa: E402

SIZES = (64, 128, 256, 512, 1024, 2048)
LIGHTS = (1, 2, 4, 8)
REPEATS = 5
NOISE = 0.01


def worker(precision: str, size: int, num_lights: int, fit: bool) -> dict:
    import jax

    jax.config.update("jax_enable_x64", precision == "float64")
    import numpy as np

    import data_synth as ds
    import phongfit as pf

    scene = ds.make_scene("sphere", size=size, num_lights=num_lights, seed=1).phongfit_scene()
    rng = np.random.default_rng(0)
    truth = pf.PhongParams([0.2, 0.15, 0.1], [0.6, 0.35, 0.2], [0.4, 0.4, 0.45], 35.0,
                           [0.3] * 3, rng.uniform(0.3, 0.8, (num_lights, 3)))
    clean = np.asarray(pf.render(truth, scene))
    image = clean + np.asarray(scene.gbuffer.mask)[..., None] * rng.normal(0, NOISE,
                                                                            clean.shape)
    known = {"Ia": [0.3] * 3, "IL": [np.asarray(truth.IL[0]).tolist()]
             + [None] * (num_lights - 1)}

    render = median_time(lambda: pf.render(truth, scene).block_until_ready(), REPEATS)
    out = {"render_s": render, "pixels": int(np.asarray(scene.gbuffer.mask).sum())}
    if fit:
        start = time.perf_counter()
        result = pf.fit(scene, image, known=known, saturation=None)
        out["first_fit_s"] = time.perf_counter() - start
        times = []
        for _ in range(REPEATS):
            start = time.perf_counter()
            pf.fit(scene, image, known=known, saturation=None)
            times.append(time.perf_counter() - start)
        out["fit_s"], out["fit_min_s"], out["fit_max_s"] = (
            float(np.median(times)), min(times), max(times))
        out["steps"] = result.steps
        out["rmse"] = result.rmse
    out["max_rss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    return out


def run(precision, size, lights, fit=True) -> dict:
    out = subprocess.run([sys.executable, __file__, precision, str(size), str(lights),
                          str(int(fit))], capture_output=True, text=True, check=True).stdout
    return json.loads(out.strip().splitlines()[-1])


def main() -> None:
    if len(sys.argv) > 1:
        precision, size, lights, fit = sys.argv[1:5]
        print(json.dumps(worker(precision, int(size), int(lights), fit == "1")))
        return
    rows = []
    for precision in ("float64", "float32"):
        for size in SIZES:
            result = run(precision, size, 3)
            result["render_only_rss_mb"] = run(precision, size, 3, fit=False)["max_rss_mb"]
            rows.append({"precision": precision, "size": size, "lights": 3, **result})
        for lights in LIGHTS:
            if lights != 3:
                rows.append({"precision": precision, "size": 256, "lights": lights,
                             **run(precision, 256, lights)})
    _write(rows)


def _write(rows) -> None:
    def ratio(row, key):
        return f"{row[key] / row['render_s']:.1f}" if key in row else "-"

    lines = ["# Experiment 3: speed and scale (2-core x86_64 CPU, no GPU; sphere, noise 0.01)",
             "", f"Warm fit: median of {REPEATS} after the first call (min-max); first "
             "result: that first call, compilation included; fit memory: a fit process's "
             "peak resident memory less a render-only process's. Comparisons with other "
             "solvers: experiment 00 (results/benchmark.md).", "",
             "| precision | size | lights | pixels | render (ms) | fit (ms) | min-max (ms) | "
             "fit / render | first result (s) | steps | fit memory (MB) |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        memory = (f"{r['max_rss_mb'] - r['render_only_rss_mb']:.0f}"
                  if "render_only_rss_mb" in r else "-")
        lines.append(f"| {r['precision']} | {r['size']}^2 | {r['lights']} | {r['pixels']} | "
                     f"{1e3 * r['render_s']:.2f} | {1e3 * r['fit_s']:.1f} | "
                     f"{1e3 * r['fit_min_s']:.1f}-{1e3 * r['fit_max_s']:.1f} | "
                     f"{ratio(r, 'fit_s')} | {r['first_fit_s']:.2f} | {r['steps']} | "
                     f"{memory} |")
    sized = [r for r in rows if r["lights"] == 3 and r["precision"] == "float64"]
    slope = _slope([r["pixels"] for r in sized[2:]], [r["fit_s"] for r in sized[2:]])
    lit = [r for r in rows if r["size"] == 256 and r["precision"] == "float64"]
    lit.sort(key=lambda r: r["lights"])
    lines += ["", f"Fit time grows as pixels^{slope:.2f} (float64, 256^2 and up) and, at 256^2, "
              f"from {1e3 * lit[0]['fit_s']:.0f} ms with 1 light to "
              f"{1e3 * lit[-1]['fit_s']:.0f} ms with {lit[-1]['lights']}."]
    table = publish("03_speed_and_scale", lines, lambda path: _figure(rows, path))
    table.with_suffix(".json").write_text(json.dumps(rows, indent=1))


def _slope(x, y) -> float:
    import numpy as np

    return float(np.polyfit(np.log(x), np.log(y), 1)[0])


def _figure(rows, path) -> None:
    plt = pyplot()

    fig, (left, right) = plt.subplots(1, 2, figsize=(10, 4))
    for precision in ("float64", "float32"):
        sized = [r for r in rows if r["lights"] == 3 and r["precision"] == precision]
        pixels = [r["pixels"] for r in sized]
        left.loglog(pixels, [r["fit_s"] for r in sized], "o-", label=f"fit {precision}")
        left.loglog(pixels, [r["render_s"] for r in sized], "--", label=f"render {precision}")
        right.loglog(pixels, [max(r["max_rss_mb"] - r["render_only_rss_mb"], 1) for r in sized],
                     "o-", label=precision)
    left.set_xlabel("masked pixels")
    left.set_ylabel("seconds")
    left.legend()
    right.set_xlabel("masked pixels")
    right.set_ylabel("extra peak memory of a fit (MB)")
    right.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=100)


if __name__ == "__main__":
    main()
