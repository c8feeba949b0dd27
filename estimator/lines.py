"""Narrow spectral lines in the forces that are not track geometry.

Two are known (METHOD.md, samples/daq.py): a line near 8 Hz fixed in *time*
(its cause is unknown in the paper; it does not move with speed), and the
once-per-wheel-revolution line (out-of-roundness, strain-gauge bridge
position), fixed in *distance* at the wheel circumference.  The first is
notched in time, the second in the distance domain, where it is exactly
periodic in odometer metres (the odometer counts the same wheel's turns).

Lines are found *continuously*: :func:`track_lines` (batch) and
:class:`LineTracker` (streaming) look again every ``LINE_UPDATE_S`` on the last
``LINE_WINDOW_S`` for up to ``LINE_MAX`` narrow lines anywhere in
``LINE_SEARCH_HZ`` (a DAQ may carry a traction-supply line, a line that
wanders, one that appears late), and the notches follow them.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import scipy.signal

from schemas.errors import ParameterError

if TYPE_CHECKING:
    from estimator.profile import EstimateConfig

LINE_SEARCH_HZ = (2.0, 19.0)  # the ~50 Hz decimated search keeps up to 20 Hz
LINE_MAX = 3  # at most this many lines at once
# a line among many peaks: a Welch bin of ~5 averages exceeds 6x its local median
# by chance with a probability of ~1e-6, about 1e-3 per search window
LINES_MIN_PROMINENCE = 6.0
LINE_WIDTH_HZ = 0.7  # the detector's guard band: a line is narrower than this
# -3 dB width of each line's notch: a tracked line is narrow, and a narrow notch
# removes less track (dev seeds, coach10 calibrated, --notches, worst run of both
# worlds: 0.7 Hz 0.927, 0.15 Hz 0.929, 0.08 Hz 0.928; docs/estimator.md)
NOTCH_WIDTH_HZ = 0.15


def notch_sos(f0: float, fs: float, width: float) -> np.ndarray:
    """A second-order notch at ``f0`` with -3 dB width ``width`` (same unit
    as ``fs``: Hz in time, cycles/m in distance), as one section (1, 6)."""
    if not 0 < f0 < fs / 2:
        raise ParameterError(f"notch at {f0!r} is outside (0, {fs / 2}) (Nyquist)")
    if not 0 < width < f0:
        raise ParameterError(f"notch width {width!r} must be in (0, {f0})")
    b, a = scipy.signal.iirnotch(f0, f0 / width, fs=fs)
    return scipy.signal.tf2sos(b, a)


def detect_lines_hz(
    x: np.ndarray, fs_hz: float, search_hz: tuple[float, float] = LINE_SEARCH_HZ, max_lines: int = LINE_MAX
) -> tuple[float, ...]:
    """Frequencies [Hz] of up to ``max_lines`` narrow lines in ``x`` (n,) (no
    NaN, sampled at ``fs_hz``, searched after decimation to ~50 Hz): local
    peaks of the Welch PSD (0.05 Hz bins, ~50 % overlap) standing
    ``LINES_MIN_PROMINENCE`` times above the median of the +/-1.5 Hz around them
    (outside +/-``LINE_WIDTH_HZ``), strongest first, at least
    ``LINE_WIDTH_HZ`` apart."""
    x = np.asarray(x, dtype=np.float64)
    q = max(int(fs_hz // 50), 1)
    if q > 1:
        sos = scipy.signal.butter(6, 0.8 * 25.0, fs=fs_hz, output="sos")
        x = scipy.signal.sosfilt(sos, x - x[0])[::q]
    fs = fs_hz / q
    nper = int(min(x.size // 3, 20 * fs))  # 0.05 Hz bins, and at least 5 half-overlapping segments
    if nper < 8 * fs:
        return ()
    f, p = scipy.signal.welch(x - x.mean(), fs=fs, nperseg=nper)
    df = f[1] - f[0]
    peaks, _ = scipy.signal.find_peaks(p)
    peaks = peaks[(f[peaks] >= search_hz[0]) & (f[peaks] <= min(search_hz[1], 0.8 * fs / 2))]
    found: list[tuple[float, float]] = []  # (prominence, Hz)
    for i in peaks:
        d = np.abs(f - f[i])
        around = (d <= 1.5) & (d > LINE_WIDTH_HZ)
        if not around.any():
            continue
        prom = p[i] / max(float(np.median(p[around])), 1e-300)
        if prom < LINES_MIN_PROMINENCE:
            continue
        fi = float(f[i])
        if 0 < i < f.size - 1 and np.all(p[i - 1 : i + 2] > 0):
            y0, y1, y2 = np.log(p[i - 1 : i + 2])
            den = y0 - 2 * y1 + y2
            fi += (0.5 * (y0 - y2) / den if den != 0 else 0.0) * df
        found.append((float(prom), float(fi)))
    out: list[float] = []
    for _, fi in sorted(found, reverse=True):
        if all(abs(fi - g) >= LINE_WIDTH_HZ for g in out):
            out.append(fi)
        if len(out) == max_lines:
            break
    return tuple(out)


LINE_WINDOW_S = 60.0  # the trackers look at the last minute
LINE_UPDATE_S = 10.0  # and look again every ten seconds
LINE_MOVE_HZ = 0.02  # a notch moves when its line has moved by this much (~1/8 of its width)


def lines_sos(lines_hz: tuple[float, ...], fs: float, width: float = NOTCH_WIDTH_HZ) -> np.ndarray | None:
    """One notch section per line, stacked (k, 6); None for no line."""
    ok = [f for f in lines_hz if 0 < f < fs / 2 and width < f]
    return np.vstack([notch_sos(f, fs, width) for f in ok]) if ok else None


def same_lines(a: tuple[float, ...], b: tuple[float, ...]) -> bool:
    """Whether two line sets are the same within ``LINE_MOVE_HZ`` (order free)."""
    return len(a) == len(b) and all(
        abs(x - y) < LINE_MOVE_HZ for x, y in zip(sorted(a), sorted(b), strict=True)
    )


@dataclass(frozen=True)
class LineTrack:
    """Lines found block by block: block k covers samples ``starts[k]`` up to
    ``starts[k + 1]`` (the last to the end) and holds the lines ``lines[k]``."""

    starts: tuple[int, ...]
    lines: tuple[tuple[float, ...], ...]

    def summary(self) -> str:
        fs_all = sorted({round(f, 2) for ls in self.lines for f in ls})
        if not fs_all:
            return "no narrow line found"
        return f"{len(self.starts)} blocks, lines between {fs_all[0]:.2f} and {fs_all[-1]:.2f} Hz"

    def strongest_hz(self) -> float | None:
        """The median of each block's strongest line (None: none anywhere)."""
        first = [ls[0] for ls in self.lines if ls]
        return float(np.median(first)) if first else None


