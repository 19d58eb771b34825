"""`check`: what a dataset can determine, before fitting it."""

from __future__ import annotations

import dataclasses

import equinox as eqx
import jax.numpy as jnp
import numpy as np

from .._data import flat_views, moving
from .._known import merge_known
from ..models import NormalEquations, get_model
from ._identify import Identifiability, analyse, null_tolerance, tied_gauges
from ._observe import lights_per_image
from ._views import fit_data


@dataclasses.dataclass(frozen=True)
class CheckReport:
    """The outcome of `check`: the model, the identifiability at the data-driven start, what
    is fitted and what is known, and the pixel counts."""

    model: str
    identifiability: Identifiability
    fitted: tuple[str, ...]
    known: tuple[str, ...]
    pixels: dict

    @property
    def determined(self) -> bool:
        return self.identifiability.determined


@eqx.filter_jit
def _at_start(model, data, start_data):
    """The start of least residual on the subsample, and J^T J there on every pixel."""
    normal_fn = NormalEquations(model)
    starts = model.starts(flat_views(start_data))
    ssr = jnp.stack([normal_fn(s, start_data)[2] for s in starts])
    phi0 = starts[jnp.argmin(jnp.where(jnp.isfinite(ssr), ssr, jnp.inf))]
    return phi0, normal_fn(phi0, data)[0]


def check(dataset, *, model: str = "phong", known=None) -> CheckReport:
    """What the data of `dataset` can determine for `model`, with `known` (on top of the
    dataset's known values), judged at the data-driven start: the gauges it needs and the
    parameters it leaves undetermined, with what to make known."""
    spec = get_model(model)
    scene = dataset.scene
    known = merge_known(dataset.known, known)
    values, free = spec.parse_known(known, scene.num_lights)
    lights_on = lights_per_image([e.lights for e in dataset.images], len(dataset.images),
                                 scene.num_lights)
    views = [e.view for e in dataset.images] if scene.views else None
    data, start_data, counts, _ = fit_data(spec, scene, [e.pixels for e in dataset.images],
                                           lights_on, values, free, None, dataset.saturation,
                                           spec.ties(known, scene.num_lights), views)
    phi0, jtj = _at_start(spec, data, start_data)
    lights_used = lights_on.any(axis=0)
    report, _ = analyse(np.asarray(jtj), np.asarray(phi0), free,
                        names=spec.names(scene.num_lights),
                        candidates=tied_gauges(spec.gauge_candidates(moving(data),
                                                                     scene.num_lights,
                                                                     lights_used), data,
                                               spec.names(scene.num_lights)),
                        lights_used=lights_used, highlight_fields=spec.highlight_fields,
                        tol=null_tolerance(data.observed.dtype), gauge=True)
    names = spec.names(scene.num_lights)
    return CheckReport(spec.name, report, tuple(n for n, f in zip(names, free) if f),
                       tuple(sorted(k for k, v in known.items() if v is not None)), counts)
