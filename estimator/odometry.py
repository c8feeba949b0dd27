"""Travelled distance and chainage from the tachometer, an odometer or speed."""

from __future__ import annotations

import numpy as np
import scipy.signal

from schemas.errors import ParameterError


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


def smooth_distance(distance_m: np.ndarray, fs_hz: float, cutoff_hz: float = 2.0) -> np.ndarray:
    """Remove the pulse quantisation staircase: zero-phase low-pass of the
    distance in time, then made non-decreasing (a train does not reverse)."""
    if distance_m.size < 16:
        return np.maximum.accumulate(distance_m)
    sos = scipy.signal.butter(2, cutoff_hz, fs=fs_hz, output="sos")
    d = scipy.signal.sosfiltfilt(sos, distance_m)
    return np.maximum.accumulate(d)


def chainage(
    distance_m: np.ndarray, start_chainage_m: float, direction: str, offset_m: float = 0.0
) -> np.ndarray:
    """Position along the line [m] of a point ``offset_m`` ahead of the odometry reference."""
    if direction == "increasing":
        return start_chainage_m + distance_m + offset_m
    if direction == "decreasing":
        return start_chainage_m - distance_m - offset_m
    raise ParameterError(f"direction must be 'increasing' or 'decreasing', got {direction!r}")
