"""Dispatch on the kind of parameters: Phong-family `PhongParams`, `StraussParams`, or a model
of the protocol (`phongfit.models`)."""

from __future__ import annotations

from ._params import PhongParams, to_vector
from ._render import render
from ._strauss import StraussParams, render_strauss
from ._strauss import to_vector as strauss_vector
from .models import MODELS as PROTOCOL_MODELS
from .models import get_model, model_of, render_model


def render_any(params, scene, *, lights=None, model: str = "phong"):
    """Render with whichever model `params` belong to: `StraussParams` with Strauss, else the
    Phong-family `model`."""
    if isinstance(params, StraussParams):
        return render_strauss(params, scene, lights=lights)
    if model_of(params) is not None:
        return render_model(params, scene, model=model_of(params).name, lights=lights)
    return render(params, scene, lights=lights, model=model)


def params_vector(params):
    """The flat parameter vector of Phong-family or Strauss parameters."""
    if isinstance(params, StraussParams):
        return strauss_vector(params)
    if model_of(params) is not None:
        return model_of(params).to_vector(params)
    return to_vector(params)


def params_from_dict(data, *, source=None):
    """Parameters from a parameter JSON object: Strauss's when `"model"` says so, else
    `PhongParams`."""
    if isinstance(data, dict) and data.get("model") == "strauss":
        return StraussParams.from_dict(data, source=source)
    if isinstance(data, dict) and data.get("model") in PROTOCOL_MODELS:
        return get_model(data["model"]).from_dict(data, source=source)
    return PhongParams.from_dict(data, source=source)
