"""Vehicle parameters of the paper's 3-DOF half coach (METHOD.md, Table 2)."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields, replace
from typing import Any

from schemas.errors import ParameterError

_UNITS = {"m1": "kg", "m2": "kg", "m3": "kg", "k1": "N/m", "c1": "N s/m", "k2": "N/m", "c2": "N s/m"}


@dataclass(frozen=True)
class HalfCoach3Params:
    """Masses [kg], stiffnesses [N/m] and dampings [N s/m] of the half coach.

    m1: both wheelsets of one bogie; m2: bogie frame; m3: half carbody;
    k1/c1: primary suspension (4 in parallel); k2/c2: secondary (2 in parallel).
    Defaults are the paper's Table 2.  Every value must be finite and > 0.
    """

    m1: float = 2300.0
    m2: float = 2180.0
    m3: float = 19000.0
    k1: float = 2.0e6
    c1: float = 64.9e3
    k2: float = 2.16e6
    c2: float = 38.2e3

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if isinstance(value, bool) or not isinstance(value, int | float):
                raise ParameterError(f"parameter {f.name} must be a number, got {value!r}")
            if not math.isfinite(value) or value <= 0:
                raise ParameterError(
                    f"parameter {f.name} = {value!r} {_UNITS[f.name]} is not physical: it must be finite and > 0"
                )

    @classmethod
    def names(cls) -> tuple[str, ...]:
        return tuple(f.name for f in fields(cls))

    @classmethod
    def from_mapping(cls, values: dict[str, Any], *, where: str = "parameters") -> HalfCoach3Params:
        unknown = sorted(set(values) - set(cls.names()))
        if unknown:
            raise ParameterError(f"unknown parameter(s) {unknown} in {where} (known: {list(cls.names())})")
        return replace(cls(), **{k: float(v) if isinstance(v, int) and not isinstance(v, bool) else v for k, v in values.items()})

    def to_dict(self) -> dict[str, float]:
        return asdict(self)

    @staticmethod
    def unit(name: str) -> str:
        return _UNITS[name]


TABLE2 = HalfCoach3Params()
