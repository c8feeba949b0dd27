"""Isolated defects in a longitudinal-level profile, and their severity.

Definition (stable API, used by export, report, replay and campaign):

- ``d = level - local mean`` where the local mean is the mean of the valid
  level over ``limits.detection.mean_window_m`` centred on each point (the
  band-passed level's mean is near zero; this keeps the amplitude
  *mean-to-peak* as the standards define it).
- An exceedance is a run of consecutive valid points with
  ``|d| >= limits.detection.threshold_mm``.  Its **peak** is the point of
  largest ``|d|`` (refined between grid points by a parabola); its start and
  end are where ``|d|`` crosses the threshold (linear interpolation);
  ``length_m = end - start``.
- A band-passed dip carries overshoot lobes of the opposite sign beside it
  (the D1 band-pass puts them 2-7 m from the centre of a 2-15 m raised-cosine
  dip, at 22-62 % of its amplitude).  An exceedance is such a lobe, and not
  listed, when a larger exceedance of the opposite sign peaks within
  ``limits.detection.min_separation_m`` and it is at most
  ``limits.detection.lobe_ratio`` times as large.  Every other exceedance is
  listed, however close.
- ``amplitude_mm = |d(peak)|``; ``peak_mm`` keeps the sign (a dip < 0).
- **Severity**: the speed band is picked by the line speed when given, else
  by the measured train speed at the peak; the amplitude is compared with
  that band's alert / intervention / immediate-action limits
  (:class:`schemas.limits.Severity`).  Every exceedance is listed, those
  under the alert limit as ``below_alert``.

The grid is the profile's: increasing chainage whatever the direction of
travel, so a defect has the same chainage from either direction.

Examples
--------
>>> import numpy as np
>>> from schemas.limits import load_limits
>>> x = 0.25 * np.arange(2000)
>>> t = (x - 250.0) / 2.0
>>> level = -6.0 * (1 - t**2) * np.exp(-(t**2) / 2)     # a 6 mm band-passed dip at 250 m
>>> d = detect_defects(x, level, np.ones(x.size, bool), np.full(x.size, 44.4), load_limits())
>>> len(d), float(d.chainage_m[0]), round(float(d.amplitude_mm[0]), 1), d.severity[0].value
(1, 250.0, 6.0, 'alert')
"""

from __future__ import annotations

import bisect
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from estimator.gaps import nan_runs
from schemas.errors import ParameterError
from schemas.limits import Severity, TrackLimits

if TYPE_CHECKING:
    import pyarrow as pa

__all__ = ["Defects", "detect_defects", "local_mean"]


@dataclass(frozen=True)
class Defects:
    """Isolated defects of one run, in increasing chainage; arrays shape (k,)."""

    chainage_m: np.ndarray
    chainage_start_m: np.ndarray
    chainage_end_m: np.ndarray
    amplitude_mm: np.ndarray
    peak_mm: np.ndarray
    speed_kmh: np.ndarray
    speed_band: list[str]
    severity: list[Severity]
    band: str

    def __len__(self) -> int:
        return int(self.chainage_m.size)

    @property
    def length_m(self) -> np.ndarray:
        return self.chainage_end_m - self.chainage_start_m

    def worst(self, n: int) -> np.ndarray:
        """Indices of the ``n`` worst defects: highest severity, then largest amplitude."""
        rank = np.array([s.rank for s in self.severity], dtype=np.int64)
        order = np.lexsort((-self.amplitude_mm, -rank))
        return order[:n]

    def to_arrow(self) -> pa.Table:
        """The defects as an Arrow table (schema ``schemas.dataset.DEFECT_FIELDS``; NaN -> NULL)."""

        from schemas.dataset import DEFECT_FIELDS, table_from_columns

        k = len(self)
        cols = {
            "chainage_m": self.chainage_m,
            "chainage_start_m": self.chainage_start_m,
            "chainage_end_m": self.chainage_end_m,
            "length_m": self.length_m,
            "amplitude_mm": self.amplitude_mm,
            "peak_mm": self.peak_mm,
            "speed_kmh": self.speed_kmh,
            "speed_band": self.speed_band,
            "severity": [s.value for s in self.severity],
            "band": [self.band] * k,
        }
        return table_from_columns(cols, DEFECT_FIELDS)


def local_mean(values: np.ndarray, ok: np.ndarray, window: int) -> np.ndarray:
    """Mean of ``values`` where ``ok`` over a centred window of ``window`` points (NaN: none valid)."""
    v = np.where(ok, values, 0.0)
    c = np.concatenate([[0.0], np.cumsum(v)])
    n = np.concatenate([[0.0], np.cumsum(ok.astype(np.float64))])
    half = window // 2
    i = np.arange(values.size)
    lo = np.clip(i - half, 0, values.size)
    hi = np.clip(i + half + 1, 0, values.size)
    cnt = n[hi] - n[lo]
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(cnt > 0, (c[hi] - c[lo]) / cnt, np.nan)


def _is_lobe_of(f: tuple[float, ...], g: tuple[float, ...], within_m: float, ratio: float) -> bool:
    """True if exceedance ``f`` can be the band-pass overshoot of the larger ``g``:
    opposite sign, peak within ``within_m``, amplitude at most ``ratio`` of g's."""
    return f[4] != g[4] and abs(f[1] - g[1]) < within_m and f[0] <= ratio * g[0]


