"""Narrow spectral lines in the forces that are not track geometry.

Two are known (METHOD.md, samples/daq.py): a line near 8 Hz fixed in *time*
(its cause is unknown in the paper; it does not move with speed), and the
once-per-wheel-revolution line (out-of-roundness, strain-gauge bridge
position), fixed in *distance* at the wheel circumference.  The first is
taken out in time (:class:`LineHandling`: tracked cancellation or notches),
the second notched in the distance domain, where it is exactly periodic in
odometer metres (the odometer counts the same wheel's turns).

Lines are found *continuously*: :func:`track_lines` (batch) and
:class:`LineTracker` (streaming) look again every ``LINE_UPDATE_S`` on the last
``LINE_WINDOW_S`` for up to ``LINE_MAX`` narrow lines anywhere in
``LINE_SEARCH_HZ`` (a DAQ may carry a traction-supply line, a line that
wanders, one that appears late), and their removal follows them.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING, Literal

import numpy as np
import scipy.ndimage
import scipy.signal

from estimator.filter_cache import butter_sos, sos_zi, sosfiltfilt_inplace
from schemas.errors import ParameterError

if TYPE_CHECKING:
    from estimator.profile import EstimateConfig

LINE_SEARCH_HZ = (2.0, 19.0)  # the ~50 Hz decimated search keeps up to 20 Hz
LINE_MAX = 3  # at most this many lines at once
# the median over a minute's frames of the highest of a few bins over their local median:
# broadband content (track, noise) 2-5, a lightly damped vehicle mode in noise-free forces
# (world A, 160 km/h, ~7.5 Hz) up to 14.3, the worlds' lines 19-129 (docs/estimator.md "Lines")
LINES_MIN_PROMINENCE = 16.0
LINE_WIDTH_HZ = 0.7  # the detector's guard band: a line is narrower than this
# -3 dB width of each line's notch (line_method "notch", and the causal runs): a tracked
# line is narrow, and a narrow notch removes less track (dev seeds, coach10 calibrated,
# --notches, worst run of both worlds: 0.7 Hz 0.927, 0.15 Hz 0.929, 0.08 Hz 0.928; docs/estimator.md)
NOTCH_WIDTH_HZ = 0.15
# the tracked canceller's width: its amplitude low-passed to half of it (dev seeds, coach10
# calibrated with it, worst run of both worlds and both sets: 0.15 Hz 0.9669, 0.3 Hz 0.9670,
# a tie; docs/accuracy-log.md "Lines").  0.25: between the tie's two, equal to neither world's own
# number (world A's line is +/-0.15 Hz wide, world B's wanders by 0.3 Hz); measured with the
# whole default (lines + equalizer + the 60-220 km/h fit) under "The bars of issue #11"
CANCEL_WIDTH_HZ = 0.25


def notch_sos(f0: float, fs: float, width: float) -> np.ndarray:
    """A second-order notch at ``f0`` with -3 dB width ``width`` (same unit
    as ``fs``: Hz in time, cycles/m in distance), as one section (1, 6)."""
    if not 0 < f0 < fs / 2:
        raise ParameterError(f"notch at {f0!r} is outside (0, {fs / 2}) (Nyquist)")
    if not 0 < width < f0:
        raise ParameterError(f"notch width {width!r} must be in (0, {f0})")
    b, a = scipy.signal.iirnotch(f0, f0 / width, fs=fs)
    return scipy.signal.tf2sos(b, a)


@dataclass(frozen=True)
class Line:
    """A narrow line found in a record: its frequency, how far it stands
    above the content around it, and both in the record's own unit.

    hz: the peak's frequency [Hz]; prominence: peak PSD / the local median
    (the detector's figure); floor: that local median [unit^2 / Hz], the
    broadband content (track) beside the line; power: the line's own power
    [unit^2], the PSD above the floor summed within +/-``LINE_WIDTH_HZ``."""

    hz: float
    prominence: float
    floor: float
    power: float


def detect_lines(
    x: np.ndarray, fs_hz: float, search_hz: tuple[float, float] = LINE_SEARCH_HZ, max_lines: int = LINE_MAX
) -> tuple[Line, ...]:
    """Up to ``max_lines`` narrow lines in ``x`` (n,) (no NaN, sampled at
    ``fs_hz``, searched after decimation to ~50 Hz, at least 24 s of it),
    strongest first, at least ``LINE_WIDTH_HZ`` apart.

    A line is narrow *at each moment*, not necessarily over the whole
    window (a line whose frequency wanders by 0.3 Hz in 10 s spreads over a
    minute's spectrum): the record is cut in frames of ``LINE_FRAME_S``
    (every second), each frame's spectrum divided by its own local median
    (+/-1.5 Hz around, outside +/-``LINE_WIDTH_HZ``: the broadband content
    there); a frequency's prominence is the median over the frames of the
    highest such ratio within +/-``LINE_WIDTH_HZ`` / 2 of it, and a line is
    a local maximum of it above ``LINES_MIN_PROMINENCE`` (broadband content
    stays below ~5: the median of a few frames' maxima).  Its frequency is
    the median of the frames' peaks there; floor and power (:class:`Line`)
    are the frames' medians of the local median PSD and of the PSD above it
    within +/-``LINE_WIDTH_HZ`` / 2 of their peak."""
    x = np.asarray(x, dtype=np.float64)
    q = max(int(fs_hz // 50), 1)
    if q > 1:
        x = scipy.signal.sosfilt(butter_sos(6, 0.8 * 25.0, fs_hz), x - x[0])[::q]
    fs = fs_hz / q
    if x.size < 24 * fs:
        return ()
    nper = int(round(LINE_FRAME_S * fs))
    f, _, p = scipy.signal.spectrogram(
        x - x.mean(), fs=fs, window="hann", nperseg=nper, noverlap=nper - int(round(fs)), nfft=4 * nper
    )  # p (frequency, frame)
    df = f[1] - f[0]
    top = min(search_hz[1], 0.8 * fs / 2)
    look = np.flatnonzero((f >= search_hz[0] - 0.5 * LINE_WIDTH_HZ) & (f <= top + 0.5 * LINE_WIDTH_HZ))
    if look.size == 0 or f[look[-1]] + 1.5 > f[-1]:
        look = look[f[look] + 1.5 <= f[-1]]
    if look.size == 0:
        return ()
    floor = np.maximum(_local_median(f, p, look), 1e-300)
    ratio = p[look] / floor
    half = int(round(0.5 * LINE_WIDTH_HZ / df))
    peak_ratio = scipy.ndimage.maximum_filter1d(ratio, 2 * half + 1, axis=0, mode="nearest")
    prom = np.median(peak_ratio, axis=1)
    fl = f[look]
    cand, _ = scipy.signal.find_peaks(np.concatenate([[0.0], prom, [0.0]]))
    cand = cand - 1
    cand = cand[(fl[cand] >= search_hz[0]) & (fl[cand] <= top) & (prom[cand] >= LINES_MIN_PROMINENCE)]
    out: list[Line] = []
    for j in cand[np.argsort(prom[cand])[::-1]]:
        lo, hi = max(j - half, 0), min(j + half + 1, look.size)
        k = lo + np.argmax(ratio[lo:hi], axis=0)  # each frame's peak near the line
        hz = float(np.median(fl[k]))
        if not search_hz[0] <= hz <= top or any(abs(hz - g.hz) < LINE_WIDTH_HZ for g in out):
            continue  # (a candidate at the band's edge whose frames peak outside it: not searched there)
        frames = np.arange(p.shape[1])
        fl_k = floor[k, frames]
        band = np.abs(fl[:, None] - fl[k][None, :]) <= 0.5 * LINE_WIDTH_HZ
        above = np.where(band, np.clip(p[look] - fl_k[None, :], 0.0, None), 0.0).sum(axis=0) * df
        out.append(Line(hz, float(prom[j]), float(np.median(fl_k)), float(np.median(above))))
        if len(out) == max_lines:
            break
    return tuple(out)


def _local_median(f: np.ndarray, p: np.ndarray, look: np.ndarray) -> np.ndarray:
    """Each frame's median PSD (look.size, frames) of ``p`` (frequency, frame)
    within 1.5 Hz of ``f[look]`` outside +/-``LINE_WIDTH_HZ``; all rows in one
    median where they hold as many bins (the same bins, so the same medians
    as one row at a time)."""
    d = np.abs(f[None, :] - f[look][:, None])
    near = (d <= 1.5) & (d > LINE_WIDTH_HZ)
    count = near.sum(axis=1)
    if look.size and np.all(count == count[0]) and count[0] > 0:
        cols = np.nonzero(near)[1].reshape(look.size, int(count[0]))
        return np.median(p[cols], axis=1)
    floor = np.empty((look.size, p.shape[1]))
    for j in range(look.size):
        floor[j] = np.median(p[near[j]], axis=0)
    return floor


def detect_lines_hz(
    x: np.ndarray, fs_hz: float, search_hz: tuple[float, float] = LINE_SEARCH_HZ, max_lines: int = LINE_MAX
) -> tuple[float, ...]:
    """The frequencies [Hz] of :func:`detect_lines` (strongest first)."""
    return tuple(line.hz for line in detect_lines(x, fs_hz, search_hz, max_lines))


LINE_WINDOW_S = 60.0  # the trackers look at the last minute
LINE_UPDATE_S = 10.0  # and look again every ten seconds
# a block of unchanged lines is at most this long (10 min at 1 kHz: ~0.2 GB of temporaries)
LINE_BLOCK_MAX_S = 600.0
LINE_MOVE_HZ = 0.02  # a notch moves when its line has moved by this much (~1/8 of its width)


LINE_TRACK_HZ = 0.3  # the tracked line's phase follows changes slower than this


LineMethod = Literal["notch", "cancel"]


@dataclass(frozen=True)
class LineHandling:
    """How a line found in the model inputs is taken out of them.

    method "notch": a second-order notch at the line (-3 dB width
    ``width_hz``), zero-phase in batch; "cancel": tracked line cancellation,
    the line's slowly varying amplitude, phase and frequency estimated from
    the data (:func:`track_phases`: followed in the sum of the inputs by its
    peak in short frames, then its phase's drift below ``LINE_TRACK_HZ``, the
    amplitude low-passed to ``width_hz`` / 2 around the tracked phase; each
    input's share by :func:`coupled_line`) and the sinusoid subtracted,
    so that broadband content at that frequency outside the tracked line's
    own band stays.  Both remove half or more of what lies within
    ``width_hz`` of the line (the notch around a fixed frequency, the
    canceller around the line as it moves)."""

    method: LineMethod = "notch"
    width_hz: float = NOTCH_WIDTH_HZ

    def __post_init__(self) -> None:
        if self.method not in ("notch", "cancel"):
            raise ParameterError(f"line method {self.method!r} must be 'notch' or 'cancel'")
        if not 0 < self.width_hz < LINE_WIDTH_HZ:
            raise ParameterError(f"line width {self.width_hz!r} Hz must be in (0, {LINE_WIDTH_HZ})")

    @property
    def margin_s(self) -> float:
        """The record either side of a block its zero-phase removal sees."""
        return 2.0 if self.method == "notch" else max(2.0, 2.0 / self.width_hz)

    def summary(self) -> str:
        kind = "notches" if self.method == "notch" else "tracked cancellation"
        return f"{kind}, {self.width_hz:g} Hz wide"


NOTCHES = LineHandling()  # notches, NOTCH_WIDTH_HZ wide


def same_lines(a: tuple[float, ...], b: tuple[float, ...]) -> bool:
    """Whether two line sets are the same within ``LINE_MOVE_HZ`` (order free)."""
    return len(a) == len(b) and all(
        abs(x - y) < LINE_MOVE_HZ for x, y in zip(sorted(a), sorted(b), strict=True)
    )


@dataclass(frozen=True)
class LineTrack:
    """Lines found block by block: block k covers samples ``starts[k]`` up to
    ``starts[k + 1]`` (the last to the end) and holds the lines ``lines[k]`` [Hz]."""

    starts: tuple[int, ...]
    lines: tuple[tuple[float, ...], ...]
    phases: tuple[Phases, ...] | None = None  # per block (the canceller's; None: not tracked)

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
    handling: LineHandling = NOTCHES,
) -> LineTrack:
    """The lines of a whole record ``x`` (n,) (no NaN), block by block: every
    ``step_s`` a block, whose lines are those of the ``window_s`` centred on it
    (the batch can look ahead); consecutive blocks with the same lines merge,
    up to ``LINE_BLOCK_MAX_S`` (memory: the removal's temporaries are a
    block's, not a 2 h record's)."""
    n = x.size
    step = max(int(round(step_s * fs_hz)), 1)
    half = int(round(window_s * fs_hz / 2))
    longest = int(round(LINE_BLOCK_MAX_S * fs_hz))
    starts: list[int] = []
    lines: list[tuple[float, ...]] = []
    for a in range(0, n, step):
        c = a + step // 2
        lo, hi = max(c - half, 0), min(c + half, n)
        if hi - lo < 2 * half:  # near an end: a full window inside the record
            lo, hi = max(min(lo, n - 2 * half), 0), min(max(hi, 2 * half), n)
        found = detect_lines(x[lo:hi], fs_hz, search_hz)
        hz = tuple(f.hz for f in found)
        if lines and same_lines(hz, lines[-1]) and a - starts[-1] < longest:
            continue
        starts.append(a)
        lines.append(hz)
    return LineTrack(tuple(starts), tuple(lines))


def _lowpass(cut_hz: float, fs: float) -> np.ndarray:
    return butter_sos(2, cut_hz, fs)


def _baseband_filtfilt(sos: np.ndarray, z: np.ndarray, pad: int) -> np.ndarray:
    """Zero-phase ``sos`` on a demodulated signal ``z`` (n,), padded with ``pad``
    zeros either side: an odd extension (scipy's default) of a rotating
    carrier would put a false line of the edge sample's size at each end.

    ``scipy.signal.sosfiltfilt(sos, [0] * pad + z + [0] * pad, padlen=0)[pad:-pad]``
    without filtering the padding (the pads are 2-150 s, often longer than
    ``z``: this was half the held-back stream's time): the leading zeros
    leave the forward pass at rest (exactly), and the trailing ones make
    the backward pass's state at z's end a fixed linear map of the forward
    pass's state there (:func:`_tail_map`; equal to the padded filtering to
    rounding)."""
    z = np.asarray(z)
    if z.size == 0:
        return z.copy()
    dtype = np.result_type(z.dtype, np.float64)
    y, zf = scipy.signal.sosfilt(sos, z, zi=np.zeros((sos.shape[0], 2), dtype))
    if pad > 0:
        zb = (_tail_map(sos.tobytes(), sos.shape[0], pad) @ zf.ravel()).reshape(zf.shape)
    else:
        zb = sos_zi(sos) * y[-1]
    out, _ = scipy.signal.sosfilt(sos, y[::-1], zi=zb)
    return out[::-1]


@functools.lru_cache(maxsize=64)
def _tail_map(sos_bytes: bytes, n_sections: int, pad: int) -> np.ndarray:
    """The linear map (2 s, 2 s) from the forward pass's state (s sections) at
    a signal's end to the backward pass's state there, through ``pad`` zeros
    after it (:func:`_baseband_filtfilt`): forward over the zeros, then
    backward from scipy's steady start at the last of them, as
    ``sosfiltfilt(..., padlen=0)``."""
    sos = np.frombuffer(sos_bytes, dtype=np.float64).reshape(n_sections, 6).copy()
    zi = sos_zi(sos)
    m = 2 * n_sections
    out = np.empty((m, m))
    zeros = np.zeros(pad)
    for k in range(m):
        e = np.zeros(m)
        e[k] = 1.0
        yt, _ = scipy.signal.sosfilt(sos, zeros, zi=e.reshape(n_sections, 2))
        _, zb = scipy.signal.sosfilt(sos, yt[::-1], zi=zi * yt[-1])
        out[:, k] = zb.ravel()
    return out


LINE_SLOW_HZ = 1.0  # the canceller works on the inputs above this (lines are searched from 2 Hz)
LINE_FRAME_S = 4.0  # the coarse frequency track: the line's peak in frames this long
LINE_HOP_S = 0.5  # every half second
LINE_BASEBAND_HZ = 10.0  # the demodulated line is followed at this rate


def coarse_offset_hz(x: np.ndarray, fs: float, f0: float) -> np.ndarray:
    """Where the line near ``f0`` is at each sample of ``x`` (n,), as an
    offset from f0 [Hz] (n,): the peak within +/-``LINE_WIDTH_HZ`` of f0 of
    ``LINE_FRAME_S`` frames every ``LINE_HOP_S`` (on x demodulated at f0,
    low-passed and decimated to ``LINE_BASEBAND_HZ``), median-filtered over
    five frames, interpolated between frame centres.  A line that wanders by
    more than its notch width within a detection window is followed."""
    n = x.size
    q = max(int(round(fs / LINE_BASEBAND_HZ)), 1)
    fb = fs / q
    z = x * np.exp(-1j * (2 * np.pi * f0 / fs) * np.arange(n))
    lp = butter_sos(4, 2 * LINE_WIDTH_HZ, fs)
    bb = _baseband_filtfilt(lp, z, int(2 * fs / LINE_WIDTH_HZ))[::q]
    nper = int(round(LINE_FRAME_S * fb))
    hop = max(int(round(LINE_HOP_S * fb)), 1)
    if bb.size < nper + hop:
        return np.zeros(n)
    nfft = 16 * nper
    win = scipy.signal.get_window("hann", nper)
    starts = np.arange(0, bb.size - nper + 1, hop)
    frames = np.stack([bb[i : i + nper] for i in starts]) * win
    spec = np.abs(np.fft.fftshift(np.fft.fft(frames, nfft, axis=1), axes=1)) ** 2
    f = np.fft.fftshift(np.fft.fftfreq(nfft, 1.0 / fb))
    near = np.abs(f) <= LINE_WIDTH_HZ
    fi = f[near]
    k = np.argmax(spec[:, near], axis=1)
    k = np.clip(k, 1, fi.size - 2)
    rows = np.arange(k.size)
    y0, y1, y2 = (np.log(spec[:, near][rows, k + d] + 1e-300) for d in (-1, 0, 1))
    den = y0 - 2 * y1 + y2
    shift = np.where(den != 0, 0.5 * (y0 - y2) / np.where(den != 0, den, 1.0), 0.0)
    peak = fi[k] + np.clip(shift, -1, 1) * (f[1] - f[0])
    if peak.size >= 5:
        peak = scipy.signal.medfilt(peak, 5)
    centres = (starts + nper / 2) * q
    return np.interp(np.arange(n), centres, peak)


PHASE_STEP_S = 0.01  # a tracked phase is kept every 10 ms (it is smooth: interpolated between)


def line_phase(x: np.ndarray, fs: float, f0: float) -> np.ndarray:
    """The tracked phase [rad] (n,) of the line near ``f0`` in ``x`` (n,),
    zero-phase: its coarse frequency track (:func:`coarse_offset_hz`)
    integrated; x demodulated along it and low-passed to
    +/-``LINE_WIDTH_HZ`` / 4 gives the line's residual phase, whose drift
    (weighted by the line's power, within that reach) is smoothed below
    ``LINE_TRACK_HZ`` and added."""
    n = x.size
    pad = int(3 * fs / LINE_TRACK_HZ)
    x = _above_slow(x, fs)
    phase0 = (2 * np.pi / fs) * np.cumsum(f0 + coarse_offset_hz(x, fs, f0))
    a1 = _baseband_filtfilt(_lowpass(0.25 * LINE_WIDTH_HZ, fs), x * np.exp(-1j * phase0), pad)
    step = np.zeros(n)
    step[1:] = np.angle(a1[1:] * np.conj(a1[:-1]))  # rad per sample
    w = np.abs(a1) ** 2
    sm = _lowpass(LINE_TRACK_HZ, fs)
    drift = _baseband_filtfilt(sm, step * w, pad) / np.maximum(_baseband_filtfilt(sm, w, pad), 1e-300)
    lim = 2 * np.pi * 0.25 * LINE_WIDTH_HZ / fs  # where the line fades its phase is noise
    return phase0 + np.cumsum(np.clip(drift, -lim, lim))


def _above_slow(x: np.ndarray, fs: float) -> np.ndarray:
    """x less its zero-phase low-pass at ``LINE_SLOW_HZ``: the inputs'
    quasi-static level (tens of kN), demodulated, would make a filter's start
    a false line at a segment's ends."""
    return x - sosfiltfilt_inplace(_lowpass(LINE_SLOW_HZ, fs), np.array(x, dtype=np.float64))


def line_along(x: np.ndarray, fs: float, phase: np.ndarray, width_hz: float) -> tuple[np.ndarray, np.ndarray]:
    """The line that follows ``phase`` (n,) in ``x`` (n,): x demodulated along
    it and low-passed to ``width_hz`` / 2 (zero-phase) is the line's slowly
    varying complex amplitude a (n,); returns a and the line as a complex
    signal s = a exp(i phase) (the line is 2 Re(s))."""
    carrier = np.exp(1j * phase)
    pad = int(3 * fs / width_hz)
    a = _baseband_filtfilt(_lowpass(0.5 * width_hz, fs), _above_slow(x, fs) * np.conj(carrier), pad)
    return a, a * carrier


def cancel_line_estimate(x: np.ndarray, fs: float, f0: float, width_hz: float) -> np.ndarray:
    """The tracked line near ``f0`` in ``x`` (n,), zero-phase: the sinusoid
    along its own tracked phase (:func:`line_phase`, :func:`line_along`)."""
    return 2.0 * np.real(line_along(x, fs, line_phase(x, fs, f0), width_hz)[1])


@dataclass(frozen=True)
class Phases:
    """Tracked lines of one block, in the signal they were found in:
    ``values[j]`` is line j's phase [rad] and ``amps[j]`` its complex
    amplitude at samples ``start``, ``start + step``, ... (covering the
    block and its margins; both smooth, interpolated between)."""

    start: int
    step: int
    values: tuple[np.ndarray, ...]
    amps: tuple[np.ndarray, ...]

    def line(self, j: int, lo: int, hi: int) -> np.ndarray:
        """Line j as a complex signal s (hi - lo,) at samples lo..hi-1: the line is 2 Re(s)."""
        grid = self.start + self.step * np.arange(self.values[j].size)
        at = np.arange(lo, hi)
        a = self.amps[j]
        amp = np.interp(at, grid, a.real) + 1j * np.interp(at, grid, a.imag)
        return amp * np.exp(1j * np.interp(at, grid, self.values[j]))


LINE_COUPLING_HZ = 0.02  # how fast the share of a line in one input may change


def coupled_line(x: np.ndarray, fs: float, s: np.ndarray) -> np.ndarray:
    """The part of ``x`` (n,) that is the line ``2 Re(s)`` (s (n,) complex,
    tracked in the sum of the inputs) scaled by x's own share of it: the
    complex coupling c = <x, s> / <s, s> over a zero-phase low-pass below
    ``LINE_COUPLING_HZ`` (an input carries the common line with its own gain
    and phase); returns 2 Re(c s) (n,).  The line's shape comes from the sum,
    where it was tracked with all four wheels' worth of it; one input alone
    adds its track content within the amplitude's band to the estimate."""
    pad = int(3 * fs / LINE_COUPLING_HZ)
    sm = _lowpass(LINE_COUPLING_HZ, fs)
    num = _baseband_filtfilt(sm, _above_slow(x, fs) * np.conj(s), pad)
    den = _baseband_filtfilt(sm, (np.abs(s) ** 2).astype(complex), pad).real
    c = num / np.maximum(den, 1e-300 + 1e-12 * float(np.max(den, initial=0.0)))
    return 2.0 * np.real(c * s)


def track_phases(x: np.ndarray, fs: float, track: LineTrack, handling: LineHandling) -> LineTrack:
    """``track`` with each block's line phases tracked on ``x`` (n,) (the
    signal the lines were found in: the sum of the inputs, where the line is
    strongest against the track), one line after the other on what the last
    left (two looks at one wandering line do not both take it out)."""
    n = x.size
    margin = int(round(handling.margin_s * fs))
    step = max(int(round(PHASE_STEP_S * fs)), 1)
    bounds = [*track.starts, n]
    out = []
    for k, ls in enumerate(track.lines):
        lo, hi = max(bounds[k] - margin, 0), min(bounds[k + 1] + margin, n)
        seg = x[lo:hi].copy()
        values = []
        amps = []
        for f0 in ls:
            ph = line_phase(seg, fs, f0)
            a2, line = line_along(seg, fs, ph, handling.width_hz)
            seg -= 2.0 * np.real(line)
            values.append(ph[::step].copy())
            amps.append(a2[::step].copy())
        out.append(Phases(lo, step, tuple(values), tuple(amps)))
    return replace(track, phases=tuple(out))


def remove_lines(
    seg: np.ndarray,
    fs: float,
    lines_hz: tuple[float, ...],
    handling: LineHandling,
    lines: list[np.ndarray] | None = None,
) -> np.ndarray:
    """``seg`` (n,) less each line's zero-phase estimate (new array); ``lines``: the canceller's lines as tracked in the sum of the
    inputs, complex (n,) each (:meth:`Phases.line`), scaled to seg by
    :func:`coupled_line` (None: each line tracked on seg itself)."""
    out = seg.copy()
    for j, f0 in enumerate(lines_hz):
        if not 0 < f0 < fs / 2 or handling.width_hz >= f0:
            continue
        if handling.method == "notch":  # the notches in parallel, each on the record
            est = seg - scipy.signal.sosfiltfilt(notch_sos(f0, fs, handling.width_hz), seg)
        else:  # one line after the other, each on what the last left
            if lines is None:
                est = cancel_line_estimate(out, fs, f0, handling.width_hz)
            else:
                est = coupled_line(out, fs, lines[j])
        out -= est
    return out


LINE_FADE_S = 2.0  # a line's removal fades in and out over this long where the lines change


def remove_tracked_inplace(
    x: np.ndarray, fs_hz: float, track: LineTrack, handling: LineHandling = NOTCHES
) -> np.ndarray:
    """``track``'s lines taken out of ``x`` (n,) by ``handling``, zero-phase,
    block by block: each block's estimate of its lines made with
    ``handling.margin_s`` of the record either side (so its edges see no
    filter start) and subtracted with a weight that crosses over to the next
    block's in a raised cosine ``LINE_FADE_S`` long centred on their
    boundary (a line whose removal stopped dead would be a step in the
    inputs, which the model rings from); the canceller follows the block's
    tracked phases where ``track`` has them (:func:`track_phases`)."""
    n = x.size
    margin = int(round(handling.margin_s * fs_hz))
    half = min(int(round(0.5 * LINE_FADE_S * fs_hz)), margin)
    bounds = [*track.starts, n]
    parts = []
    for k, ls in enumerate(track.lines):
        a, b = bounds[k], bounds[k + 1]
        if not ls or b <= a:
            continue
        lo, hi = max(a - margin, 0), min(b + margin, n)
        tracked = None
        if handling.method == "cancel" and track.phases is not None:
            tracked = [track.phases[k].line(j, lo, hi) for j in range(len(ls))]
        seg = x[lo:hi]
        removed = seg - remove_lines(seg, fs_hz, ls, handling, tracked)
        i = np.arange(lo, hi)
        w = np.ones(hi - lo)
        if a > 0 and half > 0:
            w *= _ramp((i - (a - half)) / (2 * half))
        if b < n and half > 0:
            w *= 1.0 - _ramp((i - (b - half)) / (2 * half))
        parts.append((lo, hi, w * removed))
    for lo, hi, r in parts:
        x[lo:hi] -= r
    return x


def _ramp(u: np.ndarray) -> np.ndarray:
    """0 below 0, 1 above 1, a raised cosine between (two that cross sum to 1)."""
    return 0.5 - 0.5 * np.cos(np.pi * np.clip(u, 0.0, 1.0))


def resolve_lines(
    config: EstimateConfig, inputs: np.ndarray, fs: float, found_hz: tuple[float, ...] | None = None
) -> LineTrack | None:
    """The time-domain lines to notch in a whole record (inputs (k, n), NaN =
    dropout): None when notches are off or ``line_hz`` is None; a number: that
    line all along; ``"auto"``: :func:`track_lines` on the sum of the inputs
    (dropouts bridged linearly for the search), None without 10 s of clean data;
    ``found_hz`` (with "auto"): these lines all along instead of looking for them
    (a caller that looked at more of the run, :mod:`estimator.lookahead`), their
    phases tracked as "auto" tracks them."""
    if not config.use_lines or config.line_hz is None:
        return None
    if config.line_hz != "auto":
        return LineTrack((0,), ((float(config.line_hz),),))
    total = np.sum(inputs, axis=0)
    good = np.isfinite(total)
    if good.sum() < (2 if found_hz is not None else 10 * fs):
        return None
    idx = np.arange(total.size)
    total = np.interp(idx, idx[good], total[good])
    if found_hz is not None:
        track = LineTrack((0,), (tuple(found_hz),))
    else:
        track = track_lines(total, fs, handling=config.line_handling)
    if not any(track.lines):
        return None
    return track_phases(total, fs, track, config.line_handling) if config.line_method == "cancel" else track
