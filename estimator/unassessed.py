"""Where a profile says nothing about the track: the masked stretches of an
estimate, each with its chainage and the reason it is masked, so that a
query can tell "no defect here" from "not assessed here".

Conventions (stable API, used by export, report and the section / defect
statuses):

- A stretch is a run of consecutive grid points whose estimate is not valid
  (``valid`` False or the level NaN), on the profile's increasing uniform
  grid.  It covers ``[chainage_start_m, chainage_end_m)`` with
  ``chainage_end_m`` = its last grid point + one step, so that its length is
  its number of grid points x step (as a section's coverage counts them).
- ``reason``, from what the profile itself shows (the estimator's masks are
  not written out one by one), first that applies:

  ``low_speed``
      the train ran below the estimate's ``min_speed_mps`` somewhere in the
      stretch: a stop or a crawl, with the filters' restart beside it;
  ``run_edge``
      the stretch holds the first or last grid point of the run: the filters
      starting and ending, the model settling from its start;
  ``gap``
      everything else: a dropout in the recording (longer than the
      estimate's ``max_gap_s``), the model's settling after it
      (``gap_settle_s``) and the band-pass's reach beside it.

- ``searched_pct``: the share of the stretch where the estimator's own level
  was kept (``masked_estimate_mm`` of the profile) and searched for
  candidate defects (:func:`estimator.defects.detect_defects`); 0 where the
  profile has none (a streaming run, an older profile).

Examples
--------
>>> import numpy as np
>>> x = 0.25 * np.arange(800)
>>> valid = np.ones(800, bool); valid[:40] = False; valid[400:480] = False
>>> speed = np.full(800, 40.0)
>>> u = unassessed_stretches(x, valid, speed, min_speed_mps=12.5)
>>> u.chainage_start_m.tolist(), u.chainage_end_m.tolist(), u.reason
([0.0, 100.0], [10.0, 120.0], ['run_edge', 'gap'])
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Literal

import numpy as np

from estimator.gaps import nan_runs
from schemas.errors import ParameterError

if TYPE_CHECKING:
    import pyarrow as pa

__all__ = ["REASONS", "Reason", "Unassessed", "unassessed_stretches"]

Reason = Literal["low_speed", "run_edge", "gap"]
REASONS: tuple[Reason, ...] = ("low_speed", "run_edge", "gap")


@dataclass(frozen=True)
class Unassessed:
    """The masked stretches of one profile, in increasing chainage; arrays shape (k,)."""

    chainage_start_m: np.ndarray
    chainage_end_m: np.ndarray
    reason: list[Reason]
    min_speed_kmh: np.ndarray  # the lowest measured speed in the stretch (NaN: none measured)
    searched_pct: np.ndarray
    step_m: float

    def __len__(self) -> int:
        return int(self.chainage_start_m.size)

    @property
    def length_m(self) -> np.ndarray:
        return self.chainage_end_m - self.chainage_start_m

    def reason_near(self, start_m: float, end_m: float) -> Reason | None:
        """The reason of the stretch that ``[start_m, end_m]`` overlaps or touches
        (within one grid step); the first, in chainage, where several do; None: none."""
        if not len(self):
            return None
        tol = 1.001 * self.step_m
        hit = (self.chainage_start_m <= end_m + tol) & (self.chainage_end_m >= start_m - tol)
        i = np.flatnonzero(hit)
        return self.reason[int(i[0])] if i.size else None

    def reasons_in(self, start_m: float, end_m: float) -> list[Reason]:
        """The reasons, each once in :data:`REASONS` order, of the stretches overlapping ``[start_m, end_m)``."""
        hit = (self.chainage_start_m < end_m) & (self.chainage_end_m > start_m)
        have = {self.reason[int(i)] for i in np.flatnonzero(hit)}
        return [r for r in REASONS if r in have]

    def to_arrow(self) -> pa.Table:
        """The stretches as an Arrow table (schema ``schemas.dataset.UNASSESSED_FIELDS``; NaN -> NULL)."""
        from schemas.dataset import UNASSESSED_FIELDS, table_from_columns

        cols = {
            "chainage_start_m": self.chainage_start_m,
            "chainage_end_m": self.chainage_end_m,
            "length_m": self.length_m,
            "reason": list(self.reason),
            "min_speed_kmh": self.min_speed_kmh,
            "searched_pct": self.searched_pct,
        }
        return table_from_columns(cols, UNASSESSED_FIELDS)


def unassessed_stretches(
    chainage_m: np.ndarray,
    valid: np.ndarray,
    speed_mps: np.ndarray,
    *,
    min_speed_mps: float,
    level_mm: np.ndarray | None = None,
    masked_level_mm: np.ndarray | None = None,
) -> Unassessed:
    """The masked stretches of a profile (see the module docstring).

    Parameters
    ----------
    chainage_m : increasing uniform grid [m], shape (n,)
    valid : True where the estimate is valid, shape (n,)
    speed_mps : measured train speed [m/s], shape (n,) (NaN allowed)
    min_speed_mps : the estimate's lowest speed (its ``min_speed_mps`` parameter) [m/s]
    level_mm : the estimate, shape (n,); where given, a NaN counts as not valid
    masked_level_mm : the estimator's level where masked (the profile's
        ``masked_estimate_mm``), shape (n,), or None
    """
    x = np.asarray(chainage_m, dtype=np.float64)
    ok = np.asarray(valid, dtype=bool)
    speed = np.asarray(speed_mps, dtype=np.float64)
    if x.ndim != 1 or not (x.shape == ok.shape == speed.shape):
        raise ParameterError(
            f"chainage {x.shape}, valid {ok.shape}, speed {speed.shape} must be 1-D of equal length"
        )
    for name, a in (("level", level_mm), ("masked level", masked_level_mm)):
        if a is not None and np.shape(a) != x.shape:
            raise ParameterError(f"{name} {np.shape(a)} must have the shape of chainage {x.shape}")
    if not min_speed_mps >= 0:
        raise ParameterError(f"min_speed_mps {min_speed_mps!r} must be >= 0")
    if level_mm is not None:
        ok = ok & np.isfinite(np.asarray(level_mm, dtype=np.float64))
    n = x.size
    steps = np.diff(x)
    if n >= 2 and np.any(steps <= 0):
        raise ParameterError("chainage must increase (the profile grid is in increasing chainage)")
    step = float(np.median(steps)) if n >= 2 else 0.25
    searched = (
        np.zeros(n, bool) if masked_level_mm is None else np.isfinite(np.asarray(masked_level_mm, np.float64))
    )
    runs = nan_runs(~ok) if n else np.zeros((0, 2), np.int64)
    starts, ends, reasons, vmin, spct = [], [], [], [], []
    for i0, i1 in runs:
        i0, i1 = int(i0), int(i1)
        s = speed[i0:i1]
        fin = s[np.isfinite(s)]
        reason: Reason
        if fin.size and float(fin.min()) < min_speed_mps:
            reason = "low_speed"
        elif i0 == 0 or i1 == n:
            reason = "run_edge"
        else:
            reason = "gap"
        starts.append(float(x[i0]))
        ends.append(float(x[i1 - 1]) + step)
        reasons.append(reason)
        vmin.append(3.6 * float(fin.min()) if fin.size else np.nan)
        spct.append(100.0 * float(searched[i0:i1].mean()))
    return Unassessed(
        np.array(starts, dtype=np.float64),
        np.array(ends, dtype=np.float64),
        reasons,
        np.array(vmin, dtype=np.float64),
        np.array(spct, dtype=np.float64),
        step,
    )