def _drop_lobes(
    found: list[tuple[float, float, float, float, float]], within_m: float, ratio: float
) -> list[tuple[float, float, float, float, float]]:
    """``found`` (amplitude, peak x, start, end, sign) without the band-pass lobes of larger
    ones (:func:`_is_lobe_of`), taken largest first; each is compared only with the kept
    ones whose peak is within ``within_m`` (kept sorted by peak chainage), so the cost
    grows as n log n with the run's length, not n²."""
    kept: list[tuple[float, float, float, float, float]] = []
    xs: list[float] = []  # peak chainage of each kept one, sorted; ``near`` in the same order
    near: list[tuple[float, float, float, float, float]] = []
    for f in sorted(found, key=lambda t: -t[0]):
        lo = bisect.bisect_right(xs, f[1] - within_m)
        hi = bisect.bisect_left(xs, f[1] + within_m)
        if not any(_is_lobe_of(f, g, within_m, ratio) for g in near[lo:hi]):
            kept.append(f)
            k = bisect.bisect_left(xs, f[1])
            xs.insert(k, f[1])
            near.insert(k, f)
    return kept


def _crossing(x: np.ndarray, a: np.ndarray, i_out: int, i_in: int, thr: float) -> float:
    """Chainage between grid points i_out (below thr or invalid) and i_in (>= thr) where |d| = thr."""
    if not (0 <= i_out < a.size) or not np.isfinite(a[i_out]):
        return float(x[i_in])
    f = (thr - a[i_out]) / (a[i_in] - a[i_out]) if a[i_in] != a[i_out] else 1.0
    return float(x[i_out] + f * (x[i_in] - x[i_out]))


def detect_defects(
    chainage_m: np.ndarray,
    level_mm: np.ndarray,
    valid: np.ndarray,
    speed_mps: np.ndarray,
    limits: TrackLimits,
    *,
    band: str = "D1",
    line_speed_kmh: float | None = None,
) -> Defects:
    """Isolated defects of a profile (see the module docstring for the definition).

    Parameters
    ----------
    chainage_m : increasing uniform grid [m], shape (n,)
    level_mm : level in ``band`` [mm], shape (n,) (NaN counts as not valid)
    valid : True where the level is valid, shape (n,)
    speed_mps : measured train speed [m/s], shape (n,) (NaN allowed)
    limits : the parsed limit table (detection settings and limits by speed band)
    band : the level's EN 13848-1 band name, carried into the table
    line_speed_kmh : the line speed that picks the speed band; None: the speed at each peak
    """
    x = np.asarray(chainage_m, dtype=np.float64)
    level = np.asarray(level_mm, dtype=np.float64)
    ok = np.asarray(valid, dtype=bool)
    speed = np.asarray(speed_mps, dtype=np.float64)
    if x.ndim != 1 or not (x.shape == level.shape == ok.shape == speed.shape):
        raise ParameterError(
            f"chainage {x.shape}, level {level.shape}, valid {ok.shape}, speed {speed.shape} "
            "must be 1-D of equal length"
        )
    z = np.zeros(0)
    empty = Defects(z, z, z, z, z, z, [], [], band)
    if x.size < 3:
        return empty
    steps = np.diff(x)
    if np.any(steps <= 0):
        raise ParameterError("chainage must increase (the profile grid is in increasing chainage)")
    step = float(np.median(steps))
    det = limits.detection
    ok = ok & np.isfinite(level)
    window = max(int(round(det.mean_window_m / step)), 1)
    d = level - local_mean(level, ok, window)
    a = np.where(ok, np.abs(d), np.nan)
    exceed = ok & (a >= det.threshold_mm)
    runs = nan_runs(exceed)
    found: list[tuple[float, float, float, float, float]] = []  # amplitude, peak x, start, end, signed
    for i0, i1 in runs:
        ip = int(i0 + np.argmax(a[i0:i1]))
        xp, amp = float(x[ip]), float(a[ip])
        if 0 < ip < x.size - 1 and np.isfinite(a[ip - 1]) and np.isfinite(a[ip + 1]):
            y0, y1, y2 = a[ip - 1], a[ip], a[ip + 1]
            den = y0 - 2 * y1 + y2
            if den < 0:
                off = 0.5 * (y0 - y2) / den
                xp = float(x[ip] + off * step)
                amp = float(y1 - 0.25 * (y0 - y2) * off)
        start = _crossing(x, a, int(i0) - 1, int(i0), det.threshold_mm)
        end = _crossing(x, a, int(i1), int(i1) - 1, det.threshold_mm)
        found.append((amp, xp, start, end, float(np.sign(d[ip]))))
    kept = _drop_lobes(found, det.min_separation_m, det.lobe_ratio)
    if not kept:
        return empty
    kept.sort(key=lambda t: t[1])
    amp_mm = np.array([f[0] for f in kept])
    xp_m = np.array([f[1] for f in kept])
    speed_kmh = (
        3.6 * np.interp(xp_m, x[np.isfinite(speed)], speed[np.isfinite(speed)])
        if np.isfinite(speed).any()
        else np.full(len(kept), np.nan)
    )
    bands = [limits.band_for(line_speed_kmh if line_speed_kmh is not None else float(v)) for v in speed_kmh]
    return Defects(
        chainage_m=xp_m,
        chainage_start_m=np.array([f[2] for f in kept]),
        chainage_end_m=np.array([f[3] for f in kept]),
        amplitude_mm=amp_mm,
        peak_mm=amp_mm * np.array([f[4] for f in kept]),
        speed_kmh=speed_kmh,
        speed_band=[b.name for b in bands],
        severity=[b.severity(float(v)) for b, v in zip(bands, amp_mm, strict=True)],
        band=band,
    )
