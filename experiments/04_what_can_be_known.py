"""Experiment 4: what the data determines, and how the h-rs trade-off grows as the highlight
covers fewer pixels.

Part 1, a table: for a 48x48 sphere with 3 point lights, which parameters the fit determines
under different sets of known values (the identifiability report: gauges applied, parameters
left undetermined), with and without gauges.

Part 2: with Ia and IL[0] known and noise sigma = 0.01, the usable pixels are restricted to
those farthest from the highlight, keeping a fraction f of the highlight pixels (R.V > 0.9 for
some light). For each f: the reported h-rs correlation and the relative standard errors of h
and rs, averaged over rs's channels.

Writes experiments/results/04_what_can_be_known.md and .png.
Run: `python experiments/04_what_can_be_known.py` (under a minute).
"""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
import jax
from _results import publish, pyplot  # noqa: E402

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402

import data_synth as ds  # noqa: E402
import phongfit as pf  # noqa: E402

KNOWN_SETS = {
    "nothing": {},
    "Ia": {"Ia": [0.3] * 3},
    "IL[0]": {"IL": [[0.7] * 3, None, None]},
    "Ia, IL[0]": {"Ia": [0.3] * 3, "IL": [[0.7] * 3, None, None]},
    "ra, rd": {"ra": [0.2, 0.15, 0.1], "rd": [0.6, 0.35, 0.2]},
    "Ia, all IL": {"Ia": [0.3] * 3, "IL": [[0.7] * 3, [0.4, 0.5, 0.6], [0.5, 0.45, 0.4]]},
}
FRACTIONS = (1.0, 0.5, 0.25, 0.1, 0.05, 0.02)


def main() -> None:
    scene = ds.make_scene("sphere", size=48, num_lights=3, seed=1).phongfit_scene()
    truth = pf.PhongParams([0.2, 0.15, 0.1], [0.6, 0.35, 0.2], [0.4, 0.4, 0.45], 35.0,
                           [0.3] * 3, [[0.7] * 3, [0.4, 0.5, 0.6], [0.5, 0.45, 0.4]])
    image = np.asarray(pf.render(truth, scene))
    lines = ["# Experiment 4: what can be known (48x48 sphere, 3 point lights)", "",
             "| known | gauges applied (default) | undetermined with `gauge=False` |",
             "|---|---|---|"]
    for label, known in KNOWN_SETS.items():
        gauged = pf.fit(scene, image, known=known)
        strict = pf.fit(scene, image, known=known, gauge=False)
        gauges = "; ".join(g.split(":")[0] for g in gauged.identifiability.gauges) or "none"
        lines.append(f"| {label} | {gauges} | "
                     f"{', '.join(strict.identifiability.undetermined) or 'none'} |")
    lines += ["", "## h and rs as the highlight shrinks (Ia, IL[0] known, sigma = 0.01)", "",
              "| highlight pixels kept | count | corr(h, rs) | stderr(h)/h | stderr(rs)/rs |",
              "|---|---|---|---|---|"]
    rows = _shrinking_highlight(scene, truth, image)
    for f, count, corr, err_h, err_rs in rows:
        lines.append(f"| {100 * f:g}% | {count} | {corr:.3f} | {err_h:.2e} | {err_rs:.2e} |")
    publish("04_what_can_be_known", lines, lambda path: _figure(rows, path))


def _shrinking_highlight(scene, truth, image):
    known = {"Ia": [0.3] * 3, "IL": [[0.7] * 3, None, None]}
    geometry = pf.shading_geometry(scene)
    valid = np.asarray(geometry.valid)
    index = np.asarray(geometry.index)[valid]
    cosine = np.max(np.where(np.asarray(geometry.spec_weight) > 0,
                             np.exp(np.asarray(geometry.log_base)), 0), axis=1)[valid]
    highlight = np.flatnonzero(cosine > 0.9)
    order = highlight[np.argsort(-cosine[highlight])]
    mask = np.asarray(scene.gbuffer.mask)[..., None]
    noisy = image + mask * np.random.default_rng(0).normal(0, 0.01, image.shape)
    names = list(pf.param_names(3))
    h, rs = names.index("h"), [names.index(f"rs.{c}") for c in "rgb"]
    rows = []
    for fraction in FRACTIONS:
        keep = order[: max(1, int(round(fraction * order.size)))]
        usable = np.ones(scene.gbuffer.shape[0] * scene.gbuffer.shape[1], bool)
        usable[index[highlight]] = False
        usable[index[keep]] = True
        result = pf.fit(scene, noisy, known=known, mask=usable.reshape(scene.gbuffer.shape))
        cov = result.covariance
        corr = np.mean([cov[h, i] / np.sqrt(cov[h, h] * cov[i, i]) for i in rs])
        value = np.asarray(pf._params.to_vector(result.params))
        rows.append((fraction, keep.size, corr, np.sqrt(cov[h, h]) / value[h],
                     np.mean([np.sqrt(cov[i, i]) / value[i] for i in rs])))
    return rows


def _figure(rows, path) -> None:
    plt = pyplot()

    counts = [r[1] for r in rows]
    fig, (left, right) = plt.subplots(1, 2, figsize=(9, 3.6))
    left.semilogx(counts, [r[2] for r in rows], "o-")
    left.set_xlabel("highlight pixels used")
    left.set_ylabel("corr(h, rs)")
    right.loglog(counts, [r[3] for r in rows], "o-", label="h")
    right.loglog(counts, [r[4] for r in rows], "s-", label="rs")
    right.set_xlabel("highlight pixels used")
    right.set_ylabel("relative standard error")
    right.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=100)


if __name__ == "__main__":
    main()
