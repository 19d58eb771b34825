"""Reflectance models through one protocol (`AbstractReflectanceModel`); `MODELS` is the
table of their names. Adding a model is one module and one entry here."""

from .._errors import InputError
from ._base import AbstractReflectanceModel as AbstractReflectanceModel
from ._ggx import GGX as GGX
from ._ggx import GGXParams as GGXParams
from ._render import render_model as render_model

_TABLE = {model.name: model for model in (GGX(),)}
MODELS = tuple(_TABLE)


def get_model(name: str) -> AbstractReflectanceModel:
    """The model called `name` in the table."""
    if name not in _TABLE:
        raise InputError(f"unknown model {name!r}; choose one of {', '.join(MODELS)}",
                         field="model")
    return _TABLE[name]


def model_of(params) -> AbstractReflectanceModel | None:
    """The protocol model whose parameter type `params` is, or None."""
    return next((m for m in _TABLE.values() if isinstance(params, m.params_type)), None)
