"""Experiment 1: recovery against noise, beside the Cramer-Rao bound; calibration of the errors.

A 48x48 sphere, 3 point lights, Ia and IL[0] known. For Gaussian noise sigma from 0 to 0.05
(and for 16- and 8-bit sRGB quantisation with a little read noise), 200 noisy fits each:

- the RMS error of every parameter, against the Cramer-Rao bound sqrt(diag(sigma^2 (J^T J)^-1))
  (error / CRLB = 1 means the estimator is efficient);
- coverage: how often the reported 95% interval (estimate +- 1.96 stderr) holds the truth
  (calibrated error bars: 93-97%).

Writes experiments/results/01_recovery_vs_noise.md and .png.
Run: `python experiments/01_recovery_vs_noise.py [--trials 200]` (about two minutes).
"""

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
import jax
from _results import publish, pyplot  # noqa: E402

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402

import data_synth as ds  # noqa: E402
import phongfit as pf  # noqa: E402
from phongfit._params import to_vector  # noqa: E402

SIGMAS = (0.0, 0.001, 0.005, 0.01, 0.02, 0.05)


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--trials", type=int, default=200)
    trials = parser.parse_args().trials
    scene = ds.make_scene("sphere", size=48, num_lights=3, seed=1).phongfit_scene()
    truth = pf.PhongParams([0.2, 0.15, 0.1], [0.6, 0.35, 0.2], [0.4, 0.4, 0.45], 35.0,
                           [0.3] * 3, [[0.7] * 3, [0.4, 0.5, 0.6], [0.5, 0.45, 0.4]])
    known = {"Ia": [0.3] * 3, "IL": [[0.7] * 3, None, None]}
    names = np.array(pf.param_names(3))
    true = np.asarray(to_vector(truth))
    clean = np.asarray(pf.render(truth, scene))
    mask = np.asarray(scene.gbuffer.mask)[..., None]
    rng = np.random.default_rng(0)
    free = np.diag(pf.cramer_rao_bound(scene, truth, sigma=1.0, known=known)) > 0
    rows, curves = [], {}
    settings = [(s, None) for s in SIGMAS] + [(0.002, 16), (0.002, 8)]
    for sigma, bits in settings:
        count = 1 if sigma == 0 else trials
        estimates, errors = [], []
        for _ in range(count):
            noisy = clean + mask * rng.normal(0, sigma, clean.shape)
            if bits:
                noisy = ds.Sensor(bits=bits, encoding="srgb").apply(noisy, rng)
            result = pf.fit(scene, noisy, known=known, saturation=None)
            estimates.append(np.asarray(to_vector(result.params)))
            errors.append(np.sqrt(np.diag(result.covariance)))
        estimates, errors = np.array(estimates), np.array(errors)
        rms = np.sqrt(np.mean((estimates - true) ** 2, axis=0))[free]
        label = f"{sigma:g}" if bits is None else f"{bits}-bit sRGB + {sigma:g}"
        if sigma == 0:
            rows.append((label, float(np.max(rms / true[free])), "-", "-", "-"))
            continue
        # For quantised data the bound uses the read noise alone, so error / CRLB shows what
        # quantisation adds on top of it.
        crlb = np.sqrt(np.diag(pf.cramer_rao_bound(scene, truth, sigma=sigma,
                                                   known=known)))[free]
        inside = np.abs(estimates - true)[:, free] <= 1.96 * errors[:, free]
        ratio = rms / crlb
        rows.append((label, float(np.max(rms / true[free])), f"{ratio.min():.2f}-"
                     f"{ratio.max():.2f}", f"{100 * inside.mean():.1f}%",
                     f"{100 * inside.mean(0).min():.1f}-{100 * inside.mean(0).max():.1f}%"))
        if bits is None:
            curves[sigma] = (rms / true[free], crlb / true[free])
    lines = ["# Experiment 1: recovery vs noise (48x48 sphere, 3 point lights, Ia and IL[0] "
             f"known; {trials} trials per noise level; 2-core x86_64 CPU)", "",
             "| noise | max relative RMS error | RMS error / CRLB (range over parameters) | "
             "95% interval coverage (all) | coverage range over parameters |",
             "|---|---|---|---|---|"]
    lines += [f"| {a} | {b:.2e} | {c} | {d} | {e} |" for a, b, c, d, e in rows]
    publish("01_recovery_vs_noise", lines, lambda path: _figure(curves, names[free], path))


def _figure(curves, names, path) -> None:
    plt = pyplot()

    sigmas = sorted(curves)
    fig, ax = plt.subplots(figsize=(7, 4.5))
    for i, name in enumerate(names):
        if name not in ("ra.r", "rd.g", "rs.b", "h", "IL[1].r"):
            continue
        line, = ax.loglog(sigmas, [curves[s][0][i] for s in sigmas], "o", label=name)
        ax.loglog(sigmas, [curves[s][1][i] for s in sigmas], "-", color=line.get_color())
    ax.set_xlabel("noise sigma")
    ax.set_ylabel("relative RMS error (dots) and Cramer-Rao bound (lines)")
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=100)


if __name__ == "__main__":
    main()
