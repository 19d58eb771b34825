"""Benchmark: one render against one complete fit on a 256x256 sphere with 3 point lights,
and against scipy's least squares on the same problem, compared on equal terms.

Every configuration runs in its own process (so that its peak memory is its own):

- phongfit in float64 and in float32: the median of 7 warm fits (min and max too), the time
  to the first result (compilation included, the cost of a one-off fit), the steps;
- `scipy.optimize.least_squares` (trf) on a NumPy version of the same model, with a 2-point
  and with the exact Jacobian, each from a generic guess and from phongfit's own data-driven
  start (`FitResult.start`): the median of 5 (min, max), its function evaluations;
- the same model in JAX on the same pixels, as the dense residual a JAX user writes, handed
  to optimistix's Levenberg-Marquardt (rtol 1e-10, atol 1e-12, as phongfit's) and to jaxopt's
  (tol 1e-12; if jaxopt installs), each from both starts, and to Adam (cosine decay, 5000
  steps, from phongfit's start, at the best of four rates by final loss): warm median of 5,
  the first call (compilation included) apart.

What is equal: the pixels (every masked pixel, none left out: phongfit with
`saturation=None`, which the NumPy model matches), the known values (Ia and IL[0]), the
renders' model. What each reaches is checked, not assumed: the largest relative error of
any parameter against the truth, which every float64 row must bring below `TARGET`. What
differs, said in the table: scipy runs in float64 only (the float32 row is phongfit's
alone), and each solver stops by its own criteria (phongfit rtol 1e-10, atol 1e-12 in
float64; scipy xtol = ftol = 1e-12; Adam after its steps). Peak memory is the process's
peak resident memory beyond what it held once the data were made.

Writes experiments/results/benchmark.md.
Run: `python experiments/00_benchmark_fit.py` (about two minutes on 2 cores).
"""

import json
import platform
import resource
import statistics
import subprocess
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
from _results import publish  # noqa: E402

SIZE, REPEATS, SCIPY_REPEATS = 256, 7, 5
TARGET = 1e-8  # float64 rows must reach this largest relative parameter error


def _problem(pf, np):
    import data_synth as ds

    synth = ds.make_scene("sphere", size=SIZE, num_lights=3, seed=1)
    scene = synth.phongfit_scene()
    truth = pf.PhongParams([0.2, 0.15, 0.1], [0.6, 0.35, 0.2], [0.4, 0.4, 0.45], 35.0,
                           [0.3] * 3, [[0.7] * 3, [0.4, 0.5, 0.6], [0.5, 0.45, 0.4]])
    image = np.asarray(pf.render(truth, scene))
    known = {"Ia": [0.3] * 3, "IL": [[0.7] * 3, None, None]}
    return scene, truth, image, known


def _times(f, repeats):
    times, out = [], None
    for _ in range(repeats):
        start = time.perf_counter()
        out = f()
        times.append(time.perf_counter() - start)
    return times, out


def _peak_mb(baseline_kb) -> float:
    return max(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - baseline_kb, 0) / 1024


def _max_rel_error(np, vector, truth_vector) -> float:
    return float(np.max(np.abs(np.asarray(vector) / np.asarray(truth_vector) - 1)))


def measure_phongfit(precision: str) -> dict:
    import jax

    jax.config.update("jax_enable_x64", precision == "float64")
    import numpy as np

    import phongfit as pf
    from phongfit._params import to_vector

    scene, truth, image, known = _problem(pf, np)
    renders, _ = _times(lambda: pf.render(truth, scene).block_until_ready(), REPEATS)
    baseline = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss

    def fit():
        return pf.fit(scene, image, known=known, saturation=None, compare=False)

    first, result = _times(fit, 1)
    warm, result = _times(fit, REPEATS)
    return {"config": f"phongfit {precision}", "precision": precision,
            "pixels": int(result.pixels["used"]), "render_s": statistics.median(renders),
            "times": warm, "first_s": first[0], "steps": result.steps,
            "error": _max_rel_error(np, to_vector(result.params), to_vector(truth)),
            "peak_mb": _peak_mb(baseline),
            "start": np.asarray(to_vector(result.start), float).tolist()}


