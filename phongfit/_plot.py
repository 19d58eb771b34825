"""The `--plot` figure: observed | fitted | residual for each image, and the loss per step."""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np

from ._imageio import _atomic_write
from ._render import render
from ._srgb import srgb_encode


def fit_figure(dataset, result, losses, path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = len(dataset.images)
    fig, axes = plt.subplots(rows + 1, 3, figsize=(9, 3 * (rows + 1)), squeeze=False)
    mask = np.asarray(dataset.scene.gbuffer.mask)
    for i, entry in enumerate(dataset.images):
        # A textured fit is drawn with its albedo: the global rd is only its mean.
        fitted = np.asarray(render(result.params, dataset.scene, lights=entry.lights,
                                   model=result.model, albedo=getattr(result, "albedo", None)))
        residual = np.where(mask[..., None], entry.pixels - fitted, 0).mean(-1)
        limit = max(np.abs(residual).max(), 1e-12)
        for ax, image, title in ((axes[i, 0], srgb_encode(np.clip(entry.pixels, 0, 1)),
                                  f"observed {entry.file}"),
                                 (axes[i, 1], srgb_encode(np.clip(fitted, 0, 1)), "fitted")):
            ax.imshow(image)
            ax.set_title(title, fontsize=9)
        shown = axes[i, 2].imshow(residual, cmap="coolwarm", vmin=-limit, vmax=limit)
        axes[i, 2].set_title("residual (mean over RGB)", fontsize=9)
        fig.colorbar(shown, ax=axes[i, 2], fraction=0.046)
        for ax in axes[i]:
            ax.set_axis_off()
    loss_ax = axes[rows, 0]
    loss_ax.semilogy(np.maximum(np.asarray(losses, float), 1e-300), marker=".")
    loss_ax.set_xlabel("solver evaluation")
    loss_ax.set_ylabel("sum of squared residuals")
    for ax in axes[rows, 1:]:
        ax.set_axis_off()
    fig.tight_layout()
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=90)
    plt.close(fig)
    _atomic_write(Path(path), lambda tmp: tmp.write_bytes(buffer.getvalue()))
