# ---
# jupyter:
#   jupytext:
#     formats: py:percent
#   kernelspec:
#     display_name: Python 3
#     language: python
#     name: python3
# ---

# %% [markdown]
# # Recovery study (a small version of experiment 1)
#
# How far from the truth are the estimates at each noise level, compared with the
# Cramer-Rao bound, and do the reported standard errors mean what they say?

# %%
import jax

jax.config.update("jax_enable_x64", True)

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

import data_synth as ds  # noqa: E402
import phongfit as pf  # noqa: E402
from phongfit._params import to_vector  # noqa: E402

scene = ds.make_scene("sphere", size=32, num_lights=2, seed=1).phongfit_scene()
truth = pf.PhongParams([0.2, 0.15, 0.1], [0.6, 0.35, 0.2], [0.4, 0.4, 0.45], 35.0, 0.3,
                       [0.7, [0.4, 0.5, 0.6]])
known = {"Ia": 0.3, "IL": [0.7, None]}
clean = np.asarray(pf.render(truth, scene))
mask = np.asarray(scene.gbuffer.mask)[..., None]
rng = np.random.default_rng(0)

# %%
sigmas = [0.002, 0.005, 0.01, 0.02]
trials = 40
true = np.asarray(to_vector(truth))
free = np.diag(pf.cramer_rao_bound(scene, truth, sigma=1.0, known=known)) > 0
ratios, coverage = [], []
for sigma in sigmas:
    estimates, errors = [], []
    for _ in range(trials):
        result = pf.fit(scene, clean + mask * rng.normal(0, sigma, clean.shape), known=known)
        estimates.append(np.asarray(to_vector(result.params)))
        errors.append(np.sqrt(np.diag(result.covariance)))
    estimates, errors = np.array(estimates)[:, free], np.array(errors)[:, free]
    bound = np.sqrt(np.diag(pf.cramer_rao_bound(scene, truth, sigma=sigma, known=known)))[free]
    rms = np.sqrt(np.mean((estimates - true[free]) ** 2, axis=0))
    ratios.append(rms / bound)
    coverage.append(np.mean(np.abs(estimates - true[free]) <= 1.96 * errors))
    print(f"sigma {sigma}: RMS error / CRLB {np.median(rms / bound):.2f}, "
          f"95% coverage {100 * coverage[-1]:.0f}%")

# %%
fig, ax = plt.subplots(figsize=(6, 3.5))
ax.boxplot(np.array(ratios).T)
ax.set_xticks(range(1, len(sigmas) + 1), [str(s) for s in sigmas])
ax.axhline(1, color="k", ls=":")
ax.set_xlabel("noise sigma")
ax.set_ylabel("RMS error / Cramer-Rao bound")

# %% [markdown]
# With 40 trials per level the ratio scatters by about ±20% around 1, and coverage sits
# near 95%.

# %%
assert 0.7 < np.median(np.array(ratios)) < 1.3
assert 0.88 < np.mean(coverage) < 0.99
