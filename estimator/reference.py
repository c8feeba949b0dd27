"""The optical reference (the TRV's track-geometry system) as the estimate sees it."""

from __future__ import annotations

import numpy as np

from estimator.bands import Band, bandpass
from estimator.gaps import bridge
from estimator.gridding import to_grid


def reference_level(left_mm: np.ndarray, right_mm: np.ndarray) -> np.ndarray:
    """The mean longitudinal level (L + R) / 2 [mm]: what the summed wheel
    forces of both rails measure (METHOD.md)."""
    return 0.5 * (np.asarray(left_mm, dtype=np.float64) + np.asarray(right_mm, dtype=np.float64))


def filter_reference(
    ref_chainage_m: np.ndarray,
    level_mm: np.ndarray,
    grid_m: np.ndarray,
    band: Band,
    step_m: float,
    *,
    zero_phase: bool = True,
    direction: str = "increasing",
) -> np.ndarray:
    """The reference longitudinal level (shape (m,)) on ``grid_m``, band-passed as the estimate.

    ``zero_phase=False`` filters causally in the travel ``direction``, as a
    streaming estimate is (the paper filters both the same way)."""
    on_grid = to_grid(np.asarray(ref_chainage_m, float), np.asarray(level_mm, float), grid_m)
    have = np.isfinite(on_grid)
    if have.sum() < 2:
        return np.full(grid_m.shape, np.nan)
    filled, _ = bridge(on_grid, on_grid.size)
    if zero_phase:
        out = bandpass(band, step_m).apply(filled, zero_phase=True)
    else:
        order = slice(None) if direction == "increasing" else slice(None, None, -1)
        out = bandpass(band, step_m).apply(filled[order], zero_phase=False)[order]
    return np.where(have, out, np.nan)
