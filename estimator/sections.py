"""Track quality per fixed section: the EN 13848-6 style standard deviation of
the longitudinal level over sections aligned to chainage multiples of the
section length (200 m by default), so that any two runs or campaigns over
the same line join on ``chainage_start_m``.

Conventions (stable API, used by export, report, replay and campaign):

- Input is a profile on an increasing uniform chainage grid (shape (n,)),
  whatever the direction the vehicle ran: a section is the same stretch of
  track both ways.
- Section k covers ``[k L, (k + 1) L)``; every section the grid touches is
  listed, the first and last possibly with a low coverage.
- ``coverage_pct`` = valid grid points / the section's grid points (L / step).
- Below ``min_coverage_pct`` of the limit table, SD, max |level| and the
  quality class are NaN / None (NULL in Arrow): a few metres of estimate do
  not make a section figure.
- The speed band (for the class thresholds) is the line speed when given,
  else the section's mean measured speed.
- ``status``: ``assessed`` (coverage 100 %), ``partly_assessed`` (at least
  ``min_coverage_pct``: graded on the part assessed, ``coverage_pct`` says
  how much), ``not_graded`` (below: no SD, no class -- explicitly, not a
  good section); ``unassessed_reasons``: why the rest is not assessed, the
  reasons of the masked stretches in it (:mod:`estimator.unassessed`, when
  given) and ``outside_run`` where the run does not cover the whole section.

Examples
--------
>>> import numpy as np
>>> from schemas.limits import load_limits
>>> x = 12000 + 0.25 * np.arange(1600)        # 400 m
>>> level = np.sin(2 * np.pi * x / 10)          # sd 0.707 mm
>>> s = compute_sections(x, level, np.ones(x.size, bool), np.full(x.size, 44.4), load_limits())
>>> s.chainage_start_m.tolist(), s.sd_mm.round(2).tolist(), s.quality_class
([12000.0, 12200.0], [0.71, 0.71], ['A', 'A'])
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from schemas.errors import ParameterError
from schemas.limits import TrackLimits

if TYPE_CHECKING:
    import pyarrow as pa

    from estimator.unassessed import Unassessed

__all__ = ["SECTION_STATUSES", "SectionStats", "Sections", "compute_sections", "section_stats"]

SECTION_STATUSES = ("assessed", "partly_assessed", "not_graded")


@dataclass(frozen=True)
class SectionStats:
    """Per-section figures of one level series; arrays shape (k,), NaN / None = no figure."""

    coverage_pct: np.ndarray
    sd_mm: np.ndarray
    max_abs_mm: np.ndarray
    quality_class: list[str | None]


@dataclass(frozen=True)
class Sections:
    """Fixed sections of one run; arrays shape (k,), in increasing chainage.

    ``reference`` is None when the run has no optical reference.
    """

    chainage_start_m: np.ndarray
    chainage_end_m: np.ndarray
    mean_speed_kmh: np.ndarray
    speed_band: list[str]
    estimate: SectionStats
    reference: SectionStats | None
    band: str
    section_length_m: float
    status: list[str]  # SECTION_STATUSES, one per section
    unassessed_reasons: list[str | None]  # comma-separated, None: fully assessed

    def __len__(self) -> int:
        return int(self.chainage_start_m.size)

    @property
    def sd_mm(self) -> np.ndarray:
        return self.estimate.sd_mm

    @property
    def quality_class(self) -> list[str | None]:
        return self.estimate.quality_class

    def to_arrow(self) -> pa.Table:
        """The sections as an Arrow table (schema ``schemas.dataset.SECTION_FIELDS``; NaN -> NULL)."""

        from schemas.dataset import SECTION_FIELDS, table_from_columns

        k = len(self)
        ref = self.reference or SectionStats(
            np.full(k, np.nan), np.full(k, np.nan), np.full(k, np.nan), [None] * k
        )
        cols = {
            "chainage_start_m": self.chainage_start_m,
            "chainage_end_m": self.chainage_end_m,
            "coverage_pct": self.estimate.coverage_pct,
            "sd_mm": self.estimate.sd_mm,
            "max_abs_mm": self.estimate.max_abs_mm,
            "mean_speed_kmh": self.mean_speed_kmh,
            "speed_band": self.speed_band,
            "quality_class": self.estimate.quality_class,
            "reference_coverage_pct": ref.coverage_pct if self.reference is not None else np.full(k, np.nan),
            "reference_sd_mm": ref.sd_mm,
            "reference_max_abs_mm": ref.max_abs_mm,
            "reference_quality_class": ref.quality_class,
            "band": [self.band] * k,
            "status": list(self.status),
            "unassessed_reasons": list(self.unassessed_reasons),
        }
        return table_from_columns(cols, SECTION_FIELDS)


def _section_index(chainage_m: np.ndarray, length_m: float) -> tuple[np.ndarray, np.ndarray]:
    """(first chainage of every section touched, section index of every sample)."""
    # a grid point exactly on a boundary belongs to the section that starts there
    idx = np.floor(chainage_m / length_m + 1e-9).astype(np.int64)
    first, last = int(idx[0]), int(idx[-1])
    starts = length_m * np.arange(first, last + 1, dtype=np.float64)
    return starts, idx - first


def section_stats(
    section_of: np.ndarray,
    n_sections: int,
    level_mm: np.ndarray,
    ok: np.ndarray,
    points_per_section: float,
    bands: list,
    limits: TrackLimits,
) -> SectionStats:
    """Coverage, SD, max |level| and class of ``level_mm`` where ``ok`` (shapes (n,))."""
    ok = ok & np.isfinite(level_mm)
    v = np.where(ok, level_mm, 0.0)
    n = np.bincount(section_of, weights=ok.astype(np.float64), minlength=n_sections)
    s1 = np.bincount(section_of, weights=v, minlength=n_sections)
    s2 = np.bincount(section_of, weights=v * v, minlength=n_sections)
    mx = np.zeros(n_sections)
    np.maximum.at(mx, section_of, np.abs(v))
    coverage = np.minimum(100.0 * n / points_per_section, 100.0)
    enough = (coverage >= limits.sections.min_coverage_pct) & (n >= 2)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = s1 / n
        var = np.maximum(s2 / n - mean * mean, 0.0) * n / (n - 1)  # sample SD (ddof=1)
    sd = np.where(enough, np.sqrt(var), np.nan)
    mx = np.where(enough, mx, np.nan)
    classes = [limits.quality_class(float(s), b) for s, b in zip(sd, bands, strict=True)]
    return SectionStats(coverage, sd, mx, classes)


def compute_sections(
    chainage_m: np.ndarray,
    level_mm: np.ndarray,
    valid: np.ndarray,
    speed_mps: np.ndarray,
    limits: TrackLimits,
    *,
    reference_mm: np.ndarray | None = None,
    band: str = "D1",
    line_speed_kmh: float | None = None,
    unassessed: Unassessed | None = None,
) -> Sections:
    """Per-section figures of a profile.

    Parameters
    ----------
    chainage_m : increasing uniform grid [m], shape (n,)
    level_mm : estimated level in ``band`` [mm], shape (n,) (NaN counts as not valid)
    valid : True where the estimate is valid, shape (n,)
    speed_mps : measured train speed [m/s], shape (n,) (NaN allowed)
    limits : the parsed limit table (section length, coverage, class bounds)
    reference_mm : the optical reference level in the same band [mm] (NaN where absent), or None
    band : the level's EN 13848-1 band name, carried into the table
    line_speed_kmh : the line speed that picks the speed band; None: each section's mean speed
    unassessed : the profile's masked stretches (:func:`estimator.unassessed.unassessed_stretches`)
        for ``unassessed_reasons``; None: only ``outside_run`` is said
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
    if reference_mm is not None and np.shape(reference_mm) != x.shape:
        raise ParameterError(f"reference {np.shape(reference_mm)} must have the shape of chainage {x.shape}")
    length = limits.sections.length_m
    if x.size < 2:
        raise ParameterError(f"a profile of {x.size} point(s) has no sections")
    steps = np.diff(x)
    step = float(np.median(steps))
    if not step > 0 or np.any(steps <= 0):
        raise ParameterError("chainage must increase (the profile grid is in increasing chainage)")
    if np.max(np.abs(steps - step)) > 1e-6 * max(step, 1.0):
        raise ParameterError(f"chainage must be a uniform grid (steps {steps.min()}..{steps.max()} m)")
    starts, section_of = _section_index(x, length)
    k = starts.size
    nspeed = np.bincount(section_of, weights=np.isfinite(speed).astype(np.float64), minlength=k)
    sspeed = np.bincount(section_of, weights=np.where(np.isfinite(speed), speed, 0.0), minlength=k)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean_speed_kmh = 3.6 * sspeed / nspeed
    bands = [
        limits.band_for(line_speed_kmh if line_speed_kmh is not None else float(v)) for v in mean_speed_kmh
    ]
    per = length / step
    est = section_stats(section_of, k, level, ok, per, bands, limits)
    ref = None
    if reference_mm is not None and np.isfinite(reference_mm).any():
        r = np.asarray(reference_mm, dtype=np.float64)
        ref = section_stats(section_of, k, r, np.isfinite(r), per, bands, limits)
    status = [
        "not_graded" if not np.isfinite(sd) else "assessed" if c >= 100.0 - 1e-9 else "partly_assessed"
        for sd, c in zip(est.sd_mm, est.coverage_pct, strict=True)
    ]
    points = np.bincount(section_of, minlength=k)
    reasons: list[str | None] = []
    for i in range(k):
        why: list[str] = (
            [] if unassessed is None else list(unassessed.reasons_in(starts[i], starts[i] + length))
        )
        if points[i] < per - 0.5:
            why.append("outside_run")
        reasons.append(",".join(why) if why and est.coverage_pct[i] < 100.0 - 1e-9 else None)
    return Sections(
        chainage_start_m=starts,
        chainage_end_m=starts + length,
        mean_speed_kmh=mean_speed_kmh,
        speed_band=[b.name for b in bands],
        estimate=est,
        reference=ref,
        band=band,
        section_length_m=length,
        status=status,
        unassessed_reasons=reasons,
    )
