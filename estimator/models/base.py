"""What every vehicle model is made of: its parameters (:class:`VehicleParams`),
the filter that runs it in time (:class:`TimeFilter`) and its spec
(:class:`ModelSpec`: which forces drive it, where its outputs sit, how it
is discretised).  One module per model holds the three (``halfcoach3``,
``halfcoach5``, ``coach10``); the registry is ``estimator.models``."""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import asdict, dataclass, fields, replace
from typing import Any, ClassVar, TypeVar

import numpy as np

from estimator.linear import ModalFilter
from schemas.errors import ParameterError

P = TypeVar("P", bound="VehicleParams")


class VehicleParams:
    """A model's parameters: a frozen dataclass of finite positive numbers in SI
    units, refused on construction otherwise (naming parameter, value, unit)."""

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


class TimeFilter:
    """Inputs (n_in, n) [N] -> rail level outputs (n_out, n) [m, up], with state."""

    n_in: int
    n_out: int

    def apply(self, u: np.ndarray, zi: list[np.ndarray] | None = None) -> tuple[np.ndarray, list[np.ndarray]]:
        raise NotImplementedError

    def poles_per_s(self) -> np.ndarray:
        """The filter's continuous poles [1/s] (complex; a conjugate pair may
        appear once): how long a wrong state takes to die out."""
        raise NotImplementedError


@dataclass(frozen=True)
class ModalTime(TimeFilter):
    """A :class:`estimator.linear.ModalFilter` (a free chain made stable) as a model filter."""

    filt: ModalFilter

    @property
    def n_in(self) -> int:  # type: ignore[override]
        return self.filt.n_in

    @property
    def n_out(self) -> int:  # type: ignore[override]
        return self.filt.n_out

    def apply(self, u: np.ndarray, zi: list[np.ndarray] | None = None) -> tuple[np.ndarray, list[np.ndarray]]:
        return self.filt.apply(u, zi)

    def poles_per_s(self) -> np.ndarray:
        return self.filt.poles_per_s()


@dataclass(frozen=True)
class ModelSpec:
    """A model's behaviour; the defaults are those of a model driven by the
    front and rear wheelset force sums, with no look-back in distance.  Each
    model module subclasses it where it differs."""

    name: str
    params_type: type[VehicleParams]
    #: parameters calibration fits by default (the others are geometry)
    fitted: tuple[str, ...]
    #: take the narrow lines in time (~8 Hz) out of the inputs by default
    #: (``EstimateConfig.line_method``: docs/accuracy-log.md "Lines")
    lines_default: bool = False
    #: notch the once-per-revolution line (in distance) by default: off for every model,
    #: by measured gain (docs/accuracy-log.md "Lines": the notch removes more track than error)
    notches_default: bool = False
    #: True if the model needs the measured inputs from earlier in distance
    uses_history: bool = False

    def inputs(self, forces_n: np.ndarray) -> np.ndarray:
        """(4, n) Q_fR, Q_fL, Q_rR, Q_rL -> (n_in, n) model inputs (NaN propagates):
        here the front and the rear wheelset's sums."""
        f = np.asarray(forces_n, dtype=np.float64)
        return np.vstack([f[0] + f[1], f[2] + f[3]])

    def expand(self, u: np.ndarray, distance_m: np.ndarray, params: VehicleParams) -> np.ndarray:
        """Measured inputs (n_meas, n), no NaN -> the model's inputs (n_in, n)."""
        return u

    def expand_rows(
        self, u: np.ndarray, distance_m: np.ndarray, params: VehicleParams
    ) -> Iterator[np.ndarray]:
        """The rows of :meth:`expand`, made one at a time (memory: on a long run
        the caller filters and decimates each row before the next is made); a
        row may be a view of ``u``."""
        yield from self.expand(u, distance_m, params)

    def history_m(self, params: VehicleParams) -> float:
        """How far back in distance :meth:`expand` looks [m] (0: not at all)."""
        return 0.0

    def offsets_m(self, params: VehicleParams) -> np.ndarray:
        """Position of each output relative to the bogie centre, +forward [m]."""
        raise NotImplementedError

    def design(self, params: VehicleParams, fs_hz: float, highpass_hz: float) -> TimeFilter:
        """The model and the high-pass, discretised at ``fs_hz``."""
        raise NotImplementedError

    def check(self, params: VehicleParams) -> None:
        if not isinstance(params, self.params_type):
            raise ParameterError(
                f"model {self.name} needs {self.params_type.__name__}, got {type(params).__name__}"
            )
