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
    p = a.size
    z = np.concatenate([before[-p:], np.zeros(n_missing), after[:p]])
    missing = np.zeros(z.size, bool)
    missing[p : p + n_missing] = True
    return lsar_fill_masked(z, missing, a)


def lsar_fill_masked(z: np.ndarray, missing: np.ndarray, a: np.ndarray) -> np.ndarray:
    """:func:`lsar_fill` for any pattern of missing samples: the values of
    ``z`` (m,) where ``missing`` (m,) is True, all of them unknowns of one
    least-squares problem over every AR(``a``) prediction error that
    involves one of them, the known samples (also those between two missing
    runs) as constraints.  A cluster of dropouts with a few samples between
    them is filled as one: each run alone would see almost no context."""
    p = a.size
    idx = np.flatnonzero(missing)
    lo, hi = max(int(idx[0]) - p, 0), min(int(idx[-1]) + p + 1, z.size)
    z, missing = z[lo:hi], missing[lo:hi]
    # prediction errors e_t = z_t - sum_k a_k z_{t-1-k} for every t whose window holds an unknown
    t = np.arange(p, z.size)
    big = np.zeros((t.size, z.size))
    r = np.arange(t.size)
    big[r, t] = 1.0
    for k in range(p):
        big[r, t - 1 - k] = -a[k]
    rows = big[:, missing].any(axis=1)
    big = big[rows]
    known = ~missing
    rhs = -(big[:, known] @ z[known])
    return np.linalg.lstsq(big[:, missing], rhs, rcond=None)[0]


def gap_clusters(runs: np.ndarray, max_gap: int, min_context: int) -> list[tuple[int, int]]:
    """Index ranges [i, j] (inclusive) of the NaN runs ``runs`` (k, 2) that are
    filled together: consecutive bridgeable runs (at most ``max_gap``
    samples each) with fewer than ``min_context`` finite samples between
    them.  Longer runs belong to no cluster."""
    out: list[tuple[int, int]] = []
    short = (runs[:, 1] - runs[:, 0]) <= max_gap
    i = 0
    while i < len(runs):
        if not short[i]:
            i += 1
            continue
        j = i
        while j + 1 < len(runs) and short[j + 1] and runs[j + 1, 0] - runs[j, 1] < min_context:
            j += 1
        out.append((i, j))
        i = j + 1
    return out


def fill_gaps(
    values: np.ndarray, max_gap: int, order: int, context: int, *, joint: bool = True
) -> tuple[np.ndarray, np.ndarray]:
    """:func:`bridge`, but NaN runs up to ``max_gap`` samples are filled by
    least-squares autoregressive interpolation (:func:`lsar_fill_masked`) with
    an AR(``order``) fitted on up to ``context`` finite samples each side
    (after removing a straight line through them), so that the fill carries
    on the signal's oscillations instead of cutting them with a straight line
    (the model double-integrates what the fill gets wrong).

    ``joint``: runs closer together than ``2 order`` samples (too little
    context between them for a fill of their own, :func:`gap_clusters`) are
    filled as one problem: the samples between them are constraints, the
    context is what lies around the whole cluster (on world B's forces a
    35 + 31 ms pair 6 ms apart is filled to a relative rms error of ~0.4,
    as a single 35 ms dropout, against ~1.1 one by one, where each run has
    too little context and keeps the straight line; docs/accuracy-log.md "Restarts");
    ``joint=False``: every run on its own (the behaviour before).

    Longer runs, or clusters with too little finite context around them,
    keep the linear fill; returns (filled, long_gap_mask) as :func:`bridge`."""
    filled, long_mask = bridge(values, max_gap)
    bad = ~np.isfinite(np.asarray(values, dtype=np.float64))
    if order <= 0 or not bad.any():
        return filled, long_mask
    runs = nan_runs(bad)
    n = bad.size
    if joint:
        clusters = gap_clusters(runs, max_gap, 2 * order)
    else:
        clusters = [(i, i) for i in range(len(runs)) if runs[i, 1] - runs[i, 0] <= max_gap]
    for i, j in clusters:
        start, stop = int(runs[i, 0]), int(runs[j, 1])
        lo = max(start - context, runs[i - 1][1] if i > 0 else 0)
        hi = min(stop + context, runs[j + 1][0] if j + 1 < len(runs) else n)
        if start - lo < 2 * order or hi - stop < 2 * order:
            continue
        miss = bad[lo:hi]
        t = np.arange(lo, hi)
        seg = filled[lo:hi]
        slope, icpt = np.polyfit(t[~miss], seg[~miss], 1)
        res = seg - (slope * t + icpt)
        pieces = [res[a:b] for a, b in nan_runs(~miss)]  # the finite stretches around and between
        a = ar_fit(pieces, order)
        res[miss] = lsar_fill_masked(res, miss, a)
        filled[lo:hi] = np.where(miss, res + slope * t + icpt, seg)
    return filled, long_mask


def fill_reach(order: int, context: int) -> int:
    """How far [samples] :func:`fill_gaps` reads on either side of a NaN run
    of at most ``max_gap`` samples to fill it: its value depends only on the
    samples within this many of the run (the AR context each side, cut at the
    neighbouring runs; a straight line reads the one finite sample each side).
    A caller that fills a stream window by window
    (:class:`estimator.causal_gaps.DropoutFill`) holds a short run back until it
    has this many samples after it, and keeps at least twice this (plus
    the longest short run) before it; the result is then :func:`fill_gaps` on the whole
    record.  Keep it in step with :func:`fill_gaps` (tests/test_streaming_gaps.py
    checks the two agree)."""
    return max(context if order > 0 else 1, 1)
