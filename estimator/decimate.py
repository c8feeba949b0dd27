"""Decimation for display: fewer samples of a time-domain channel, with an
anti-alias low-pass first, so that a plot (a replay, an MCAP topic for
Foxglove) shows the signal's content up to the new Nyquist band instead of
aliases of what lies above it.

The low-pass is an 8th-order Butterworth (second-order sections) at
``CUTOFF_SHARE`` of the output rate: zero-phase (forward-backward) offline,
causal with carried state for a stream.  A NaN dropout stays visible: every
output sample whose anti-alias window touches a NaN input is NaN (the
filter itself runs on the dropout bridged linearly, so that it does not
spread NaN over the whole series).

Examples
--------
>>> import numpy as np
>>> fs = 1000.0
>>> t = np.arange(10_000) / fs
>>> x = np.sin(2 * np.pi * 2 * t) + np.sin(2 * np.pi * 300 * t)   # 300 Hz would alias to 0 Hz at 100 Hz
>>> d = decimate_for_display(x[None, :], fs, 100.0)
>>> d.factor, d.rate_hz, d.values.shape
(10, 100.0, (1, 1000))
>>> bool(np.max(np.abs(d.values[0, 50:-50] - np.sin(2 * np.pi * 2 * t[::10][50:-50]))) < 0.01)
True
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.signal

from estimator.gaps import bridge
from schemas.errors import ParameterError

__all__ = ["CUTOFF_SHARE", "Decimated", "StreamingDecimator", "decimate_for_display", "decimation_factor"]

CUTOFF_SHARE = 0.4  # low-pass corner / output rate (0.5 would be the new Nyquist frequency)
ORDER = 8


@dataclass(frozen=True)
class Decimated:
    """``values`` (k, m): every ``factor``-th input sample after the low-pass;
    ``index`` (m,): which input samples they are."""

    values: np.ndarray
    index: np.ndarray
    factor: int
    rate_hz: float
    cutoff_hz: float | None  # None: not filtered (factor 1)

    def describe(self) -> str:
        """One line for a legend or a document: what was done to the samples."""
        if self.cutoff_hz is None:
            return f"native rate {self.rate_hz:g} Hz"
        return (
            f"decimated x{self.factor} to {self.rate_hz:g} Hz after an anti-alias low-pass "
            f"(Butterworth order {ORDER}, {self.cutoff_hz:g} Hz, zero-phase)"
        )


def decimation_factor(fs_hz: float, target_hz: float) -> int:
    """The integer factor that brings ``fs_hz`` down to at most ``target_hz`` (1: keep)."""
    if not (fs_hz > 0 and target_hz > 0):
        raise ParameterError(f"rates must be > 0 (input {fs_hz!r} Hz, target {target_hz!r} Hz)")
    return max(int(np.ceil(fs_hz / target_hz - 1e-9)), 1)


def _sos(fs_hz: float, factor: int) -> tuple[np.ndarray, float]:
    cutoff = CUTOFF_SHARE * fs_hz / factor
    return scipy.signal.butter(ORDER, cutoff, fs=fs_hz, output="sos"), cutoff


def decimate_for_display(values: np.ndarray, fs_hz: float, target_hz: float) -> Decimated:
    """Zero-phase anti-alias low-pass and decimation of ``values`` (k, n) sampled at ``fs_hz``.

    The output rate is ``fs_hz / factor`` <= ``target_hz``; with factor 1 the
    samples are returned unfiltered.
    """
    v = np.atleast_2d(np.asarray(values, dtype=np.float64))
    q = decimation_factor(fs_hz, target_hz)
    n = v.shape[1]
    index = np.arange(0, n, q)
    if q == 1:
        return Decimated(v.copy(), index, 1, float(fs_hz), None)
    sos, cutoff = _sos(fs_hz, q)
    # the filter's impulse response is ~ a few periods of the corner: that far around a NaN is NaN
    reach = int(np.ceil(2.0 * fs_hz / cutoff))
    out = np.empty((v.shape[0], index.size))
    for j in range(v.shape[0]):
        filled, _ = bridge(v[j], max_gap=0)
        bad = ~np.isfinite(v[j])
        if bad.all():
            out[j] = np.nan
            continue
        padlen = min(3 * sos.shape[0] * 2, n - 1)
        y = scipy.signal.sosfiltfilt(sos, filled, padlen=padlen) if n > 1 else filled
        if bad.any():
            near = np.convolve(bad.astype(np.float64), np.ones(2 * reach + 1), mode="same") > 0
            y = np.where(near, np.nan, y)
        out[j] = y[index]
    return Decimated(out, index, q, float(fs_hz) / q, float(cutoff))


class StreamingDecimator:
    """The causal twin of :func:`decimate_for_display` for a stream: the same
    low-pass run forward only (state carried between chunks), then every
    ``factor``-th sample of the stream.  A NaN input is held at the last
    value for the filter, and the output is NaN until the filter has settled
    (``settle`` samples) after it."""

    def __init__(self, n_channels: int, fs_hz: float, target_hz: float) -> None:
        self.factor = decimation_factor(fs_hz, target_hz)
        self.rate_hz = float(fs_hz) / self.factor
        self.sos: np.ndarray | None = None
        self.cutoff_hz: float | None = None
        if self.factor > 1:
            self.sos, self.cutoff_hz = _sos(fs_hz, self.factor)
        self._z: np.ndarray | None = (
            None if self.sos is None else np.zeros((n_channels, self.sos.shape[0], 2))
        )
        self._hold = np.full(n_channels, np.nan)
        self._since_bad = np.full(n_channels, 10**9)
        self._settle = 0 if self.cutoff_hz is None else int(np.ceil(2.0 * fs_hz / self.cutoff_hz))
        self._phase = 0  # input samples to skip before the next kept one
        self.n_in = 0

    def push(self, values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """One chunk (k, n) -> (kept input indices in this chunk (m,), values (k, m))."""
        v = np.atleast_2d(np.asarray(values, dtype=np.float64))
        n = v.shape[1]
        keep = np.arange(self._phase, n, self.factor)
        self._phase = (self._phase - n) % self.factor
        self.n_in += n
        if self.sos is None:
            return keep, v[:, keep]
        out = np.empty((v.shape[0], keep.size))
        for j in range(v.shape[0]):
            x = v[j].copy()
            bad = ~np.isfinite(x)
            if bad.any():
                idx = np.where(bad, -1, np.arange(n))
                np.maximum.accumulate(idx, out=idx)
                start = self._hold[j] if np.isfinite(self._hold[j]) else 0.0
                x = np.where(idx < 0, start, x[np.maximum(idx, 0)])
            if self._z is not None and not self._z[j].any() and np.isfinite(x[0]):
                self._z[j] = scipy.signal.sosfilt_zi(self.sos) * x[0]
            assert self._z is not None
            y, self._z[j] = scipy.signal.sosfilt(self.sos, x, zi=self._z[j])
            last_bad = np.where(bad, np.arange(n), -(10**9))
            np.maximum.accumulate(last_bad, out=last_bad)
            since = np.where(last_bad >= 0, np.arange(n) - last_bad, self._since_bad[j] + 1 + np.arange(n))
            y = np.where(since <= self._settle, np.nan, y)
            self._since_bad[j] = int(since[-1])
            self._hold[j] = x[-1]
            out[j] = y[keep]
        return keep, out
