"""Filter designs made once: the held-back stream (:mod:`estimator.lookahead`)
runs the batch chain on a window every 3 s, and each asked scipy again for
the same few Butterworth sections and their steady-state starts (a third of
a window's time went to designing filters).  The cached arrays are shared:
callers must not write to them (scipy's filters take them as given)."""

from __future__ import annotations

import functools
from typing import TYPE_CHECKING

import numpy as np
import scipy.signal

if TYPE_CHECKING:
    from estimator.models import ModelSpec, TimeFilter, VehicleParams


@functools.lru_cache(maxsize=64)
def butter_sos(
    order: int, cut_hz: float | tuple[float, float], fs: float, btype: str = "lowpass"
) -> np.ndarray:
    """``scipy.signal.butter(order, cut_hz, btype, fs=fs, output="sos")``, designed once."""
    return scipy.signal.butter(order, cut_hz, btype=btype, fs=fs, output="sos")


def sos_zi(sos: np.ndarray) -> np.ndarray:
    """``scipy.signal.sosfilt_zi(sos)`` (n_sections, 2), computed once per set of sections."""
    sos = np.asarray(sos, dtype=np.float64)
    return _sos_zi(sos.tobytes(), sos.shape[0])


@functools.lru_cache(maxsize=64)
def _sos_zi(sos_bytes: bytes, n_sections: int) -> np.ndarray:
    return scipy.signal.sosfilt_zi(np.frombuffer(sos_bytes, dtype=np.float64).reshape(n_sections, 6).copy())


def sosfiltfilt_inplace(sos: np.ndarray, x: np.ndarray, block: int = 1 << 16) -> np.ndarray:
    """``scipy.signal.sosfiltfilt(sos, x)`` (its default odd padding) written
    into ``x`` (1-D float64, contiguous), bit for bit, in blocks of ``block``
    samples: the same forward and backward sosfilt passes with their state
    carried from block to block, so no full-length temporary (scipy's holds
    about three: the padded copy, the forward pass and the backward pass)."""
    n_sections = sos.shape[0]
    ntaps = 2 * n_sections + 1 - min(int((sos[:, 2] == 0).sum()), int((sos[:, 5] == 0).sum()))
    edge = 3 * ntaps
    if x.ndim != 1 or x.size <= edge:
        x[...] = scipy.signal.sosfiltfilt(sos, x)  # scipy's own checks and errors
        return x
    n = x.size
    zi = sos_zi(sos)
    left = 2 * x[0] - x[edge:0:-1]  # the odd extension at both ends (copies, taken before x is overwritten)
    right = 2 * x[-1] - x[-2 : -(edge + 2) : -1]
    _, z = scipy.signal.sosfilt(sos, left, zi=zi * left[:1])
    for i in range(0, n, block):
        x[i : i + block], z = scipy.signal.sosfilt(sos, x[i : i + block], zi=z)
    right, z = scipy.signal.sosfilt(sos, right, zi=z)
    _, z = scipy.signal.sosfilt(sos, right[::-1], zi=zi * right[-1:])
    for stop in range(n, 0, -block):
        start = max(stop - block, 0)
        y, z = scipy.signal.sosfilt(sos, x[start:stop][::-1], zi=z)
        x[start:stop] = y[::-1]
    return x


def model_filter(spec: ModelSpec, params: VehicleParams, fs_hz: float, highpass_hz: float) -> TimeFilter:
    """``spec.design(params, fs_hz, highpass_hz)``, designed once per arguments
    (the filter is immutable: its state is carried by the caller); parameters
    that cannot be hashed are designed every time."""
    try:
        return _model_filter(spec, params, float(fs_hz), float(highpass_hz))
    except TypeError:
        return spec.design(params, fs_hz, highpass_hz)


@functools.lru_cache(maxsize=32)
def _model_filter(spec: ModelSpec, params: VehicleParams, fs_hz: float, highpass_hz: float) -> TimeFilter:
    return spec.design(params, fs_hz, highpass_hz)
