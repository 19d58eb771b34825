"""Experiment 2: how often each method finds the global optimum.

Over random noise-free problems from `data_synth.random_problem` (1-8 lights, h in 1-200,
coefficients in [0.05, 1], intensities in [0.1, 2], sphere / plane+sphere / cylinder, point or
directional lights, a visible highlight; Ia and IL[0] known), the share that reaches the
global optimum (noise-free, so RMS residual <= 1e-6), and the share that gets to 1e-3, for:

- phongfit from its default (data-driven) start;
- `scipy.optimize.least_squares` (trf, 2-point Jacobian) from a generic guess
  (coefficients 0.5, h = 10, unknown intensities 1);
- Adam on phongfit's renderer from the same generic guess, learning rate tuned on the
  first 20 problems, 3000 steps.

Writes experiments/results/02_finding_the_optimum.md and .png.
Run: `python experiments/02_finding_the_optimum.py [--problems 500]` (about ten minutes).
"""

import argparse
import sys
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)
sys.path.insert(0, str(Path(__file__).parent))
import numpy as np  # noqa: E402
from _baselines import NumpyProblem, adam_fit  # noqa: E402
from _results import publish, pyplot  # noqa: E402

import data_synth as ds  # noqa: E402
import phongfit as pf  # noqa: E402

OPTIMUM, CLOSE = 1e-6, 1e-3
RATES = (0.01, 0.03, 0.1, 0.3)


def rms(problem_residual) -> float:
    return float(np.sqrt(np.mean(problem_residual**2)))


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--problems", type=int, default=500)
    count = parser.parse_args().problems
    problems = [ds.random_problem(seed) for seed in range(count)]
    tuning = {rate: np.median([adam_fit(p.scene, p.images[0], p.known, learning_rate=rate)[1]
                               for p in problems[:20]]) for rate in RATES}
    rate = min(tuning, key=tuning.get)
    results = {"phongfit": [], "scipy trf 2-point": [], f"Adam (lr {rate})": []}
    times = {name: 0.0 for name in results}
    for p in problems:
        start = time.perf_counter()
        fit = pf.fit(p.scene, p.images, known=p.known, saturation=None)
        times["phongfit"] += time.perf_counter() - start
        results["phongfit"].append(fit.rmse)
        numpy_problem = NumpyProblem(p.scene, p.images[0], p.known)
        start = time.perf_counter()
        solution = numpy_problem.solve()
        times["scipy trf 2-point"] += time.perf_counter() - start
        results["scipy trf 2-point"].append(rms(solution.fun))
        start = time.perf_counter()
        curve, final = adam_fit(p.scene, p.images[0], p.known, learning_rate=rate)
        times[f"Adam (lr {rate})"] += time.perf_counter() - start
        results[f"Adam (lr {rate})"].append(final)
    lines = [f"# Experiment 2: finding the global optimum ({count} random noise-free problems, "
             "2-core x86_64 CPU)", "",
             f"Adam's learning rate was tuned over {list(RATES)} on the first 20 problems "
             f"(median final RMS: {', '.join(f'{r}: {v:.1e}' for r, v in tuning.items())}).",
             "", "| method | reaches the optimum (RMS <= 1e-6) | RMS <= 1e-3 | median RMS | "
             "total time (s) |", "|---|---|---|---|---|"]
    for name, values in results.items():
        values = np.asarray(values)
        lines.append(f"| {name} | {100 * np.mean(values <= OPTIMUM):.1f}% | "
                     f"{100 * np.mean(values <= CLOSE):.1f}% | {np.median(values):.1e} | "
                     f"{times[name]:.1f} |")
    publish("02_finding_the_optimum", lines, lambda path: _figure(results, path))


def _figure(results, path) -> None:
    plt = pyplot()

    fig, ax = plt.subplots(figsize=(7, 4))
    bins = np.logspace(-17, 0, 35)
    for name, values in results.items():
        ax.hist(np.clip(values, 1e-17, 1), bins=bins, histtype="step", label=name, lw=1.5)
    ax.axvline(OPTIMUM, color="k", ls=":", lw=1)
    ax.set_xscale("log")
    ax.set_xlabel("final RMS residual (noise-free problems: the optimum is 0)")
    ax.set_ylabel("problems")
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=100)


if __name__ == "__main__":
    main()
