"""Benchmark: one render vs one complete fit on a 256x256 sphere with 3 point lights.

Shows, in one process per precision (float64 and float32): compile time of the fit, the median
time of one render and of one complete fit from the default start (after compilation), the
solver steps, and the same fit with `scipy.optimize.least_squares` (trf, 2-point Jacobian) on
a NumPy version of the same model. Prints a table and writes experiments/results/benchmark.md.

Run: `python experiments/00_benchmark_fit.py` (about a minute on 2 cores).
"""

import json
import platform
import subprocess
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
from _baselines import NumpyProblem  # noqa: E402
from _results import median_time, publish  # noqa: E402

SIZE, REPEATS = 256, 7


def measure(precision: str) -> dict:
    import jax

    jax.config.update("jax_enable_x64", precision == "float64")
    import numpy as np

    import data_synth as ds
    import phongfit as pf
    from phongfit._params import to_vector

    synth = ds.make_scene("sphere", size=SIZE, num_lights=3, seed=1)
    scene = synth.phongfit_scene()
    truth = pf.PhongParams([0.2, 0.15, 0.1], [0.6, 0.35, 0.2], [0.4, 0.4, 0.45], 35.0,
                           [0.3] * 3, [[0.7] * 3, [0.4, 0.5, 0.6], [0.5, 0.45, 0.4]])
    image = np.asarray(pf.render(truth, scene))
    known = {"Ia": [0.3] * 3, "IL": [[0.7] * 3, None, None]}

    def median(f):
        return median_time(f, REPEATS)

    render_time = median(lambda: pf.render(truth, scene).block_until_ready())
    t = time.perf_counter()
    result = pf.fit(scene, image, known=known)
    compile_time = time.perf_counter() - t
    fit_time = median(lambda: pf.fit(scene, image, known=known))
    error = float(np.max(np.abs(np.asarray(to_vector(result.params)) / np.asarray(
        to_vector(truth)) - 1)))

    numpy_problem = NumpyProblem(scene, image, known)
    scipy_time = median(numpy_problem.solve)
    pixels = int(np.asarray(pf.shading_geometry(scene).valid).sum())
    return {"precision": precision, "pixels": pixels, "render_s": render_time,
            "fit_s": fit_time, "compile_s": compile_time, "steps": result.steps,
            "max_rel_error": error, "scipy_s": scipy_time}


def main() -> None:
    if len(sys.argv) > 1:
        print(json.dumps(measure(sys.argv[1])))
        return
    rows = []
    for precision in ("float64", "float32"):
        out = subprocess.run([sys.executable, __file__, precision], capture_output=True,
                             text=True, check=True).stdout
        rows.append(json.loads(out.strip().splitlines()[-1]))
    machine = f"{platform.processor() or platform.machine()}, {platform.system()}, CPU only"
    lines = [f"# Fit benchmark: {SIZE}x{SIZE} sphere, 3 point lights ({machine})", "",
             "| precision | masked pixels | render (ms) | fit (ms) | fit / render | compile (s) "
             "| steps | scipy trf 2-point (ms) | scipy / phongfit | max rel. error |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['precision']} | {r['pixels']} | {1e3 * r['render_s']:.2f} | "
                     f"{1e3 * r['fit_s']:.1f} | {r['fit_s'] / r['render_s']:.1f} | "
                     f"{r['compile_s']:.1f} | {r['steps']} | {1e3 * r['scipy_s']:.0f} | "
                     f"{r['scipy_s'] / r['fit_s']:.0f} | {r['max_rel_error']:.1e} |")
    publish("benchmark", lines)


if __name__ == "__main__":
    main()
