"""The comparison of a fit with the simpler model's (GGX's and Strauss's with Phong's): a
warning when the simpler model fits the same data much better, which a poor optimum, a known
value or a bound of a range explains more often than the data do."""

from __future__ import annotations

from ..models import get_model

SIMPLER_RATIO = 2.0  # a residual this many times the simpler model's is worth a warning


def simpler_fit(spec, arguments: dict):
    """The fit of `spec.simpler` to what `arguments` (`phongfit.fit`'s: scene, images,
    lights, known, mask, views, saturation, max_steps) give, with the known values that the
    simpler model has; nothing of them is let go."""
    from ._fit import fit

    fields = {*get_model(spec.simpler).fields(), "IL_scale"}
    known = {k: v for k, v in (arguments.pop("known") or {}).items() if k in fields}
    return fit(model=spec.simpler, known=known, compare=False, **arguments)


def is_exact(rmse: float, scale: float) -> bool:
    """(Nearly) exact, so that no model fits better: within 1e-6 of the data's RMS."""
    return not rmse > 1e-6 * scale


def simpler_warning(spec, rmse: float, scale: float, simpler) -> tuple[str, ...]:
    """The warning when the `simpler` fit (None: not made) does much better than this one,
    of residual `rmse` (`scale`: the data's weighted RMS)."""
    if simpler is None or is_exact(rmse, scale) or not rmse > SIMPLER_RATIO * simpler.rmse:
        return ()
    return (f"the residual (rmse {rmse:.3g}) is {rmse / simpler.rmse:.1f}x that of the "
            f"simpler {spec.simpler} model on the same data ({simpler.rmse:.3g}): this fit may "
            "have stopped at a poor optimum, or a known value or a bound of a range (such as "
            f"absolute light intensities with c <= 1) constrains it; compare --model "
            f"{spec.simpler}",)
