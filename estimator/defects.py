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

- **Status** (what an asset manager may rely on; a masked stretch is not
  "no defect", :mod:`estimator.unassessed`):

  ``confirmed``
      the whole exceedance and the points either side of it are valid
      estimate: found, amplitude and extent measured;
  ``unconfirmed``
      found in the valid estimate, but the exceedance runs into a masked
      stretch (or the run's end): its peak may lie inside it and its
      amplitude is then a lower bound;
  ``masked``
      only where the estimator's level inside a masked stretch is given
      (``masked_level_mm``): an exceedance of the level made of the valid
      estimate and that masked level, whose peak is inside the masked
      stretch.  That level is not validated (filled inputs, settling
      filters, the band-pass's reach), so the row is a candidate to check
      on the track or in the optical record, not a measurement.  It
      replaces the ``unconfirmed`` rows of the same sign whose extent it
      overlaps (one row per dip), and is dropped where it overlaps a
      ``confirmed`` one of the same sign or is a lobe of a valid one.

  The confirmed and unconfirmed rows are exactly what the detector finds on
  the valid estimate alone (the masked level does not move them);
  ``mask_reason`` is the reason of the masked stretch a row lies in or
  against (NULL when confirmed or when no stretches are given).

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
>>> len(d), float(d.chainage_m[0]), round(float(d.amplitude_mm[0]), 1), d.severity[0].value, d.status[0]
(1, 250.0, 6.0, 'alert', 'confirmed')

The same dip inside a masked stretch, searched in the estimator's level there:

>>> valid = (x < 240) | (x > 260)
>>> hidden = detect_defects(x, np.where(valid, level, np.nan), valid, np.full(x.size, 44.4), load_limits())
>>> len(hidden)
0
>>> d = detect_defects(x, np.where(valid, level, np.nan), valid, np.full(x.size, 44.4), load_limits(),
...                    masked_level_mm=np.where(valid, np.nan, level))
>>> float(d.chainage_m[0]), round(float(d.amplitude_mm[0]), 1), d.status[0]
(250.0, 6.0, 'masked')
"""

from __future__ import annotations

import bisect
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Literal, NamedTuple, TypeVar

import numpy as np

from estimator.gaps import nan_runs
from schemas.errors import ParameterError
from schemas.limits import Severity, TrackLimits

if TYPE_CHECKING:
    import pyarrow as pa

    from estimator.unassessed import Unassessed

__all__ = ["STATUSES", "Defects", "Status", "detect_defects", "local_mean"]

Status = Literal["confirmed", "unconfirmed", "masked"]
STATUSES: tuple[Status, ...] = ("confirmed", "unconfirmed", "masked")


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
    status: list[Status] = field(default_factory=list)  # one per defect (module docstring)
    mask_reason: list[str | None] = field(default_factory=list)

    def __post_init__(self) -> None:
        k = int(self.chainage_m.size)
        if not self.status:
            object.__setattr__(self, "status", ["confirmed"] * k)
        if not self.mask_reason:
            object.__setattr__(self, "mask_reason", [None] * k)
        if len(self.status) != k or len(self.mask_reason) != k:
            raise ParameterError(f"{k} defects, {len(self.status)} statuses, {len(self.mask_reason)} reasons")

    def __len__(self) -> int:
        return int(self.chainage_m.size)

    def only(self, *statuses: Status) -> np.ndarray:
        """Indices of the defects with one of ``statuses``."""
        return np.flatnonzero([s in statuses for s in self.status]).astype(np.int64)

    @property
    def length_m(self) -> np.ndarray:
        return self.chainage_end_m - self.chainage_start_m

    def worst(self, n: int, *statuses: Status) -> np.ndarray:
        """Indices of the ``n`` worst defects (of ``statuses``; none given: all):
        highest severity, then largest amplitude."""
        rank = np.array([s.rank for s in self.severity], dtype=np.int64)
        order = np.lexsort((-self.amplitude_mm, -rank))
        if statuses:
            order = order[np.isin(order, self.only(*statuses))]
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
            "status": list(self.status),
            "mask_reason": list(self.mask_reason),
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


class _Exceedance(NamedTuple):
    """One exceedance: the first five fields are what the lobe rule compares."""

    amplitude_mm: float
    peak_m: float
    start_m: float
    end_m: float
    sign: float
    i0: int  # its grid points [i0, i1)
    i1: int
    ip: int  # its peak's grid point


_F = TypeVar("_F", bound=tuple[float, ...])


def _is_lobe_of(f: tuple[float, ...], g: tuple[float, ...], within_m: float, ratio: float) -> bool:
    """True if exceedance ``f`` can be the band-pass overshoot of the larger ``g``:
    opposite sign, peak within ``within_m``, amplitude at most ``ratio`` of g's."""
    return f[4] != g[4] and abs(f[1] - g[1]) < within_m and f[0] <= ratio * g[0]


def _drop_lobes(found: list[_F], within_m: float, ratio: float) -> list[_F]:
    """``found`` (amplitude, peak x, start, end, sign) without the band-pass lobes of larger
    ones (:func:`_is_lobe_of`), taken largest first; each is compared only with the kept
    ones whose peak is within ``within_m`` (kept sorted by peak chainage), so the cost
    grows as n log n with the run's length, not n²."""
    kept: list[_F] = []
    xs: list[float] = []  # peak chainage of each kept one, sorted; ``near`` in the same order
    near: list[_F] = []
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


def _exceedances(x: np.ndarray, level: np.ndarray, ok: np.ndarray, step: float, det) -> list[_Exceedance]:  # noqa: ANN001
    """Every exceedance of ``level`` where ``ok`` (its local mean over ``ok`` only), lobes not dropped."""
    window = max(int(round(det.mean_window_m / step)), 1)
    d = level - local_mean(level, ok, window)
    a = np.where(ok, np.abs(d), np.nan)
    exceed = ok & (a >= det.threshold_mm)
    found: list[_Exceedance] = []
    for i0, i1 in nan_runs(exceed):
        i0, i1 = int(i0), int(i1)
        ip = int(i0 + np.argmax(a[i0:i1]))
        xp, amp = float(x[ip]), float(a[ip])
        if 0 < ip < x.size - 1 and np.isfinite(a[ip - 1]) and np.isfinite(a[ip + 1]):
            y0, y1, y2 = a[ip - 1], a[ip], a[ip + 1]
            den = y0 - 2 * y1 + y2
            if den < 0:
                off = 0.5 * (y0 - y2) / den
                xp = float(x[ip] + off * step)
                amp = float(y1 - 0.25 * (y0 - y2) * off)
        start = _crossing(x, a, i0 - 1, i0, det.threshold_mm)
        end = _crossing(x, a, i1, i1 - 1, det.threshold_mm)
        found.append(_Exceedance(amp, xp, start, end, float(np.sign(d[ip])), i0, i1, ip))
    return found


def _overlap(f: _Exceedance, g: _Exceedance) -> bool:
    return f.sign == g.sign and f.start_m <= g.end_m and g.start_m <= f.end_m


def _with_masked(
    kept: list[tuple[_Exceedance, Status]],
    x: np.ndarray,
    level: np.ndarray,
    ok: np.ndarray,
    masked_level: np.ndarray,
    step: float,
    det,  # noqa: ANN001
) -> list[tuple[_Exceedance, Status]]:
    """``kept`` (the valid estimate's exceedances with their status) with the
    candidates whose peak is in the masked level (module docstring, ``masked``)."""
    full = np.where(ok, level, masked_level)
    have = np.isfinite(full)
    cands = [
        f
        for f in _drop_lobes(_exceedances(x, full, have, step, det), det.min_separation_m, det.lobe_ratio)
        if not ok[f.ip]
    ]
    out = list(kept)
    for f in sorted(cands, key=lambda t: -t.amplitude_mm):
        same = [i for i, (g, st) in enumerate(out) if _overlap(f, g)]
        if any(out[i][1] != "unconfirmed" for i in same):
            continue  # a confirmed (or an already listed masked) exceedance is this dip
        if not same and any(
            _is_lobe_of(f, g, det.min_separation_m, det.lobe_ratio) for g, st in out if st != "masked"
        ):
            continue
        out = [o for i, o in enumerate(out) if i not in same] + [(f, "masked")]
    return out


def detect_defects(
    chainage_m: np.ndarray,
    level_mm: np.ndarray,
    valid: np.ndarray,
    speed_mps: np.ndarray,
    limits: TrackLimits,
    *,
    band: str = "D1",
    line_speed_kmh: float | None = None,
    masked_level_mm: np.ndarray | None = None,
    unassessed: Unassessed | None = None,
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
    masked_level_mm : the estimator's level where ``valid`` is False (the
        profile's ``masked_estimate_mm``), shape (n,), or None: masked
        stretches are not searched and no row is ``masked``
    unassessed : the profile's masked stretches (:func:`estimator.unassessed.unassessed_stretches`),
        for each flagged row's ``mask_reason``; None: reasons left NULL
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
    if masked_level_mm is not None and np.shape(masked_level_mm) != x.shape:
        raise ParameterError(
            f"masked level {np.shape(masked_level_mm)} must have the shape of chainage {x.shape}"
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
    n = x.size
    found = _drop_lobes(_exceedances(x, level, ok, step, det), det.min_separation_m, det.lobe_ratio)
    kept: list[tuple[_Exceedance, Status]] = [
        (
            f,
            "confirmed" if f.i0 > 0 and ok[f.i0 - 1] and f.i1 < n and ok[f.i1] else "unconfirmed",
        )
        for f in found
    ]
    if masked_level_mm is not None:
        masked = np.where(ok, np.nan, np.asarray(masked_level_mm, dtype=np.float64))
        if np.isfinite(masked).any():
            kept = _with_masked(kept, x, level, ok, masked, step, det)
    if not kept:
        return empty
    kept.sort(key=lambda t: t[0].peak_m)
    amp_mm = np.array([f.amplitude_mm for f, _ in kept])
    xp_m = np.array([f.peak_m for f, _ in kept])
    speed_kmh = (
        3.6 * np.interp(xp_m, x[np.isfinite(speed)], speed[np.isfinite(speed)])
        if np.isfinite(speed).any()
        else np.full(len(kept), np.nan)
    )
    bands = [limits.band_for(line_speed_kmh if line_speed_kmh is not None else float(v)) for v in speed_kmh]
    status = [st for _, st in kept]
    reasons: list[str | None] = [
        None if st == "confirmed" or unassessed is None else unassessed.reason_near(f.start_m, f.end_m)
        for f, st in kept
    ]
    return Defects(
        chainage_m=xp_m,
        chainage_start_m=np.array([f.start_m for f, _ in kept]),
        chainage_end_m=np.array([f.end_m for f, _ in kept]),
        amplitude_mm=amp_mm,
        peak_mm=amp_mm * np.array([f.sign for f, _ in kept]),
        speed_kmh=speed_kmh,
        speed_band=[b.name for b in bands],
        severity=[b.severity(float(v)) for b, v in zip(bands, amp_mm, strict=True)],
        band=band,
        status=status,
        mask_reason=reasons,
    )
