"""Reflectance models through one protocol (`AbstractReflectanceModel`); `MODELS` is the
table of their names. Adding a model is one module and one entry here."""

from .._errors import InputError
from ._base import AbstractReflectanceModel as AbstractReflectanceModel
from ._base import Gauge as Gauge
from ._ggx import GGX as GGX
from ._ggx import GGXParams as GGXParams
from ._normal import ModelData as ModelData
from ._normal import NormalEquations as NormalEquations
from ._phong import BlinnPhong, NormalizedPhong, Phong
from ._strauss import Strauss

_TABLE = {model.name: model for model in (Phong(), BlinnPhong(), NormalizedPhong(), Strauss(),
                                          GGX())}
MODELS = tuple(_TABLE)
MODEL_CHOICES = ", ".join(MODELS)


def get_model(name: str) -> AbstractReflectanceModel:
    """The model called `name` in the table."""
    if name not in _TABLE:
        raise InputError(f"unknown model {name!r}; choose one of {MODEL_CHOICES}",
                         field="model")
    return _TABLE[name]


def model_of(params) -> AbstractReflectanceModel | None:
    """The first model of the table whose parameter type `params` is (the Phong family's
    three share `PhongParams`: then phong), or None."""
    return next((m for m in _TABLE.values() if isinstance(params, m.params_type)), None)


def params_from_dict(data, *, source: str | None = None):
    """Parameters from a parameter JSON object (`truth.json`, a result's `params`), of the
    model its `"model"` names (the dataset format's `"phong"` when it names none)."""
    if not isinstance(data, dict):
        raise InputError("expected a JSON object of parameters", file=source)
    name = data.get("model", "phong")
    if name not in _TABLE:
        raise InputError(f"unknown model {name!r}; choose one of {MODEL_CHOICES}",
                         file=source, field="model")
    return _TABLE[name].from_dict(data, source=source)
