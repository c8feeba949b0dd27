"""Train motion for the simulator: speed profile in time, travelled distance,
and the plan position (GNSS) along a plausible line."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.integrate import cumulative_trapezoid

from samples.profile import Curve, curvature_and_cant

#: Standstill duration when ``stop`` is set [s].
STOP_DWELL_S = 20.0
#: Rate-limit on following the slow wobble [m/s^2].
WOBBLE_ACCEL_MPS2 = 0.15
#: Braking / traction rate used for a stop when accel_mps2 == 0 [m/s^2].
DEFAULT_STOP_ACCEL_MPS2 = 0.5
_DT_COARSE_S = 0.05


@dataclass(frozen=True)
class Motion:
    """True motion sampled at the DAQ rate: time [s], speed [m/s], distance [m]
    of the reference point (the TG measuring point), shape (n,) each."""

    t_s: np.ndarray
    v_mps: np.ndarray
    s_m: np.ndarray
    phases: list[dict]  # description of the speed plan, for truth.json


def speed_plan(
    speed_kmh: float,
    length_m: float,
    accel_mps2: float,
    stop: bool,
    rng: np.random.Generator,
) -> tuple[np.ndarray, np.ndarray, list[dict]]:
    """Coarse (0.05 s) speed history that covers ``length_m``.

    Constant cruise with a slow +/-5 km/h wobble; with ``accel_mps2 > 0`` a
    braking phase to 60 % of the cruise speed from 25 % of the length and a
    traction phase back from 50 %; with ``stop`` a standstill of
    STOP_DWELL_S at 65 % of the length.  Returns (t_s, v_mps, phases).
    """
    v0 = speed_kmh / 3.6
    wob_amp = 5.0 / 3.6
    wob_period = float(rng.uniform(70.0, 130.0))
    wob_phase = float(rng.uniform(0, 2 * np.pi))
    a_phase = accel_mps2
    a_stop = accel_mps2 if accel_mps2 > 0 else DEFAULT_STOP_ACCEL_MPS2
    x_brake, x_resume = 0.25 * length_m, 0.50 * length_m
    x_stop = 0.65 * length_m
    phases: list[dict] = [
        {
            "kind": "cruise",
            "speed_kmh": speed_kmh,
            "wobble_kmh": 5.0,
            "wobble_period_s": round(wob_period, 2),
        }
    ]
    if a_phase > 0:
        phases.append(
            {
                "kind": "brake",
                "from_m": x_brake,
                "to_speed_kmh": 0.6 * speed_kmh,
                "accel_mps2": -a_phase,
            }
        )
        phases.append(
            {
                "kind": "traction",
                "from_m": x_resume,
                "to_speed_kmh": speed_kmh,
                "accel_mps2": a_phase,
            }
        )
    if stop:
        phases.append({"kind": "stop", "at_m": x_stop, "dwell_s": STOP_DWELL_S, "accel_mps2": a_stop})

    dt = _DT_COARSE_S
    t_list = [0.0]
    v_list = [v0 + wob_amp * np.sin(wob_phase)]
    s = 0.0
    t = 0.0
    v = v_list[0]
    stopped_for = -1.0  # < 0: not yet stopped; >= 0 stopped time; inf: done
    max_steps = int(50 * length_m / max(v0, 1.0) / dt + 2 * STOP_DWELL_S / dt + 10_000)
    for _ in range(max_steps):
        if s >= length_m + 5.0:
            break
        # cruise target: with the braking phase, 60 % between x_brake and x_resume
        target = v0 + wob_amp * np.sin(2 * np.pi * t / wob_period + wob_phase)
        limit = WOBBLE_ACCEL_MPS2
        if a_phase > 0:
            limit = max(a_phase, WOBBLE_ACCEL_MPS2)
            if x_brake <= s < x_resume:
                target = 0.6 * v0
        if stop and stopped_for < np.inf:
            if stopped_for >= 0:
                target, limit = 0.0, a_stop
                stopped_for += dt
                if stopped_for >= STOP_DWELL_S:
                    stopped_for = np.inf
                    limit = a_stop
            elif x_stop - s <= v * v / (2 * a_stop) + 0.5 * v * dt:
                target, limit = 0.0, a_stop
                if v <= a_stop * dt:
                    stopped_for = 0.0
        if stopped_for == np.inf and v < target:
            limit = max(limit, a_stop)
        dv = float(np.clip(target - v, -limit * dt, limit * dt))
        v_new = max(v + dv, 0.0)
        s += 0.5 * (v + v_new) * dt
        t += dt
        v = v_new
        t_list.append(t)
        v_list.append(v)
    return np.array(t_list), np.array(v_list), phases


def sample_motion(
    t_coarse: np.ndarray, v_coarse: np.ndarray, length_m: float, fs_hz: float, phases: list[dict]
) -> Motion:
    """Resample the speed plan to the DAQ rate and integrate the distance;
    cut where the reference point has run ``length_m``."""
    n_all = int(np.floor(t_coarse[-1] * fs_hz)) + 1
    t = np.arange(n_all) / fs_hz
    v = np.interp(t, t_coarse, v_coarse)
    s = cumulative_trapezoid(v, t, initial=0.0)
    n = int(np.searchsorted(s, length_m, side="right"))
    n = max(min(n, n_all), 2)
    return Motion(t[:n], v[:n], s[:n], phases)


def plan_position(
    x_m: np.ndarray, curves: list[Curve], lat0_deg: float, lon0_deg: float, heading0_deg: float
) -> tuple[np.ndarray, np.ndarray]:
    """Latitude and longitude [deg] of track positions x_m (sorted, m along the
    run), integrating the heading from the curvature (left curve: heading
    decreases).  Local flat-earth projection, fine for tens of km."""
    grid = np.arange(min(x_m.min(), 0.0) - 1.0, x_m.max() + 2.0, 1.0)
    kappa, _ = curvature_and_cant(grid, curves)
    psi = np.deg2rad(heading0_deg) - cumulative_trapezoid(kappa, grid, initial=0.0)
    east = cumulative_trapezoid(np.sin(psi), grid, initial=0.0)
    north = cumulative_trapezoid(np.cos(psi), grid, initial=0.0)
    e = np.interp(x_m, grid, east)
    nn = np.interp(x_m, grid, north)
    r_earth = 6_371_000.0
    lat = lat0_deg + np.rad2deg(nn / r_earth)
    lon = lon0_deg + np.rad2deg(e / (r_earth * np.cos(np.deg2rad(lat0_deg))))
    return lat, lon
