"""Dropouts and restarts of the causal paths (the stream and the batch causal
run): short force dropouts filled as the batch fills them, in a stream with
a bounded look-ahead (:class:`DropoutFill`) or on a whole record
(:func:`fill_dropouts`); long ones held and masked with the model's
settling after them and after the start (:func:`causal_restarts`)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from estimator.gaps import fill_gaps, fill_reach, nan_runs
from estimator.inputs import band_low_hz, extend_forward, gap_fill_orders, model_settle_s, restart_mask
from estimator.models import VehicleParams
from estimator.models.base import ModelSpec
from estimator.profile import EstimateConfig

CAUSAL_SETTLE_SHARE = 0.01  # the causal paths settle to 1 % (see causal_settle_s)


@dataclass(frozen=True)
class Released:
    """Samples :class:`DropoutFill` let through, in order: u (n_in, k), the rest (k,)."""

    u: np.ndarray  # filled model inputs [N] (no NaN)
    long: np.ndarray  # in a long dropout (some row): masked
    time_ns: np.ndarray
    distance_m: np.ndarray
    speed_mps: np.ndarray | None
    held: np.ndarray  # samples that had to arrive after each before it could go (the look-ahead)


class DropoutFill:
    """Force dropouts (NaN) filled in a stream as the batch fills them, with a
    bounded look-ahead; the chunked twin of :func:`fill_dropouts`.

    Samples go through in order, each once its value is final: a finite one
    at once; a short dropout (at most ``max_gap_s``) once
    :func:`estimator.gaps.fill_reach` samples after it have arrived, then
    filled by :func:`estimator.gaps.fill_gaps` over a window holding that
    much either side of it (which is fill_gaps on the whole record, up to
    rounding), and a run that close to the next filled one waits for that
    one too (they may be filled together: fill_gaps's clusters); a long one
    as soon as it is known long (``max_gap_s`` and one
    sample in), held at the last value (it is masked, and a stream cannot
    wait for its end).  A dropout at the stream's very start waits for the
    row's first finite sample and its reach (fill_gaps gives it that value).
    So after the stream's start the look-ahead is at most :attr:`bound`
    samples (0.55 s at the defaults) after an isolated dropout, until the
    last one's reach after a cluster, and none away from dropouts.  What
    goes through depends on the samples only; when it goes, on the chunking."""

    def __init__(self, config: EstimateConfig, fs_hz: float, n_in: int) -> None:
        self.max_gap = int(round(config.max_gap_s * fs_hz))
        self.order, self.context = gap_fill_orders(config, fs_hz)
        self.reach = fill_reach(self.order, self.context)
        self.bound = self.max_gap + self.reach if self.max_gap else 0  # the longest wait, isolated dropout
        self.keep = 2 * self.reach + self.max_gap + 1  # samples kept before the first pending one
        self.buf = np.zeros((n_in, 0))  # raw inputs from absolute sample w0: history, then pending
        self.w0 = 0
        self.r = 0  # absolute index of the first sample not let through
        self.time = np.zeros(0, np.int64)  # pending samples' time, distance, speed
        self.dist = np.zeros(0)
        self.speed: np.ndarray | None = None
        self.hold = np.zeros(n_in)  # the last value let through, per row
        self.ready = 0  # absolute: the samples every one let through so far needed
        self.started = np.zeros(n_in, bool)  # a finite value seen in the row

    def push(
        self, u: np.ndarray, time_ns: np.ndarray, distance_m: np.ndarray, speed_mps: np.ndarray | None
    ) -> Released:
        """u (n_in, n) measured model inputs (NaN = dropout), the rest (n,); the samples now final."""
        self.buf = np.hstack([self.buf, u])
        self.time = np.concatenate([self.time, time_ns])
        self.dist = np.concatenate([self.dist, distance_m])
        if speed_mps is not None:
            sp = np.asarray(speed_mps, dtype=np.float64)
            self.speed = sp.copy() if self.speed is None else np.concatenate([self.speed, sp])
        self.started |= np.isfinite(u).any(axis=1)
        return self._release(final=False)

    def finish(self) -> Released:
        """Every sample still held back: the stream ends, so is every fill."""
        return self._release(final=True)

    def _release(self, final: bool) -> Released:
        n, p = self.buf.shape[1], self.r - self.w0
        if not (final or self.started.all()):  # a row has no value yet: its lead waits for one
            return self._let_through(p, np.zeros(0, np.int64), np.zeros(0, bool), np.zeros((0, 0), bool))
        # each row's NaN runs from the first pending sample: (start, stop, kind)
        rows: list[list[tuple[int, int, str]]] = []
        for x in self.buf:
            bad = ~np.isfinite(x[p:])
            runs: list[tuple[int, int, str]] = []
            for a, b in nan_runs(bad) + p if bad.any() else ():
                if a == p and p > 0 and not np.isfinite(x[p - 1]):
                    runs.append((a, b, "held"))  # the rest of a long run let through so far
                elif b - a > self.max_gap and a + self.w0 > 0:
                    runs.append((a, b, "long"))  # known long once max_gap + 1 samples are in
                else:  # short, or the stream's lead: fill_gaps's value, final once its reach is in
                    runs.append((a, b, "fill"))
            rows.append(runs)
        end = n
        run_need: list[dict[int, int]] = []  # per row: start of a filled run -> the sample it waits for
        for runs in rows:
            waits: dict[int, int] = {}
            after, after_need = n + self.reach, 0  # the next filled run: its start, what it waits for
            for a, b, kind in reversed(runs):
                if kind != "fill":  # held and long runs are final (they only bound a fill's context)
                    continue
                # final once its reach is in and every filled run starting within it is final
                # (runs that close are filled together: gaps.fill_gaps's clusters)
                ok = final or (b < n and n >= b + self.reach and after >= b + self.reach)
                waits[a] = max(min(b + self.reach, n), after_need if after < b + self.reach else 0)
                if not ok:
                    end = min(end, a)
                after, after_need = (a, waits[a]) if ok else (a, n + self.reach)
            run_need.append(waits)
        moved = True
        while moved:  # never let part of a filled run through (the rest would look like a long one)
            moved = False
            for runs in rows:
                for a, b, kind in runs:
                    if kind == "fill" and a < end < b:
                        end, moved = a, True
        need = np.arange(p + 1, end + 1)  # window index + 1 that each sample waits for
        hold = np.zeros((self.buf.shape[0], end - p), bool)  # long runs, held at the last value
        long = np.zeros(end - p, bool)
        for j, runs in enumerate(rows):
            for a, b, kind in runs:
                if a >= end:
                    break
                i, k = a - p, min(b, end) - p
                if kind == "fill":
                    need[i:k] = run_need[j][a]
                    long[i:k] |= b - a > self.max_gap  # the stream's lead, long: masked, not held
                    continue
                if kind == "long":
                    need[i:k] = np.maximum(need[i:k], a + self.max_gap + 1)
                long[i:k] = True
                hold[j, i:k] = True
        return self._let_through(end, need, long, hold)

    def _let_through(self, end: int, need: np.ndarray, long: np.ndarray, hold: np.ndarray) -> Released:
        p = self.r - self.w0
        k = max(end - p, 0)
        seg = self.buf[:, p : p + k].copy()
        for j in np.flatnonzero(~np.isfinite(seg).all(axis=1)):
            v = seg[j]
            if (~np.isfinite(v) & ~hold[j, :k]).any():  # a run to fill: fill_gaps over the window
                v = fill_gaps(self.buf[j], self.max_gap, self.order, self.context)[0][p : p + k]
            seg[j] = hold_nan(np.where(hold[j, :k], np.nan, v)[None, :], self.hold[j : j + 1])[0]
        if k:
            self.hold = seg[:, -1].copy()
        ready = np.maximum.accumulate(np.maximum(need[:k], self.ready - self.w0))
        held = ready - np.arange(p + 1, p + k + 1)
        if k:
            self.ready = int(ready[-1]) + self.w0
        out = Released(
            seg,
            long[:k],
            self.time[:k],
            self.dist[:k],
            None if self.speed is None else self.speed[:k],
            held,
        )
        self.time, self.dist = self.time[k:], self.dist[k:]
        self.speed = None if self.speed is None else self.speed[k:]
        self.r += k
        drop = max(self.r - self.keep - self.w0, 0)
        if drop:
            self.buf = self.buf[:, drop:]
            self.w0 += drop
        return out


def fill_dropouts(u: np.ndarray, config: EstimateConfig, fs_hz: float) -> tuple[np.ndarray, np.ndarray]:
    """The dropouts of a whole record filled as :class:`DropoutFill` fills
    them in a stream: u (n_in, n) measured model inputs (NaN = dropout) ->
    (filled (n_in, n), long (n,): in a long dropout of some row, masked).
    :func:`estimator.gaps.fill_gaps` per row, then the long runs held at the
    value before them (a run at the record's start keeps fill_gaps's value)."""
    max_gap = int(round(config.max_gap_s * fs_hz))
    order, context = gap_fill_orders(config, fs_hz)
    out = np.empty(u.shape)
    long = np.zeros(u.shape[1], bool)
    for j, x in enumerate(u):
        filled, lg = fill_gaps(x, max_gap, order, context)
        held = lg & (np.cumsum(np.isfinite(x)) > 0)
        if held.any():
            filled = hold_nan(np.where(held, np.nan, filled)[None, :], np.zeros(1))[0]
        out[j] = filled
        long |= lg
    return out, long


def hold_nan(u: np.ndarray, hold: np.ndarray) -> np.ndarray:
    """Replace NaN by the last finite value along axis 1 (``hold`` before the first)."""
    out = u.copy()
    for j in range(u.shape[0]):
        x = out[j]
        bad = ~np.isfinite(x)
        if not bad.any():
            continue
        idx = np.where(bad, 0, np.arange(x.size))
        np.maximum.accumulate(idx, out=idx)
        filled = x[idx]
        lead = np.cumsum(~bad) == 0
        filled[lead] = hold[j]
        out[j] = filled
    return out


def causal_settle_s(config: EstimateConfig, spec: ModelSpec, params: VehicleParams, fs_hz: float) -> float:
    """How long [s] the causal paths (streaming and the batch causal one) mask
    after each long dropout and after the start: with ``config.gap_settle``
    "model" the model's own settling time (:func:`estimator.inputs.model_settle_s`)
    to 1 % of a wrong start, else ``config.gap_settle_s``.  Not to the batch's
    ``config.settle_share`` (10 %): the batch also masks the band-pass's reach
    beside every masked stretch, which a causal filter cannot look ahead for;
    settled to 10 % the first valid streaming bins after a start carry 16.6 %
    of the signal's rms against a stream already running (4.2 % at 1 %,
    tests/test_streaming_gaps.py)."""
    if config.gap_settle == "model":
        return model_settle_s(
            spec, params, fs_hz, config.highpass_hz, band_low_hz(config), CAUSAL_SETTLE_SHARE
        )
    return config.gap_settle_s


def settle_note(config: EstimateConfig, seconds: float) -> str:
    """What the causal paths masked for the model's settling, for a profile's notes."""
    if config.gap_settle == "model":
        return f"masked {seconds:.2f} s after each long dropout and the start (the model's settling)"
    return f"masked gap_settle_s {seconds:.2f} s after each long dropout and the start"


def causal_restarts(
    long: np.ndarray,
    distance_m: np.ndarray,
    spec: ModelSpec,
    params: VehicleParams,
    config: EstimateConfig,
    fs_hz: float,
    n_meas: int,
) -> np.ndarray:
    """The causal path's mask of a whole record for its model restarts: the
    long dropouts ``long`` (n,), the start, and :func:`causal_settle_s` after each
    (with "model": also where the look-back meets them,
    :func:`estimator.inputs.restart_mask`); what :class:`StreamingEstimator`
    masks chunk by chunk.  ``distance_m`` (n,) the odometry the model's
    look-back uses, ``n_meas`` the rows of the measured inputs."""
    n = int(round(causal_settle_s(config, spec, params, fs_hz) * fs_hz))
    if config.gap_settle == "model":
        return restart_mask(long, distance_m, spec, params, n, n_meas)
    return extend_forward(long, n, -1)
