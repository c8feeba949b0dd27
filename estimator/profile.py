"""From forces in time to a longitudinal-level profile in distance.

    forces (4, n) --sum--> sum Q [N] --model + 0.1 Hz high-pass (time)--> u1(t) [m]
    odometry --> chainage(t) of the bogie centre --> uniform grid (0.25 m)
    --> EN 13848 band-pass in distance (zero-phase) --> profile [mm]

The band-pass runs in the distance domain, so it is fixed in wavelength
whatever the speed; the model runs in time, where its dynamics are.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from estimator import halfcoach3
from estimator.bands import Band, bandpass
from estimator.gaps import bridge
from estimator.odometry import chainage, smooth_distance
from estimator.params import HalfCoach3Params
from schemas.errors import ParameterError

MODELS = ("halfcoach3",)


@dataclass(frozen=True)
class EstimateConfig:
    """Settings of the processing chain (SI units)."""

    model: str = "halfcoach3"
    band: Band = Band.D1
    step_m: float = 0.25
    highpass_hz: float = halfcoach3.HIGHPASS_HZ
    min_speed_mps: float = 30 / 3.6  # below this D1 falls into the high-pass: masked
    max_gap_s: float = 0.05  # NaN dropouts up to this long are bridged, longer are masked

    def __post_init__(self) -> None:
        if self.model not in MODELS:
            raise ParameterError(f"unknown model {self.model!r} (available: {', '.join(MODELS)})")
        if not self.step_m > 0:
            raise ParameterError(f"step_m {self.step_m!r} must be > 0")
        if not self.min_speed_mps >= 0:
            raise ParameterError(f"min_speed_mps {self.min_speed_mps!r} must be >= 0")

    def to_dict(self) -> dict[str, Any]:
        return {
            "model": self.model,
            "band": self.band.value,
            "step_m": self.step_m,
            "highpass_hz": self.highpass_hz,
            "min_speed_mps": self.min_speed_mps,
            "max_gap_s": self.max_gap_s,
        }


@dataclass(frozen=True)
class Geometry:
    """Where the measurement sits on the line."""

    start_chainage_m: float = 0.0
    direction: str = "increasing"
    iws_offset_m: float = 0.0  # bogie centre ahead of the odometry/TG reference point


@dataclass(frozen=True)
class Profile:
    """A profile on a uniform chainage grid; every array has shape (n,).

    estimate_mm is NaN where ``valid`` is False.
    """

    chainage_m: np.ndarray
    time_ns: np.ndarray
    speed_mps: np.ndarray
    valid: np.ndarray
    estimate_mm: np.ndarray
    config: EstimateConfig
    params: dict[str, float]
    notes: list[str] = field(default_factory=list)

    @property
    def masked_share(self) -> float:
        return float(1.0 - self.valid.mean()) if self.valid.size else 1.0


def sample_rate_hz(time_ns: np.ndarray) -> float:
    """The nominal rate of a uniformly sampled time base (median step)."""
    dt = np.median(np.diff(time_ns)) / 1e9
    if not dt > 0:
        raise ParameterError("time base has no positive step")
    return float(1.0 / dt)


def grid_for(chainage_m: np.ndarray, step_m: float) -> np.ndarray:
    """Grid points (multiples of ``step_m``) inside the span of ``chainage_m``."""
    lo, hi = np.nanmin(chainage_m), np.nanmax(chainage_m)
    first = np.ceil(lo / step_m - 1e-9) * step_m
    n = int(np.floor((hi - first) / step_m + 1e-9)) + 1
    return first + step_m * np.arange(max(n, 0))


def to_grid(track_m: np.ndarray, values: np.ndarray, grid_m: np.ndarray) -> np.ndarray:
    """Sample ``values`` known at positions ``track_m`` (monotonic, either way) on ``grid_m``."""
    if track_m[-1] < track_m[0]:
        track_m, values = track_m[::-1], values[::-1]
    return np.interp(grid_m, track_m, values, left=np.nan, right=np.nan)


def estimate_profile(
    time_ns: np.ndarray,
    forces_n: np.ndarray,
    distance_m: np.ndarray,
    speed_mps: np.ndarray | None,
    params: HalfCoach3Params,
    geometry: Geometry,
    config: EstimateConfig | None = None,
) -> Profile:
    """Estimate the band-passed mean longitudinal level.

    Parameters
    ----------
    time_ns : (n,) int64, uniform sampling
    forces_n : (4, n) vertical wheel forces Q_fR, Q_fL, Q_rR, Q_rL [N], NaN = dropout
    distance_m : (n,) travelled distance of the odometry reference [m]
    speed_mps : (n,) train speed [m/s], or None (then derived from distance)
    """
    config = config or EstimateConfig()
    forces = np.atleast_2d(np.asarray(forces_n, dtype=np.float64))
    n = time_ns.size
    if forces.shape[-1] != n or distance_m.shape != (n,):
        raise ParameterError(f"forces {forces.shape}, distance {distance_m.shape} and time ({n},) disagree")
    fs = sample_rate_hz(time_ns)
    notes: list[str] = []

    total = forces.sum(axis=0)  # NaN wherever any wheel drops out
    total, long_gaps = bridge(total, int(round(config.max_gap_s * fs)))
    if long_gaps.any():
        notes.append(f"{long_gaps.mean():.1%} of samples in force dropouts longer than {config.max_gap_s} s: masked")

    dist = smooth_distance(np.asarray(distance_m, dtype=np.float64), fs)
    if speed_mps is None:
        speed = np.gradient(dist, 1.0 / fs)
    else:
        speed, _ = bridge(np.asarray(speed_mps, dtype=np.float64), n)
    lo_wavelength, hi_wavelength = config.band.wavelengths_m
    if dist[-1] - dist[0] < 4 * hi_wavelength:
        raise ParameterError(
            f"run covers {dist[-1] - dist[0]:.1f} m: too short for band {config.band.value} "
            f"(needs >= {4 * hi_wavelength:.0f} m, four of its longest wavelengths)"
        )

    filt = halfcoach3.design(params, fs, config.highpass_hz)
    u1_m = filt.apply(total, start="steady")
    level_mm = -1e3 * u1_m  # paper's u1 is positive downward; longitudinal level is positive up

    pos = chainage(dist, geometry.start_chainage_m, geometry.direction, geometry.iws_offset_m)
    moving = speed >= max(config.min_speed_mps, 1e-3)
    bad_t = long_gaps | ~moving
    # keep only samples where the train moves forward, so that position is strictly monotonic
    fwd = np.concatenate([[True], np.diff(dist) > 1e-9])
    pos_f = pos[fwd]
    grid = grid_for(pos_f, config.step_m)
    raw = to_grid(pos_f, level_mm[fwd], grid)
    speed_g = to_grid(pos_f, speed[fwd], grid)
    time_g = to_grid(pos_f, (time_ns[fwd] - time_ns[0]).astype(np.float64), grid)
    bad_g = to_grid(pos_f, bad_t[fwd].astype(np.float64), grid) > 0
    valid = ~bad_g & np.isfinite(raw)

    raw_f, _ = bridge(np.where(valid, raw, np.nan), raw.size)
    bp = bandpass(config.band, config.step_m)
    est = bp.apply(raw_f, zero_phase=True)
    # the filters' edge transients: the first and last longest wavelength are not trusted
    edge = int(np.ceil(hi_wavelength / config.step_m))
    valid[:edge] = False
    valid[-edge:] = False
    if valid.mean() < 1.0:
        notes.append(f"{1 - valid.mean():.1%} of the profile masked (standstill/low speed/gaps/ends)")
    time_out = np.where(np.isfinite(time_g), time_g, -1).astype(np.int64) + int(time_ns[0])
    return Profile(
        chainage_m=grid,
        time_ns=time_out,
        speed_mps=speed_g,
        valid=valid,
        estimate_mm=np.where(valid, est, np.nan),
        config=config,
        params=params.to_dict(),
        notes=notes,
    )


def filter_reference(
    ref_chainage_m: np.ndarray, level_mm: np.ndarray, grid_m: np.ndarray, band: Band, step_m: float
) -> np.ndarray:
    """The reference longitudinal level (shape (m,)) on ``grid_m``, band-passed as the estimate."""
    on_grid = to_grid(np.asarray(ref_chainage_m, float), np.asarray(level_mm, float), grid_m)
    have = np.isfinite(on_grid)
    if have.sum() < 2:
        return np.full(grid_m.shape, np.nan)
    filled, _ = bridge(on_grid, on_grid.size)
    out = bandpass(band, step_m).apply(filled, zero_phase=True)
    return np.where(have, out, np.nan)
