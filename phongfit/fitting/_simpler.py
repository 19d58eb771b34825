"""The comparison of a fit with the simpler model's (GGX's and Strauss's with Phong's): a
warning when the simpler model fits the same data much better, which a poor optimum, a known
value or a bound of a range explains more often than the data do.

The simpler fit reads its own copy of the masked pixels, taken before the fit (which may let
go of the images and G-buffer: `fit(..., donate=True)`): their values and geometry as one
column (`column_scene`; a multi-view fit's, one column per view), so that it holds neither
the full frames nor the larger model's data. Beyond `SIMPLER_VALUES` pixel-images it reads
an even sample of the masked pixels, and the fit's residual is measured on the same sample:
the comparison is a diagnostic against a factor of `SIMPLER_RATIO`, which a million values
tell as well as the whole frame, at a fraction of the fit's time and memory (at 4096², a
second fit of 13 M pixels).
"""

from __future__ import annotations

import dataclasses

import equinox as eqx
import jax.numpy as jnp
import numpy as np

from ..models import get_model
from ._observe import column_scene
from ._views import checked_views, fit_data, view_images, view_pixels

SIMPLER_RATIO = 2.0  # a residual this many times the simpler model's is worth a warning
SIMPLER_VALUES = 1 << 20  # the pixel-images the comparison reads at most


@dataclasses.dataclass(frozen=True)
class Comparison:
    """What the simpler fit reads: `arguments` for `phongfit.fit` (a column scene, its
    images, lights, known values, mask, saturation and step limit), and how many of the
    masked `pixels` it has (`rows`: fewer where it is an even sample)."""

    arguments: dict
    rows: int
    pixels: int

    @property
    def sampled(self) -> bool:
        return self.rows < self.pixels


def comparison_inputs(scene, images, usable, arguments: dict) -> Comparison:
    """The simpler fit's own copy of `images` and of the `scene`'s geometry at its masked
    pixels, or at an even sample of them where there are more than `SIMPLER_VALUES`
    pixel-images (counting each image's own view's pixels); `usable`: `fit`'s mask
    (`usable_mask`). A multi-view fit's (`arguments["views"]`, per image its view) is a
    multi-view column scene: per view the column of its pixels."""
    views = arguments["views"]
    mask = np.asarray(scene.gbuffer.mask)
    if views is None:
        index = [np.flatnonzero(mask.reshape(-1))]
        own = [index[0].size] * len(images)
    else:  # per view its own flat pixels
        views = checked_views(views, len(images), scene)
        index = [np.flatnonzero(scene.crop(mask, v).reshape(-1))
                 for v in range(scene.num_views)]
        own = [index[v].size for v in views]
    stride = max(1, -(-sum(own) // SIMPLER_VALUES))
    chosen = [rows[::stride] for rows in index]
    if views is None:
        take, layout = chosen[0], ()
        columns = [np.asarray(image).reshape(-1, 3)[take][:, None] for image in images]
    else:
        # A view none of whose pixels is masked keeps one, masked out (`empty`).
        kept = [rows if rows.size else np.zeros(1, rows.dtype) for rows in chosen]
        take = np.concatenate([view_pixels(scene, v, rows) for v, rows in enumerate(kept)])
        starts = np.cumsum([0] + [rows.size for rows in kept])
        layout = tuple((int(a), int(b - a), 1) for a, b in zip(starts, starts[1:]))
        empty = np.concatenate([np.full(k.size, not c.size) for k, c in zip(kept, chosen)])
        columns = [view_images([image], scene, [view])[0].reshape(-1, 3)[kept[view]][:, None]
                   for image, view in zip(images, views)]
    column = column_scene(scene, jnp.asarray(take, jnp.int32), views=layout)
    if views is not None and empty.any():
        column = eqx.tree_at(lambda s: s.gbuffer.mask, column, jnp.asarray(~empty[:, None]))
    if usable is not None:
        usable = usable.reshape(*usable.shape[:-2], -1)[..., take, None]
    return Comparison({**arguments, "scene": column, "images": columns, "mask": usable},
                      sum(rows.size for rows in chosen), sum(rows.size for rows in index))


def simpler_fit(spec, arguments: dict):
    """The fit of `spec.simpler` to what `arguments` (`phongfit.fit`'s: scene, images,
    lights, known, mask, views, saturation, max_steps) give, with the known values that the
    simpler model has; nothing of them is let go."""
    from ._fit import fit

    fields = {*get_model(spec.simpler).fields(), "IL_scale"}
    known = {k: v for k, v in (arguments.pop("known") or {}).items() if k in fields}
    return fit(model=spec.simpler, known=known, compare=False, **arguments)


def sample_rmse(spec, phi, comparison: Comparison, lights_on, values, free, ties) -> float:
    """The RMS residual of `spec`'s physical vector `phi` on the comparison's pixels, with
    the fit's lights, known values, free parameters and ties (`model_data`'s)."""
    arguments = comparison.arguments
    data, _, _, used = fit_data(spec, arguments["scene"], list(arguments["images"]),
                                lights_on, values, free, arguments["mask"],
                                arguments["saturation"], ties, arguments["views"])
    ssr = _ssr(spec, jnp.asarray(phi, data.observed.dtype), data)
    return float(np.sqrt(float(ssr) / max(used, 1)))


@eqx.filter_jit
def _ssr(model, phi, data):
    from ._fit import _residuals

    return jnp.sum(data.weight * _residuals(model, phi, data) ** 2)


EXACT = 1e-6  # of the data's RMS: the residual of a fit that no other can beat


def is_exact(rmse: float, scale: float) -> bool:
    """(Nearly) exact, so that no model fits better: within `EXACT` of the data's RMS."""
    return not rmse > EXACT * scale


def simpler_warning(spec, rmse: float, scale: float, simpler,
                    comparison: Comparison | None = None) -> tuple[str, ...]:
    """The warning when the `simpler` fit (None: not made) does much better than this one,
    of residual `rmse` on the same pixels (`scale`: the data's weighted RMS; `comparison`:
    where the simpler fit read a sample, which the sentence names)."""
    if simpler is None or is_exact(rmse, scale) or not rmse > SIMPLER_RATIO * simpler.rmse:
        return ()
    pixels = ("" if comparison is None or not comparison.sampled else
              f" (an even sample of {comparison.rows} of its {comparison.pixels} pixels)")
    return (f"the residual (rmse {rmse:.3g}) is {rmse / simpler.rmse:.1f}x that of the "
            f"simpler {spec.simpler} model on the same data{pixels} ({simpler.rmse:.3g}): "
            "this fit may have stopped at a poor optimum, or a known value or a bound of a "
            "range (such as absolute light intensities with c <= 1) constrains it; compare "
            f"--model {spec.simpler}",)
