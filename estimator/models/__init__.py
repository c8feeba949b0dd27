"""The estimator's vehicle models, by name: one module per model with its
parameters, its chain and its spec (``halfcoach3``: the paper's 3-DOF half
coach; ``halfcoach5``: wheelsets apart; ``coach10``: the whole coach, the
default).  Each model says which force combinations drive it, where along
the bogie each of its outputs sits, and how to discretise it; outputs are
the rail level under that point [m], positive up.  See :mod:`.base`."""

from __future__ import annotations

from enum import StrEnum

from estimator.models import coach10, halfcoach3, halfcoach5
from estimator.models.base import ModelSpec, TimeFilter, VehicleParams
from schemas.errors import ParameterError

__all__ = [
    "DEFAULT_MODEL",
    "MODELS",
    "Model",
    "ModelSpec",
    "TimeFilter",
    "VehicleParams",
    "default_params",
    "get_model",
]


class Model(StrEnum):
    """The closed choice of ``--model``, the default first."""

    coach10 = "coach10"
    halfcoach5 = "halfcoach5"
    halfcoach3 = "halfcoach3"


MODELS: tuple[str, ...] = tuple(m.value for m in Model)
DEFAULT_MODEL = Model.coach10.value
SPECS: dict[str, ModelSpec] = {s.name: s for s in (coach10.SPEC, halfcoach5.SPEC, halfcoach3.SPEC)}


def get_model(name: str) -> ModelSpec:
    try:
        return SPECS[name]
    except KeyError:
        raise ParameterError(f"unknown model {name!r} (available: {', '.join(MODELS)})") from None


def default_params(name: str) -> VehicleParams:
    return get_model(name).params_type()
