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
    runs = nan_runs(bad)
    if runs[0, 0] == 0 and runs[0, 1] == v.size:
        return np.zeros_like(v), np.ones(v.shape, dtype=bool)
    # np.interp over the finite samples that bound a run: the same result as over
    # every finite sample (the same bracketing pair), without the index of each
    # (memory: two arrays as long as the recording on a long run)
    edges = np.concatenate([runs[:, 0] - 1, runs[:, 1]])
    edges = np.unique(edges[(edges >= 0) & (edges < v.size)])
    filled = v.copy()
    filled[bad] = np.interp(np.flatnonzero(bad), edges, v[edges])
    for start, stop in runs:
        if stop - start > max_gap:
            long_mask[start:stop] = True
    return filled, long_mask
