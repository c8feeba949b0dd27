"""Vehicle parameters of the estimator's models (METHOD.md, Table 2).

Every parameter is a finite positive number in SI units; the classes refuse
anything else on construction, naming the parameter, its value and unit.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields, replace
from typing import Any, ClassVar, TypeVar

from schemas.errors import ParameterError

P = TypeVar("P", bound="_PositiveParams")


class _PositiveParams:
    """Shared validation and (de)serialisation of a frozen parameter dataclass."""

    UNITS: ClassVar[dict[str, str]] = {}
    #: (lower, upper) bound of each parameter for calibration, as factors of its default
    BOUNDS: ClassVar[dict[str, tuple[float, float]]] = {}

    def __post_init__(self) -> None:
        for f in fields(self):  # type: ignore[arg-type]
            value = getattr(self, f.name)
            if isinstance(value, bool) or not isinstance(value, int | float):
                raise ParameterError(f"parameter {f.name} must be a number, got {value!r}")
            if not math.isfinite(value) or value <= 0:
                raise ParameterError(
                    f"parameter {f.name} = {value!r} {self.UNITS[f.name]} is not physical: it must be finite and > 0"
                )

    @classmethod
    def names(cls) -> tuple[str, ...]:
        return tuple(f.name for f in fields(cls))  # type: ignore[arg-type]

    @classmethod
    def from_mapping(cls: type[P], values: dict[str, Any], *, where: str = "parameters") -> P:
        unknown = sorted(set(values) - set(cls.names()))
        if unknown:
            raise ParameterError(f"unknown parameter(s) {unknown} in {where} (known: {list(cls.names())})")
        clean = {
            k: float(v) if isinstance(v, int) and not isinstance(v, bool) else v for k, v in values.items()
        }
        return replace(cls(), **clean)  # type: ignore[type-var]

    def to_dict(self) -> dict[str, float]:
        return asdict(self)  # type: ignore[call-overload]

    @classmethod
    def unit(cls, name: str) -> str:
        return cls.UNITS[name]


@dataclass(frozen=True)
class HalfCoach3Params(_PositiveParams):
    """Masses [kg], stiffnesses [N/m] and dampings [N s/m] of the half coach.

    m1: both wheelsets of one bogie; m2: bogie frame; m3: half carbody;
    k1/c1: primary suspension (4 in parallel); k2/c2: secondary (2 in parallel).
    Defaults are the paper's Table 2.  Every value must be finite and > 0.
    """

    UNITS: ClassVar[dict[str, str]] = {
        "m1": "kg",
        "m2": "kg",
        "m3": "kg",
        "k1": "N/m",
        "c1": "N s/m",
        "k2": "N/m",
        "c2": "N s/m",
    }
    BOUNDS: ClassVar[dict[str, tuple[float, float]]] = {
        "m1": (0.3, 3.0),
        "m2": (0.3, 3.0),
        "m3": (0.3, 3.0),
        "k1": (0.1, 10.0),
        "c1": (0.05, 10.0),
        "k2": (0.1, 10.0),
        "c2": (0.05, 10.0),
    }

    m1: float = 2300.0
    m2: float = 2180.0
    m3: float = 19000.0
    k1: float = 2.0e6
    c1: float = 64.9e3
    k2: float = 2.16e6
    c2: float = 38.2e3


@dataclass(frozen=True)
class HalfCoach5Params(_PositiveParams):
    """Half coach with bogie pitch, one wheelset at a time.

    m_w: one wheelset [kg]; m_b, i_b: bogie frame mass [kg] and pitch inertia
    [kg m^2]; m_c: half carbody [kg]; k_p/c_p: primary suspension of one
    wheelset (its two axleboxes); k_s/c_s: secondary of the bogie (2 sides);
    a: half the bogie wheelbase [m] (geometry: not calibrated by default);
    k_t: track plus contact stiffness under one wheelset [N/m] (the rail
    moves under load: the wheel is this compliance above the rail's level).
    Defaults derive from Table 2 (per wheelset = half the paper's equivalent);
    i_b, a and k_t are typical values.
    """

    UNITS: ClassVar[dict[str, str]] = {
        "m_w": "kg",
        "m_b": "kg",
        "i_b": "kg m^2",
        "m_c": "kg",
        "k_p": "N/m",
        "c_p": "N s/m",
        "k_s": "N/m",
        "c_s": "N s/m",
        "a": "m",
        "k_t": "N/m",
    }
    BOUNDS: ClassVar[dict[str, tuple[float, float]]] = {
        "m_w": (0.3, 3.0),
        "m_b": (0.3, 3.0),
        "i_b": (0.1, 10.0),
        "m_c": (0.3, 3.0),
        "k_p": (0.1, 10.0),
        "c_p": (0.02, 10.0),
        "k_s": (0.1, 10.0),
        "c_s": (0.05, 10.0),
        "a": (0.8, 1.25),
        "k_t": (0.1, 20.0),
    }

    m_w: float = 1150.0
    m_b: float = 2180.0
    i_b: float = 1500.0
    m_c: float = 19000.0
    k_p: float = 1.0e6
    c_p: float = 32.45e3
    k_s: float = 2.16e6
    c_s: float = 38.2e3
    a: float = 1.25
    k_t: float = 2.0e8


@dataclass(frozen=True)
class Coach10Params(_PositiveParams):
    """Whole coach: carbody bounce and pitch, two bogies with pitch, four
    wheelsets, and the track under the two instrumented wheelsets.

    m_w: one wheelset [kg]; m_b, i_b: one bogie frame [kg], [kg m^2]; m_c,
    i_c: the whole carbody [kg], pitch inertia [kg m^2]; k_p/c_p: primary of
    one wheelset; k_s/c_s: secondary of one bogie; a: half wheelbase [m];
    l_b: half the bogie-centre spacing [m] (geometry); m_t, k_t, c_t: track
    mass, stiffness, damping under one wheelset; k_h: wheel-rail contact
    stiffness of one wheelset [N/m] (both not fitted by default).  Defaults
    derive from Table 2 (whole carbody = twice the half); i_c, l, the
    track and the contact are typical values.
    """

    UNITS: ClassVar[dict[str, str]] = {
        "m_w": "kg",
        "m_b": "kg",
        "i_b": "kg m^2",
        "m_c": "kg",
        "i_c": "kg m^2",
        "k_p": "N/m",
        "c_p": "N s/m",
        "k_s": "N/m",
        "c_s": "N s/m",
        "a": "m",
        "l_b": "m",
        "m_t": "kg",
        "k_t": "N/m",
        "c_t": "N s/m",
        "k_h": "N/m",
    }
    BOUNDS: ClassVar[dict[str, tuple[float, float]]] = {
        "m_w": (0.3, 3.0),
        "m_b": (0.3, 3.0),
        "i_b": (0.1, 10.0),
        "m_c": (0.3, 3.0),
        "i_c": (0.2, 5.0),
        "k_p": (0.1, 10.0),
        "c_p": (0.02, 10.0),
        "k_s": (0.1, 10.0),
        "c_s": (0.05, 10.0),
        "a": (0.8, 1.25),
        "l_b": (0.5, 1.5),
        "m_t": (0.2, 5.0),
        "k_t": (0.1, 10.0),
        "c_t": (0.05, 20.0),
        "k_h": (0.1, 10.0),
    }

    m_w: float = 1150.0
    m_b: float = 2180.0
    i_b: float = 1500.0
    m_c: float = 38000.0
    i_c: float = 1.8e6
    k_p: float = 1.0e6
    c_p: float = 32.45e3
    k_s: float = 2.16e6
    c_s: float = 38.2e3
    a: float = 1.25
    l_b: float = 9.0
    m_t: float = 400.0
    k_t: float = 1.5e8
    c_t: float = 2.0e5
    k_h: float = 2.2e9


TABLE2 = HalfCoach3Params()
