"""The speed channel checked against the run's odometry (tacho or odometer).

A speed channel read in the wrong unit (m/s mapped as km/h, the commonest
slip in a hand-written channel map) ingests without complaint and then
quietly costs the estimate: the low-speed mask and the model's decimation
use it, and every report shows the wrong km/h.  The tacho (or odometer)
measures the same motion independently, so the two must agree: beyond a
factor :data:`MAX_RATIO` they cannot both be right, and ingest refuses the
run naming the channel, the two distances and the likely fix.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from schemas.errors import InputFileError

#: speed and odometry may disagree by the tacho's wheel wear and slip (a few %);
#: a unit mistake is a factor 3.6 (km/h - m/s)
MAX_RATIO = 1.25
#: below this distance travelled (on both) the comparison is not meaningful [m]
MIN_DISTANCE_M = 50.0
#: the speed units a DAQ writes, to m/s
_SPEED_UNITS = {"m/s": 1.0, "km/h": 1.0 / 3.6}
#: the length units an odometer writes, to m
_LENGTH_UNITS = {"mm": 1e-3, "m": 1.0, "km": 1e3}


def odometry_m(
    columns: dict[str, np.ndarray], tacho: tuple[float, float] | None
) -> tuple[np.ndarray, str] | None:
    """Distance along the run [m] per sample from the tacho's counts or the odometer, or None."""
    if "tacho" in columns and tacho is not None:
        ppr, wheel_m = tacho
        return columns["tacho"].astype(np.float64) * (math.pi * wheel_m / ppr), "tacho"
    if "odometer" in columns:
        return columns["odometer"].astype(np.float64), "odometer"
    return None


def speed_ratio(
    time_ns: np.ndarray, speed_mps: np.ndarray, distance_m: np.ndarray
) -> tuple[float, float] | None:
    """``(distance by speed, distance by odometry)`` [m] over the sample
    intervals where both are finite, or None when too short to compare.

    Examples
    --------
    >>> t = np.arange(0, 10_000_000_001, 1_000_000_000)
    >>> speed_ratio(t, np.full(t.size, 10.0), 10.0 * t / 1e9)
    (100.0, 100.0)
    """
    v = np.asarray(speed_mps, dtype=np.float64)
    d = np.asarray(distance_m, dtype=np.float64)
    dt = np.diff(np.asarray(time_ns, dtype=np.int64)) / 1e9
    vs = 0.5 * (v[1:] + v[:-1])
    dd = np.abs(np.diff(d))
    ok = np.isfinite(vs) & np.isfinite(dd)
    by_speed = float(np.sum(np.abs(vs[ok]) * dt[ok]))
    by_odometry = float(np.sum(dd[ok]))
    if min(by_speed, by_odometry) < MIN_DISTANCE_M and max(by_speed, by_odometry) < MIN_DISTANCE_M:
        return None
    return by_speed, by_odometry


def _likely_unit(info: Any, ratio: float, units: dict[str, float]) -> str | None:
    """The unit of ``units`` the channel's values are really in, when read in
    its ``source_unit`` they come out ``ratio`` times what the other channel
    says (within 10 %), and it is another unit than the one read; else None."""
    from ingest.units import normalise

    mapped = normalise(str(info.get("source_unit") or "")) if info else None
    if mapped is None or not (math.isfinite(ratio) and ratio > 0):
        return None
    true_to_si = mapped.to_si / ratio
    likely = next((u for u, f in units.items() if abs(true_to_si / f - 1.0) < 0.1), None)
    return likely if likely != mapped.symbol else None


def check_speed(
    columns: dict[str, np.ndarray],
    time_ns: np.ndarray,
    tacho: tuple[float, float] | None,
    speed_info: dict[str, Any] | None,
    file: str,
    odometer_info: dict[str, Any] | None = None,
) -> None:
    """Refuse a run whose speed channel and odometry disagree by more than :data:`MAX_RATIO`.

    ``columns``: the main table's ``speed`` [m/s] and ``tacho`` [pulses] or
    ``odometer`` [m]; ``tacho``: (pulses_per_rev, wheel_diameter_m);
    ``speed_info`` / ``odometer_info``: those channels' entries of ``run.json``
    (source column and unit).
    """
    if "speed" not in columns:
        return
    odo = odometry_m(columns, tacho)
    if odo is None:
        return
    distance, how = odo
    got = speed_ratio(time_ns, columns["speed"], distance)
    if got is None:
        return
    by_speed, by_odometry = got
    ratio = by_speed / by_odometry if by_odometry > 0 else math.inf
    if 1.0 / MAX_RATIO <= ratio <= MAX_RATIO:
        return
    info = speed_info or {}
    odo_unit = _likely_unit(how == "odometer" and odometer_info, 1.0 / ratio, _LENGTH_UNITS)
    if odo_unit is not None and odometer_info:  # an odometer in km mapped as m, ...
        unit = odometer_info.get("source_unit")
        raise InputFileError(
            f"column '{odometer_info.get('source_column')}' read as {unit} counts {by_odometry:.3g} m where "
            f'speed travels {by_speed:.0f} m: its values look like {odo_unit}, not {unit}: set unit = "{odo_unit}" '
            "on odometer",
            file=file,
            channel="odometer",
        )
    if by_odometry < MIN_DISTANCE_M:  # a dead tacho / odometer under a moving train
        raise InputFileError(
            f"the {how} counts {by_odometry:.0f} m where speed travels {by_speed:.0f} m: "
            f"{'an' if how == 'odometer' else 'a'} {how} "
            f"that does not count? leave {how} out of the map (the estimator then integrates speed)",
            file=file,
            channel=how,
        )
    column, unit = info.get("source_column") or "speed", str(info.get("source_unit") or "")
    likely = _likely_unit(info, ratio, _SPEED_UNITS)
    if likely is not None:
        hint = f'its values look like {likely}, not {unit}: set unit = "{likely}" on speed'
    else:
        fix = "pulses_per_rev / wheel_diameter_m of tacho" if how == "tacho" else "the odometer's unit"
        hint = f"check the speed's unit and {fix}"
    raise InputFileError(
        f"column '{column}'{f' read as {unit}' if unit else ''} travels {by_speed:.0f} m where the {how} counts "
        f"{by_odometry:.0f} m (x{ratio:.3g}): {hint}; or leave speed out of the map "
        "(the estimator then takes it from the odometry)",
        file=file,
        channel="speed",
    )
