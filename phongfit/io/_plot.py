"""The `--plot` figure: observed | fitted | residual for each image, and the loss per step."""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np

from .._render import render
from .._srgb import srgb_encode
from ._imageio import _atomic_write


def fit_figure(dataset, result, losses, path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = len(dataset.images)
    fig, axes = plt.subplots(rows + 1, 3, figsize=(9, 3 * (rows + 1)), squeeze=False)
    scene = dataset.scene
    # Pixels the fit left out (saturated, non-finite) are drawn in gold.
    colours = plt.get_cmap("coolwarm").with_extremes(bad="gold")
    for i, entry in enumerate(dataset.images):
        # A textured fit is drawn with its albedo: the global rd is only its mean. Each
        # image is drawn at its own view.
        fitted = np.asarray(render(result.params, scene.single_view(entry.view),
                                   lights=entry.lights, model=result.model,
                                   albedo=getattr(result, "albedo", None)))
        pixels = scene.crop(entry.pixels, entry.view)
        mask = scene.crop(np.asarray(scene.gbuffer.mask), entry.view)
        level = np.inf if entry.saturation is None else entry.saturation
        used = mask & np.all(np.isfinite(pixels) & (pixels < level), axis=-1)
        residual = np.where(mask[..., None], pixels - fitted, 0).mean(-1)
        limit = max(np.abs(residual[used]).max(initial=0), 1e-12)
        residual = np.ma.masked_where(mask & ~used, residual)
        for ax, image, title in ((axes[i, 0], srgb_encode(np.clip(pixels, 0, 1)),
                                  f"observed {entry.file}"),
                                 (axes[i, 1], srgb_encode(np.clip(fitted, 0, 1)), "fitted")):
            ax.imshow(image)
            ax.set_title(title, fontsize=9)
        shown = axes[i, 2].imshow(residual, cmap=colours, vmin=-limit, vmax=limit)
        left = int((mask & ~used).sum())
        axes[i, 2].set_title("residual (mean over RGB)" + (f"; {left} left out, gold"
                                                           if left else ""), fontsize=9)
        fig.colorbar(shown, ax=axes[i, 2], fraction=0.046)
        for ax in axes[i]:
            ax.set_axis_off()
    loss_ax = axes[rows, 0]
    # The quantity the result reports as rmse: sqrt(sum of squared residuals / values used).
    values = max(result.pixels.get("values_used", 1), 1)
    loss_ax.semilogy(np.sqrt(np.maximum(np.asarray(losses, float), 1e-300) / values),
                     marker=".")
    loss_ax.axhline(result.rmse, color="grey", lw=0.5)
    loss_ax.set_xlabel("solver evaluation")
    loss_ax.set_ylabel("rmse")
    for ax in axes[rows, 1:]:
        ax.set_axis_off()
    fig.tight_layout()
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=90)
    plt.close(fig)
    _atomic_write(Path(path), lambda tmp: tmp.write_bytes(buffer.getvalue()))


def plan_figure(plan, candidates, path) -> None:
    """Candidates on the hemisphere (x and y of their direction), coloured by the criterion
    each gives alone (lower: more informative); the picks circled and numbered in order."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    directions = np.array([np.asarray(_first(c).direction if hasattr(_first(c), "direction")
                                      else _first(c).position, float) for c in candidates])
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    fig, ax = plt.subplots(figsize=(5, 4.4))
    shown = ax.scatter(directions[:, 0], directions[:, 1], c=np.log10(plan.alone),
                       cmap="viridis_r", s=30)
    fig.colorbar(shown, ax=ax, label=f"log10 criterion {plan.criterion}, this light alone")
    for order, c in enumerate(plan.chosen, 1):
        ax.scatter(*directions[c, :2], s=160, facecolors="none", edgecolors="red")
        ax.annotate(str(order), directions[c, :2], textcoords="offset points", xytext=(6, 6),
                    color="red")
    ax.add_patch(plt.Circle((0, 0), 1, fill=False, color="grey", lw=0.5))
    ax.set_aspect("equal")
    ax.set_xlabel("x")
    ax.set_ylabel("y")
    ax.set_title(f"{len(plan.chosen)} picks for {', '.join(plan.target)}", fontsize=9)
    fig.tight_layout()
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=90)
    plt.close(fig)
    _atomic_write(Path(path), lambda tmp: tmp.write_bytes(buffer.getvalue()))


def _first(candidate):
    return candidate[0] if isinstance(candidate, tuple | list) else candidate
