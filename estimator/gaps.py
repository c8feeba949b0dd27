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


def ar_fit(segments: list[np.ndarray], order: int, ridge: float = 1e-6) -> np.ndarray:
    """Autoregressive coefficients a (order,) with x[t] ~ sum_k a[k] x[t-1-k],
    least squares over every full window of every segment (covariance method),
    a little ridge for conditioning."""
    rows, rhs = [], []
    for s in segments:
        if s.size <= order:
            continue
        w = np.lib.stride_tricks.sliding_window_view(s, order + 1)
        rows.append(w[:, -2::-1])
        rhs.append(w[:, -1])
    if not rows:
        return np.zeros(order)
    x, y = np.vstack(rows), np.concatenate(rhs)
    g = x.T @ x
    g[np.diag_indices_from(g)] += ridge * (np.trace(g) / order + 1e-300)
    return np.linalg.solve(g, x.T @ y)


def lsar_fill(before: np.ndarray, n_missing: int, after: np.ndarray, a: np.ndarray) -> np.ndarray:
    """The ``n_missing`` samples between ``before`` and ``after`` that minimise
    the AR(``a``) prediction error over every equation they enter (Janssen's
    least-squares AR interpolation); ``before`` and ``after`` hold at least
    ``a.size`` samples each."""
    p, m = a.size, n_missing
    z = np.concatenate([before[-p:], np.zeros(m), after[:p]])
    # prediction errors e_t = z_t - sum_k a_k z_{t-1-k} for t = p .. p + m + p - 1
    n_eq = m + p
    big = np.zeros((n_eq, z.size))
    r = np.arange(n_eq)
    big[r, r + p] = 1.0
    for k in range(p):
        big[r, r + p - 1 - k] = -a[k]
    unknown = slice(p, p + m)
    au = big[:, unknown]
    rhs = -(big[:, :p] @ z[:p] + big[:, p + m :] @ z[p + m :])
    return np.linalg.lstsq(au, rhs, rcond=None)[0]


def fill_gaps(values: np.ndarray, max_gap: int, order: int, context: int) -> tuple[np.ndarray, np.ndarray]:
    """:func:`bridge`, but NaN runs up to ``max_gap`` samples are filled by
    least-squares autoregressive interpolation (:func:`lsar_fill`) with an
    AR(``order``) fitted on up to ``context`` finite samples each side (after
    removing a straight line through them), so that the fill carries on the
    signal's oscillations instead of cutting them with a straight line (the
    model double-integrates what the fill gets wrong).  Longer runs, or runs
    with too little finite context, keep the linear fill; returns (filled,
    long_gap_mask) as :func:`bridge`."""
    filled, long_mask = bridge(values, max_gap)
    bad = ~np.isfinite(np.asarray(values, dtype=np.float64))
    if order <= 0 or not bad.any():
        return filled, long_mask
    runs = nan_runs(bad)
    n = bad.size
    for i, (start, stop) in enumerate(runs):
        if stop - start > max_gap:
            continue
        lo = max(start - context, runs[i - 1][1] if i > 0 else 0)
        hi = min(stop + context, runs[i + 1][0] if i + 1 < len(runs) else n)
        if start - lo < 2 * order or hi - stop < 2 * order:
            continue
        xb, xa = filled[lo:start], filled[stop:hi]
        tb, ta = np.arange(lo, start), np.arange(stop, hi)
        slope, icpt = np.polyfit(np.concatenate([tb, ta]), np.concatenate([xb, xa]), 1)
        rb, ra = xb - (slope * tb + icpt), xa - (slope * ta + icpt)
        a = ar_fit([rb, ra], order)
        gap = lsar_fill(rb, stop - start, ra, a)
        filled[start:stop] = gap + slope * np.arange(start, stop) + icpt
    return filled, long_mask


def fill_reach(order: int, context: int) -> int:
    """How far [samples] :func:`fill_gaps` reads on either side of a NaN run
    of at most ``max_gap`` samples to fill it: its value depends only on the
    samples within this many of the run (the AR context each side, cut at the
    neighbouring runs; a straight line reads the one finite sample each side).
    A caller that fills a stream window by window
    (:class:`estimator.streaming.DropoutFill`) holds a short run back until it
    has this many samples after it, and keeps at least twice this (plus
    the longest short run) before it; the result is then :func:`fill_gaps` on the whole
    record.  Keep it in step with :func:`fill_gaps` (tests/test_streaming_gaps.py
    checks the two agree)."""
    return max(context if order > 0 else 1, 1)