def measure_scipy(jac: str, start: str, phongfit_start) -> dict:
    import jax

    jax.config.update("jax_enable_x64", True)  # the data and geometry as phongfit's float64
    import numpy as np
    from _baselines import NumpyProblem

    import phongfit as pf
    from phongfit._params import to_vector

    scene, truth, image, known = _problem(pf, np)
    problem = NumpyProblem(scene, image, known)
    if start == "generic":
        x0 = problem.generic_guess()
    else:  # phongfit's start, without the known Ia and IL[0]
        v = np.asarray(phongfit_start, float)
        x0 = np.concatenate([v[:10], v[16:]])
    baseline = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    times, solution = _times(lambda: problem.solve(x0, jac=jac), SCIPY_REPEATS)
    t = np.asarray(to_vector(truth), float)
    truth_x = np.concatenate([t[:10], t[16:]])
    return {"config": f"scipy trf {jac} from {start} start", "precision": "float64",
            "pixels": int(problem.y.shape[0]), "times": times, "first_s": times[0],
            "steps": f"{solution.nfev} evaluations",
            "error": _max_rel_error(np, solution.x, truth_x), "peak_mb": _peak_mb(baseline)}


ADAM_RATES = (0.003, 0.01, 0.03, 0.1)
ADAM_STEPS = 5000


def measure_jax(solver: str, start: str, phongfit_start) -> dict:
    """A JAX solver on the dense residual of the same pixels (`_baselines.JaxProblem`), in
    float64: optimistix's or jaxopt's Levenberg-Marquardt, or Adam at the best of
    `ADAM_RATES` by final loss (from phongfit's start only)."""
    import jax

    jax.config.update("jax_enable_x64", True)
    import numpy as np
    from _baselines import JaxProblem, NumpyProblem

    import phongfit as pf
    from phongfit._params import to_vector

    scene, truth, image, known = _problem(pf, np)
    numpy_problem = NumpyProblem(scene, image, known)
    problem = JaxProblem(numpy_problem)
    if start == "generic":
        x0 = numpy_problem.generic_guess()
    else:
        v = np.asarray(phongfit_start, float)
        x0 = np.concatenate([v[:10], v[16:]])
    t = np.asarray(to_vector(truth), float)
    truth_x = np.concatenate([t[:10], t[16:]])
    config = {"optimistix": "optimistix LM, dense residual",
              "jaxopt": "jaxopt LM, dense residual"}.get(solver, "Adam")
    if solver == "optimistix":
        call = lambda: problem.optimistix(x0)  # noqa: E731
        steps = lambda out: f"{int(out[1])} steps"  # noqa: E731
        value = lambda out: out[0]  # noqa: E731
    elif solver == "jaxopt":
        call = problem.jaxopt(x0)
        if call is None:
            return {"config": f"{config} from {start} start", "missing": "jaxopt"}
        steps = lambda out: f"{int(out.state.iter_num)} steps"  # noqa: E731
        value = lambda out: out.params  # noqa: E731
    else:
        # the tuning's first call compiles the loop (every rate shares it): the first result
        baseline = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
        losses, tuning = {}, []
        for rate in ADAM_RATES:
            begin = time.perf_counter()
            x = jax.block_until_ready(problem.adam(x0, rate, ADAM_STEPS))
            tuning.append(time.perf_counter() - begin)
            losses[rate] = float(np.mean(np.asarray(problem.residual(x, problem.arrays))**2))
        rate = min(losses, key=losses.get)
        config = f"Adam (rate {rate:g} of {', '.join(f'{r:g}' for r in ADAM_RATES)})"
        call = lambda: problem.adam(x0, rate, ADAM_STEPS)  # noqa: E731
        steps = lambda out: f"{ADAM_STEPS} steps"  # noqa: E731
        value = lambda out: out  # noqa: E731
    if solver != "adam":
        baseline = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
        first, out = _times(lambda: jax.block_until_ready(call()), 1)
    else:
        first = tuning[:1]
    times, out = _times(lambda: jax.block_until_ready(call()), SCIPY_REPEATS)
    return {"config": f"{config} from {start} start", "precision": "float64",
            "pixels": int(numpy_problem.y.shape[0]), "times": times, "first_s": first[0],
            "steps": steps(out), "error": _max_rel_error(np, value(out), truth_x),
            "peak_mb": _peak_mb(baseline)}


