"""Narrow spectral lines in the forces that are not track geometry.

Two are known (METHOD.md, samples/daq.py): a line near 8 Hz fixed in *time*
(its cause is unknown in the paper; it does not move with speed), and the
once-per-wheel-revolution line (out-of-roundness, strain-gauge bridge
position), fixed in *distance* at the wheel circumference.  The first is
notched in time, the second in the distance domain, where it is exactly
periodic in odometer metres (the odometer counts the same wheel's turns).
"""

from __future__ import annotations

import numpy as np
import scipy.signal

from schemas.errors import ParameterError

LINE_SEARCH_HZ = (6.0, 11.0)
LINE_WIDTH_HZ = 0.7
LINE_MIN_PROMINENCE = 4.0  # peak PSD over the local median


def notch_sos(f0: float, fs: float, width: float) -> np.ndarray:
    """A second-order notch at ``f0`` with -3 dB width ``width`` (same unit
    as ``fs``: Hz in time, cycles/m in distance), as one section (1, 6)."""
    if not 0 < f0 < fs / 2:
        raise ParameterError(f"notch at {f0!r} is outside (0, {fs / 2}) (Nyquist)")
    if not 0 < width < f0:
        raise ParameterError(f"notch width {width!r} must be in (0, {f0})")
    b, a = scipy.signal.iirnotch(f0, f0 / width, fs=fs)
    return scipy.signal.tf2sos(b, a)


def detect_line_hz(
    force_n: np.ndarray, fs_hz: float, search_hz: tuple[float, float] = LINE_SEARCH_HZ
) -> float | None:
    """Frequency [Hz] of a narrow line in ``force_n`` (shape (n,), no NaN)
    within ``search_hz``, or None when no peak stands out.

    The track excites the forces over a broad band that moves with speed; a
    line stands ``LINE_MIN_PROMINENCE`` times above the median PSD of the
    +/-1.5 Hz around it.
    """
    x = np.asarray(force_n, dtype=np.float64)
    # decimate to ~50 Hz first: the search band is low and Welch is then cheap
    q = max(int(fs_hz // 50), 1)
    if q > 1:
        sos = scipy.signal.butter(6, 0.8 * 25.0, fs=fs_hz, output="sos")
        x = scipy.signal.sosfilt(sos, x)[::q]
    fs = fs_hz / q
    nper = int(min(x.size, 20 * fs))  # 0.05 Hz resolution
    if nper < 8 * fs:
        return None
    f, p = scipy.signal.welch(x, fs=fs, nperseg=nper)
    inband = (f >= search_hz[0]) & (f <= search_hz[1])
    if not inband.any():
        return None
    i = np.flatnonzero(inband)[np.argmax(p[inband])]
    around = (np.abs(f - f[i]) <= 1.5) & (np.abs(f - f[i]) > LINE_WIDTH_HZ)
    if not around.any() or p[i] < LINE_MIN_PROMINENCE * np.median(p[around]):
        return None
    # parabolic interpolation of the peak between bins
    if 0 < i < f.size - 1:
        y0, y1, y2 = np.log(p[i - 1 : i + 2])
        d = 0.5 * (y0 - y2) / (y0 - 2 * y1 + y2) if (y0 - 2 * y1 + y2) != 0 else 0.0
        return float(f[i] + d * (f[1] - f[0]))
    return float(f[i])
