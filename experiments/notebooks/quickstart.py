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
# # phongfit quickstart
#
# Make a scene, render it, fit it, and look at the residuals and the error bars.
# (Open with Jupyter through jupytext, or run as a plain script.)

# %%
import jax

jax.config.update("jax_enable_x64", True)  # float64: recovery to the last digits

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

import data_synth as ds  # noqa: E402
import phongfit as pf  # noqa: E402

# %% [markdown]
# A sphere seen by a pinhole camera, lit by three point lights; the first light is placed so
# that a highlight is in view.

# %%
synth = ds.make_scene("sphere", size=96, num_lights=3, seed=0)
scene = synth.phongfit_scene()
truth = pf.PhongParams(ra=[0.2, 0.05, 0.05], rd=[0.7, 0.12, 0.1], rs=0.5, h=60.0, Ia=0.3,
                       IL=[0.8, [0.5, 0.6, 0.7], 0.4])
clean = np.asarray(pf.render(truth, scene))
image = clean + np.asarray(scene.gbuffer.mask)[..., None] * np.random.default_rng(0).normal(
    0, 0.01, clean.shape)

# %% [markdown]
# Fit everything but the ambient intensity and the first light's intensity (without them,
# only products such as Ia*ra are determined; the report would say so and apply a gauge).

# %%
result = pf.fit(scene, image, known={"Ia": 0.3, "IL": [0.8, None, None]})
print("converged:", result.converged, "in", result.steps, "steps; rmse", round(result.rmse, 5))
for name, value, err in zip(pf.param_names(3), pf._params.to_vector(result.params),
                            np.sqrt(np.diag(result.covariance))):
    print(f"{name:8s} {float(value):9.4f} ± {err:.4f}")

# %%
fitted = np.asarray(pf.render(result.params, scene))
fig, axes = plt.subplots(1, 3, figsize=(10, 3.4))
axes[0].imshow(pf.srgb_encode(np.clip(image, 0, 1)))
axes[0].set_title("observed")
axes[1].imshow(pf.srgb_encode(np.clip(fitted, 0, 1)))
axes[1].set_title("fitted")
shown = axes[2].imshow((image - fitted).mean(-1), cmap="coolwarm", vmin=-0.03, vmax=0.03)
axes[2].set_title("residual")
fig.colorbar(shown, ax=axes[2])
for ax in axes:
    ax.set_axis_off()

# %% [markdown]
# The residual is noise, and the fitted values sit within their error bars of the truth:

# %%
errors = np.abs(np.asarray(pf._params.to_vector(result.params))
                - np.asarray(pf._params.to_vector(truth)))
stderr = np.sqrt(np.diag(result.covariance))
fitted_entries = stderr > 0
print("largest |error| / stderr:", float(np.max(errors[fitted_entries]
                                                / stderr[fitted_entries])))
assert np.all(errors[fitted_entries] <= 4 * stderr[fitted_entries])
