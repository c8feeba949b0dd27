"""NaN dropouts: bridge the short ones, report the long ones."""

from __future__ import annotations

import numpy as np


def nan_runs(bad: np.ndarray) -> np.ndarray:
    """Start/stop index pairs (shape (k, 2), stop exclusive) of True runs in ``bad``."""
    b = np.concatenate([[False], bad.astype(bool), [False]])
    d = np.diff(b.astype(np.int8))
    return np.column_stack([np.flatnonzero(d == 1), np.flatnonzero(d == -1)])


def bridge(values: np.ndarray, max_gap: int) -> tuple[np.ndarray, np.ndarray]:
    """Linearly interpolate every NaN run; return (filled, long_gap_mask).

    ``long_gap_mask`` is True on runs longer than ``max_gap`` samples: those
    are filled too (so that filters can run) but must be masked afterwards.
    """
    v = np.asarray(values, dtype=np.float64)
    bad = ~np.isfinite(v)
    long_mask = np.zeros(v.shape, dtype=bool)
    if not bad.any():
        return v, long_mask
    good = np.flatnonzero(~bad)
    if good.size == 0:
        return np.zeros_like(v), np.ones(v.shape, dtype=bool)
    filled = v.copy()
    filled[bad] = np.interp(np.flatnonzero(bad), good, v[good])
    for start, stop in nan_runs(bad):
        if stop - start > max_gap:
            long_mask[start:stop] = True
    return filled, long_mask