def track_lines(
    x: np.ndarray,
    fs_hz: float,
    window_s: float = LINE_WINDOW_S,
    step_s: float = LINE_UPDATE_S,
    search_hz: tuple[float, float] = LINE_SEARCH_HZ,
) -> LineTrack:
    """The lines of a whole record ``x`` (n,) (no NaN), block by block: every
    ``step_s`` a block, whose lines are those of the ``window_s`` centred on it
    (the batch can look ahead); consecutive blocks with the same lines merge."""
    n = x.size
    step = max(int(round(step_s * fs_hz)), 1)
    half = int(round(window_s * fs_hz / 2))
    starts: list[int] = []
    lines: list[tuple[float, ...]] = []
    for a in range(0, n, step):
        c = a + step // 2
        lo, hi = max(c - half, 0), min(c + half, n)
        if hi - lo < 2 * half:  # near an end: a full window inside the record
            lo, hi = max(min(lo, n - 2 * half), 0), min(max(hi, 2 * half), n)
        found = detect_lines_hz(x[lo:hi], fs_hz, search_hz)
        if lines and same_lines(found, lines[-1]):
            continue
        starts.append(a)
        lines.append(found)
    return LineTrack(tuple(starts), tuple(lines))


def notch_tracked_inplace(
    x: np.ndarray, fs_hz: float, track: LineTrack, width: float = NOTCH_WIDTH_HZ
) -> np.ndarray:
    """Zero-phase notches of ``track``'s lines on ``x`` (n,), block by block:
    each block filtered forward-backward with 2 s of the record either side
    (so its edges see no filter start), then cut back to the block."""
    n = x.size
    margin = int(round(2.0 * fs_hz))
    bounds = [*track.starts, n]
    out = {}
    for k, ls in enumerate(track.lines):
        sos = lines_sos(ls, fs_hz, width)
        a, b = bounds[k], bounds[k + 1]
        if sos is None or b <= a:
            continue
        lo, hi = max(a - margin, 0), min(b + margin, n)
        out[k] = scipy.signal.sosfiltfilt(sos, x[lo:hi])[a - lo : b - lo]
    for k, y in out.items():
        x[bounds[k] : bounds[k + 1]] = y
    return x


def resolve_lines(config: EstimateConfig, inputs: np.ndarray, fs: float) -> LineTrack | None:
    """The time-domain lines to notch in a whole record (inputs (k, n), NaN =
    dropout): None when notches are off or ``line_hz`` is None; a number: that
    line all along; ``"auto"``: :func:`track_lines` on the sum of the inputs
    (dropouts bridged linearly for the search), None without 10 s of clean data."""
    if not config.use_notches or config.line_hz is None:
        return None
    if config.line_hz != "auto":
        return LineTrack((0,), ((float(config.line_hz),),))
    total = np.sum(inputs, axis=0)
    good = np.isfinite(total)
    if good.sum() < 10 * fs:
        return None
    idx = np.arange(total.size)
    total = np.interp(idx, idx[good], total[good])
    track = track_lines(total, fs)
    return track if any(track.lines) else None
