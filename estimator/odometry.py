"""Travelled distance and chainage from the tachometer, an odometer or speed."""

from __future__ import annotations

import numpy as np

from schemas.errors import ParameterError

#: where the travelled distance came from, as ``travelled_distance`` reports it
FROM_SPEED = "speed (integrated: no tacho or odometer)"


def distance_from_tacho(pulses: np.ndarray, pulses_per_rev: float, wheel_diameter_m: float) -> np.ndarray:
    """Cumulative pulse count (shape (n,)) -> distance from the first sample [m]."""
    if not (pulses_per_rev > 0 and wheel_diameter_m > 0):
        raise ParameterError(
            f"pulses_per_rev={pulses_per_rev}, wheel_diameter_m={wheel_diameter_m}: both must be > 0"
        )
    p = np.asarray(pulses, dtype=np.float64)
    return (p - p[0]) * (np.pi * wheel_diameter_m / pulses_per_rev)


def distance_from_speed(time_ns: np.ndarray, speed_mps: np.ndarray) -> np.ndarray:
    """Trapezoidal integral of speed [m/s] over time -> distance [m]."""
    t = (time_ns - time_ns[0]) / 1e9
    v = np.where(np.isfinite(speed_mps), speed_mps, 0.0)
    out = np.zeros_like(t)
    out[1:] = np.cumsum(0.5 * (v[1:] + v[:-1]) * np.diff(t))
    return out


def wheel_circumference_m(wheel_diameter_m: float | None) -> float | None:
    """Odometer metres per wheel revolution (pi D); None where the diameter is unknown."""
    return None if wheel_diameter_m is None else float(np.pi * wheel_diameter_m)


def fill_nan(values: np.ndarray) -> np.ndarray:
    """Linear interpolation over NaN samples of a cumulative count or distance
    (shape (n,)); fewer than two finite samples: a ParameterError."""
    v = np.asarray(values, dtype=np.float64)
    good = np.flatnonzero(np.isfinite(v))
    if good.size == v.size:
        return v
    if good.size < 2:
        raise ParameterError("has no valid samples")
    return np.interp(np.arange(v.size), good, v[good])


def travelled_distance(
    time_ns: np.ndarray,
    *,
    tacho: np.ndarray | None = None,
    pulses_per_rev: float | None = None,
    wheel_diameter_m: float | None = None,
    odometer_m: np.ndarray | None = None,
    speed_mps: np.ndarray | None = None,
) -> tuple[np.ndarray, str]:
    """Distance from the first sample [m] (shape (n,)) and its source
    (``"tacho"``, ``"odometer"`` or :data:`FROM_SPEED`), from the best channel
    there is: the tachometer's pulses, an odometer, else speed integrated over
    time (it drifts with the speed's error).  Dropouts (NaN) of the tacho and
    the odometer are interpolated over.  No usable channel: a ParameterError."""
    if tacho is not None:
        try:
            pulses = fill_nan(tacho)
        except ParameterError:
            raise ParameterError("the tacho channel has no valid samples") from None
        if pulses_per_rev is None or wheel_diameter_m is None:
            raise ParameterError("the tacho channel needs pulses_per_rev and wheel_diameter_m")
        return distance_from_tacho(pulses, pulses_per_rev, wheel_diameter_m), "tacho"
    if odometer_m is not None:
        try:
            d = fill_nan(odometer_m)
        except ParameterError:
            raise ParameterError("the odometer channel has no valid samples") from None
        return d - d[0], "odometer"
    if speed_mps is not None and np.isfinite(speed_mps).any():
        return distance_from_speed(time_ns, speed_mps), FROM_SPEED
    raise ParameterError("no odometry: the run has neither tacho, odometer nor speed")
