"""What the data can tell: null directions of the Jacobian at the solution, and gauges.

The singular values of J D (D: each parameter's scale) say which combinations of parameters
the images do not constrain. Some are structural, and the model names them with a gauge
(`AbstractReflectanceModel.gauge_candidates`), for example:

- `Ia * ra`: only the product of ambient intensity and coefficient shows, per channel.
  Gauge: Ia = 1 (ra then reports Ia * ra).
- Phong's `IL * (rd, rs)`: with no light intensity known, scaling every IL by beta per
  channel and rd, rs by 1 / beta changes nothing. Gauge: IL of the first light that is on = 1
  (rd, rs and the other IL then report values relative to it).

Any other null direction (a highlight that no pixel sees leaves rs and h free; a light that
is on in no image leaves its IL free) has no gauge: its parameters are reported undetermined,
with what to make known.
"""

from __future__ import annotations

import dataclasses

import numpy as np

_SCALE_FLOOR = 1e-3
_COMPONENT = 0.01  # a weight of 1e-4 in a null direction: the cut `covariance` uses
# A direction of the computed null space that the gauges leave: its part outside the gauges'
# span has length ~1; a direction inside that span leaves only rounding (about eps / gap, up to
# 1e-2 in float32 with many pixels), so half way between the two tells them apart.
_OUTSIDE_GAUGES = 0.5


_EXACT_TOLERANCE = 1e-7


def null_tolerance(dtype) -> float:
    """Singular values below this fraction of the largest count as zero, by precision."""
    return _EXACT_TOLERANCE if np.dtype(dtype) == np.float64 else 1e-3


@dataclasses.dataclass(frozen=True)
class Identifiability:
    """The identifiability report of a fit.

    - `singular_values`: of the scaled Jacobian at the solution, largest first.
    - `gauges`: the gauges applied, each a sentence saying what was fixed and why.
    - `undetermined`: names of parameters the data does not determine (not gauged).
    - `messages`: what to make known, or what data to add, for each undetermined group.
    """

    singular_values: tuple[float, ...]
    gauges: tuple[str, ...]
    undetermined: tuple[str, ...]
    messages: tuple[str, ...]

    @property
    def determined(self) -> bool:
        return not self.undetermined

    def to_dict(self) -> dict:
        return {"determined": self.determined, "gauges": list(self.gauges),
                "undetermined": list(self.undetermined), "messages": list(self.messages),
                "singular_values": list(self.singular_values)}


def _null_space(jtj: np.ndarray, phi: np.ndarray, free: np.ndarray, tol: float):
    scale = np.maximum(np.abs(phi[free]), _SCALE_FLOOR)
    scaled = jtj[np.ix_(free, free)] * scale[:, None] * scale[None, :]
    values, vectors = np.linalg.eigh(scaled)
    singular = np.sqrt(np.clip(values, 0, None))[::-1]
    vectors = vectors[:, ::-1]
    null = singular <= tol * max(singular[0], np.finfo(float).tiny)
    return singular, vectors[:, null], scaled


def analyse(jtj, phi, free, *, names, candidates, lights_used, highlight_fields=(),
            tol: float, gauge: bool):
    """`(identifiability, gauges)`: the report, and the model's gauge candidates
    (`phongfit.models.Gauge`) that are null directions here, to apply."""
    jtj, phi, free = np.asarray(jtj, float), np.asarray(phi, float), np.asarray(free)
    lights_used = np.asarray(lights_used, bool)
    names = np.asarray(names)
    singular, null, scaled = _null_space(jtj, phi, free, tol)
    free_index = np.flatnonzero(free)
    threshold = tol * max(singular[0], np.finfo(float).tiny)
    applied, sentences, gauge_vectors = [], [], []
    scale = np.maximum(np.abs(phi[free]), _SCALE_FLOOR)
    for candidate in candidates:
        # A gauge moves phi along its direction in log coordinates: the tangent phi *
        # direction, in the scaled coordinates of `scaled` (which floor small entries, so
        # that a fit drifted along a null direction to a tiny rd still finds it null).
        vector = (candidate.direction * phi)[free_index] / scale
        if not np.any(vector):
            continue
        vector /= np.linalg.norm(vector)
        if np.sqrt(max(vector @ scaled @ vector, 0)) <= threshold:
            gauge_vectors.append(vector)
            if gauge:
                applied.append(candidate)
                sentences.append(candidate.sentence)
    remaining = null
    if gauge_vectors:  # applied or not, each is said once: as a gauge, or as a product below
        basis, _ = np.linalg.qr(np.stack(gauge_vectors, axis=1))
        remaining = null - basis @ (basis.T @ null)
    undetermined, messages = _describe(remaining, names[free_index], lights_used,
                                       highlight_fields, scaled, threshold / tol, tol)
    if not gauge:
        for vector in gauge_vectors:
            involved = [str(n) for n, v in zip(names[free_index], vector) if abs(v) > 1e-9]
            messages.append("not determined, only their product/ratio is: "
                            + ", ".join(involved) + "; make one of them known")
            undetermined.extend(n for n in involved if n not in undetermined)
    report = Identifiability(tuple(float(s) for s in singular), tuple(sentences),
                             tuple(undetermined), tuple(messages))
    return report, applied


