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


def sosfiltfilt(sos: np.ndarray, x: np.ndarray) -> np.ndarray:
    """``scipy.signal.sosfiltfilt(sos, x)`` for 1-D ``x`` (its default odd
    padding), bit for bit, with the steady-state start from :func:`sos_zi`."""
    n_sections = sos.shape[0]
    ntaps = 2 * n_sections + 1 - min(int((sos[:, 2] == 0).sum()), int((sos[:, 5] == 0).sum()))
    edge = 3 * ntaps
    x = np.asarray(x)
    if x.ndim != 1 or x.size <= edge:
        return scipy.signal.sosfiltfilt(sos, x)  # scipy's own checks and errors
    zi = sos_zi(sos)
    ext = np.concatenate([2 * x[0] - x[edge:0:-1], x, 2 * x[-1] - x[-2 : -(edge + 2) : -1]])
    y, _ = scipy.signal.sosfilt(sos, ext, zi=zi * ext[0])
    y, _ = scipy.signal.sosfilt(sos, y[::-1], zi=zi * y[-1])
    return y[::-1][edge:-edge]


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
