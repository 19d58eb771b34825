"""Experiment 7: Phong cannot make a metal; Strauss can, and model choice notices.

A 64x64 sphere with 3 point lights rendered with the Strauss model, for a coloured metal
(metalness 0.95) and a plastic (metalness 0.05) of the same colour, plus noise sigma = 1e-4
or 1e-3;
Ia and IL[0] known. Each is fitted with Phong and with Strauss, and `select_model` (BIC, one
image) chooses. The table gives RMS residuals and the choice; the figure shows the residual
images (Phong's is structured around the coloured highlight).

A second table times the Strauss `fit` (second call, after compilation) against the Phong `fit` of
the same noise-free metal image at 64^2, 128^2 and 256^2.

Writes experiments/results/07_strauss_vs_phong.md and .png.
Run: `python experiments/07_strauss_vs_phong.py` (about a minute).
"""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
import jax
from _results import median_time, publish, pyplot  # noqa: E402

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402

import data_synth as ds  # noqa: E402
import phongfit as pf  # noqa: E402

KNOWN = {"Ia": 0.2, "IL": [1.0, None, None]}
SIGMAS = (1e-4, 1e-3)


def main() -> None:
    scene = ds.make_scene("sphere", size=64, num_lights=3, seed=1).phongfit_scene()
    mask = np.asarray(scene.gbuffer.mask)
    rng = np.random.default_rng(0)
    rows, residuals = [], {}
    cases = [(label, metalness, sigma) for sigma in SIGMAS
             for label, metalness in (("metal", 0.95), ("plastic", 0.05))]
    for label, metalness, sigma in cases:
        truth = pf.StraussParams([0.9, 0.6, 0.2], 0.8, metalness, 0.0, 0.2, [1.0, 0.6, 0.5])
        clean = np.asarray(pf.render(truth, scene))
        image = clean + mask[..., None] * rng.normal(0, sigma, clean.shape)
        phong = pf.fit(scene, image, known=KNOWN)
        strauss = pf.fit(scene, image, model="strauss", known=KNOWN)
        choice = pf.select_model(scene, image, known=KNOWN, candidates=("phong", "strauss"))
        rows.append((label, metalness, sigma, phong.rmse, strauss.rmse,
                     phong.rmse / strauss.rmse, choice.best.model, float(strauss.params.m)))
        if sigma != SIGMAS[0]:
            continue
        residuals[label] = {
            "Phong": (image - np.asarray(pf.render(phong.params, scene))).mean(-1) * mask,
            "Strauss": (image - np.asarray(pf.render(strauss.params, scene))).mean(-1)
            * mask}
    lines = ["# Experiment 7: Strauss vs Phong (64x64 sphere, 3 point lights; figure at "
             f"noise {SIGMAS[0]})", "",
             "| surface | true metalness | noise | Phong RMS | Strauss RMS | Phong / Strauss | "
             "chosen (BIC) | fitted metalness |", "|---|---|---|---|---|---|---|---|"]
    lines += [f"| {a} | {b} | {n:g} | {c:.2e} | {d:.2e} | {e:.1f} | {f} | {g:.3f} |"
              for a, b, n, c, d, e, f, g in rows]
    lines += ["", "| size | Strauss fit (s) | Phong fit (s) | Strauss / Phong | Strauss steps "
              "on every pixel (after the starts on a subsample) |",
              "|---|---|---|---|---|"]
    for size in (64, 128, 256):
        timed = ds.make_scene("sphere", size=size, num_lights=3, seed=1).phongfit_scene()
        truth = pf.StraussParams([0.9, 0.6, 0.2], 0.8, 0.95, 0.0, 0.2, [1.0, 0.6, 0.5])
        image = np.asarray(pf.render(truth, timed))
        result = pf.fit(timed, image, model="strauss", known=KNOWN)
        strauss = median_time(lambda: pf.fit(timed, image, model="strauss", known=KNOWN), 7)
        pf.fit(timed, image, known=KNOWN)  # compile first
        phong = median_time(lambda: pf.fit(timed, image, known=KNOWN), 7)
        lines.append(f"| {size}^2 | {strauss:.2f} | {phong:.3f} | {strauss / phong:.0f} | "
                     f"{result.steps} |")
    publish("07_strauss_vs_phong", lines, lambda path: _figure(residuals, path))


def _figure(residuals, path) -> None:
    plt = pyplot()

    fig, axes = plt.subplots(2, 2, figsize=(7, 6.5))
    limit = max(np.abs(r).max() for pair in residuals.values() for r in pair.values())
    for row, (label, pair) in enumerate(residuals.items()):
        for col, (model, residual) in enumerate(pair.items()):
            shown = axes[row, col].imshow(residual, cmap="coolwarm", vmin=-limit, vmax=limit)
            axes[row, col].set_title(f"{label}: {model} residual", fontsize=9)
            axes[row, col].set_axis_off()
    fig.colorbar(shown, ax=axes, fraction=0.03)
    fig.savefig(path, dpi=100)


if __name__ == "__main__":
    main()