def _describe(null: np.ndarray, names: np.ndarray, lights_used, highlight_fields, scaled,
              largest: float, tol: float):
    """Names and messages of the null directions `null`. A direction whose singular value
    is above float64's tolerance (only possible where `tol`, float32's, is coarser) may be
    determined by the data: float32 cannot tell, and the message says so instead of naming a
    structural cause."""
    if null.size == 0:
        return [], []
    u, s, _ = np.linalg.svd(null, full_matrices=False)
    basis = u[:, s > _OUTSIDE_GAUGES]
    strength = np.sqrt(np.clip(np.einsum("ij,ik,kj->j", basis, scaled, basis), 0, None))
    unresolved = strength > _EXACT_TOLERANCE * largest if tol > _EXACT_TOLERANCE else \
        np.zeros(basis.shape[1], bool)
    involved = _involved(basis, names)
    if not involved:
        return [], []
    weak = _involved(basis[:, unresolved], names)
    exact = _involved(basis[:, ~unresolved], names)
    messages = []
    if weak:
        worst = float(np.max(strength[unresolved]) / largest)
        messages.append(f"float32 cannot tell whether the data determine {', '.join(weak)}: "
                        f"they are pinned only along a direction {worst:.1e} of the best "
                        f"determined one, below what float32 resolves ({tol:g}); fit in "
                        "float64 to know")
    if not exact:
        return involved, messages
    unused = [k for k, used in enumerate(lights_used) if not used]
    if unused:
        messages.append(f"light(s) {unused} are on in no image: their IL cannot be "
                        "determined (make them known, or add an image with them on)")
    shape = " and ".join(highlight_fields)
    if highlight_fields and any(n.split(".")[0] in highlight_fields for n in exact):
        messages.append(f"{shape} are not determined: they show mostly in the highlight, "
                        f"and no pixel shows one (make {shape} known, or add a view or "
                        "light that shows one)")
    if len(messages) == bool(weak):
        messages.append("not determined by the data: " + ", ".join(exact)
                        + "; make one of them known")
    return involved, messages


def _involved(basis: np.ndarray, names) -> list[str]:
    weight = np.sqrt(np.sum(basis**2, axis=1))
    return [str(n) for n, w in zip(names, weight) if w > _COMPONENT]


def apply_gauges(phi: np.ndarray, applied) -> np.ndarray:
    """The same rendered images, in the gauge: each applied `Gauge` moves `phi` along its
    direction (in log coordinates) until its entry is 1."""
    phi = np.array(phi, dtype=float)
    for gauge in applied:
        if phi[gauge.fixes] > 0:
            t = -np.log(phi[gauge.fixes] / gauge.value) / gauge.direction[gauge.fixes]
            phi = phi * np.exp(t * gauge.direction)
            phi[gauge.fixes] = gauge.value
    return phi


def tied_gauges(candidates, data, names) -> list:
    """The candidates for a fit whose intensities are known only relative to one another
    (`data.tie`): a gauge that would fix a tied intensity fixes the common scale instead,
    at 1 (the intensities as given)."""
    tie = np.asarray(data.tie)
    if not tie.size:
        return candidates
    out = []
    for gauge in candidates:
        anchor = int(tie[gauge.fixes])
        if anchor < 0:
            out.append(gauge)
            continue
        channel = names[gauge.fixes].rsplit(".", 1)[-1]
        out.append(dataclasses.replace(
            gauge, fixes=anchor, value=float(np.asarray(data.known)[anchor]),
            sentence=f"IL_scale.{channel} = 1: the light intensities are known only relative "
                     f"to one another, and their common scale is not determined in channel "
                     f"{channel} (it trades against the material); the parameters are "
                     "reported at the intensities as given"))
    return out


def gauge_fixed(applied) -> list[int]:
    """Indices of the parameters that the gauges fix."""
    return [gauge.fixes for gauge in applied]