def _run(*args) -> dict:
    out = subprocess.run([sys.executable, __file__, *args], capture_output=True, text=True,
                         check=True).stdout
    return json.loads(out.strip().splitlines()[-1])


def main() -> None:
    rows = [_run("phongfit", "float64"), _run("phongfit", "float32")]
    start = json.dumps(rows[0]["start"])
    for jac in ("2-point", "exact"):
        for origin in ("generic", "phongfit"):
            rows.append(_run("scipy", jac, origin, start))
    for solver in ("optimistix", "jaxopt"):
        for origin in ("generic", "phongfit"):
            rows.append(_run("jax", solver, origin, start))
    rows.append(_run("jax", "adam", "phongfit", start))
    missing = [r["config"] for r in rows if "missing" in r]
    rows = [r for r in rows if "missing" not in r]
    fit64 = statistics.median(rows[0]["times"])
    machine = f"{platform.processor() or platform.machine()}, {platform.system()}, CPU only"
    lines = [f"# Fit benchmark: {SIZE}x{SIZE} sphere, 3 point lights ({machine})", "",
             f"Every masked pixel ({rows[0]['pixels']}) used by every solver; Ia and IL[0] "
             f"known; warm times: median [min, max] of {REPEATS} (phongfit) or "
             f"{SCIPY_REPEATS} (the others); first result: one call in a fresh process, "
             "compilation included; peak memory: the process's, beyond the data. The "
             "baselines run in float64 only; each solver stops by its own criteria, and "
             f"the error column checks what it reached (float64 target {TARGET:g}).", "",
             f"One render: {1e3 * rows[0]['render_s']:.2f} ms (float64), "
             f"{1e3 * rows[1]['render_s']:.2f} ms (float32).", "",
             "| solver | precision | warm (ms) | min-max (ms) | x phongfit float64 | fit / "
             "render | first result (s) | steps | max rel. error | reached | peak MB |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        median = statistics.median(r["times"])
        render = f"{median / r['render_s']:.1f}" if "render_s" in r else "-"
        reached = ("-" if r["precision"] == "float32"
                   else "yes" if r["error"] <= TARGET else "no")
        lines.append(f"| {r['config']} | {r['precision']} | {1e3 * median:.1f} | "
                     f"{1e3 * min(r['times']):.1f}-{1e3 * max(r['times']):.1f} | "
                     f"{median / fit64:.1f} | {render} | {r['first_s']:.2f} | {r['steps']} | "
                     f"{r['error']:.1e} | {reached} | {r['peak_mb']:.0f} |")
    if missing:
        lines += ["", f"Not run (jaxopt does not install or import here): {', '.join(missing)}."]
    publish("benchmark", lines)


if __name__ == "__main__":
    if len(sys.argv) > 1 and sys.argv[1] == "phongfit":
        print(json.dumps(measure_phongfit(sys.argv[2])))
    elif len(sys.argv) > 1 and sys.argv[1] == "jax":
        print(json.dumps(measure_jax(sys.argv[2], sys.argv[3], json.loads(sys.argv[4]))))
    elif len(sys.argv) > 1 and sys.argv[1] == "scipy":
        print(json.dumps(measure_scipy(sys.argv[2], sys.argv[3], json.loads(sys.argv[4]))))
    else:
        main()
