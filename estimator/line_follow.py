"""Narrow lines (~8 Hz) tracked and notched causally, all along a run
(:class:`LineTracker`, :class:`LineFollower`), shared by the stream and
the batch causal run."""

from __future__ import annotations

import numpy as np
import scipy.signal

from estimator.lines import (
    LINE_UPDATE_S,
    LINE_WINDOW_S,
    NOTCH_WIDTH_HZ,
    NOTCHES,
    Line,
    LineHandling,
    detect_lines,
    notch_sos,
    same_lines,
)
from estimator.profile import EstimateConfig


class LineTracker:
    """Continuous detection of the narrow line near 8 Hz in a stream.

    Decimates the model input causally to ~50 Hz, keeps the last
    ``LINE_WINDOW_S`` and runs :func:`estimator.lines.detect_lines_hz` on it
    every ``LINE_UPDATE_S``: the line may drift or appear late in a run.

    Examples
    --------
    >>> fs = 1000.0; t = np.arange(int(80 * fs)) / fs
    >>> tr = LineTracker(fs)
    >>> looks = [e for x in np.split(np.sin(2 * np.pi * 7.6 * t), 80) for e in tr.push(x)]
    >>> [(off, round(lines[0].hz, 1)) for off, lines in looks]
    [(981, 7.6), (981, 7.6), (981, 7.6), (981, 7.6), (981, 7.6), (981, 7.6)]
    """

    def __init__(self, fs_hz: float) -> None:
        self.q = max(int(fs_hz // 50), 1)
        self.fs = fs_hz / self.q
        self.sos = scipy.signal.butter(6, 20.0, fs=fs_hz, output="sos") if self.q > 1 else None
        self.zi = None if self.sos is None else np.zeros((self.sos.shape[0], 2))
        self.phase = 0  # samples to skip before the next kept one
        self.buf = np.zeros(0)
        self.since = 0  # kept samples since the last detection

    def push(self, x: np.ndarray) -> list[tuple[int, tuple[Line, ...]]]:
        """Feed samples (n,); returns one (offset, lines) per look it took in
        them: the lines it sees (Hz, strongest first; () for none) on the
        window ending just before sample ``offset`` of ``x`` (:class:`Line`).  When it looks
        depends on the samples fed only, not on how they were chunked."""
        x = np.asarray(x, dtype=np.float64)
        if self.sos is not None:
            if self.zi is not None and not self.buf.size and not self.since and x.size:
                self.zi = scipy.signal.sosfilt_zi(self.sos) * x[0]
            x, self.zi = scipy.signal.sosfilt(self.sos, x, zi=self.zi)
        pos = np.arange(self.phase, x.size, self.q)
        kept = x[pos]
        self.phase = (self.phase - x.size) % self.q
        n_keep = int(LINE_WINDOW_S * self.fs)
        step = int(LINE_UPDATE_S * self.fs)
        events: list[tuple[int, tuple[Line, ...]]] = []
        i = 0
        while i < kept.size:
            take = max(step - self.since, int(np.ceil(0.5 * n_keep)) - self.buf.size, 1)
            part = kept[i : i + take]
            self.buf = np.concatenate([self.buf, part])[-n_keep:]
            self.since += part.size
            i += part.size
            if self.since >= step and self.buf.size >= 0.5 * n_keep:
                self.since = 0
                events.append((int(pos[i - 1]) + 1, detect_lines(self.buf - self.buf.mean(), self.fs)))
        return events


class LineFollower:
    """The time-domain line removal of a causal run, on the measured model
    inputs chunk by chunk: a fixed line (``line_hz`` a number), none, or
    (``track``) every line a :class:`LineTracker` sees, each look's lines
    taken out from the sample after its window on by causal notches (filter
    state carried; a changed number of lines starts them from rest).
    Chunk-independent."""

    def __init__(
        self,
        fs_hz: float,
        n_in: int,
        line_hz: float | None,
        track: bool,
        handling: LineHandling = NOTCHES,
    ) -> None:
        self.fs = fs_hz
        self.n_in = n_in
        self.handling = handling
        self.tracker = LineTracker(fs_hz) if track else None
        self.lines: tuple[float, ...] = () if line_hz is None else (float(line_hz),)
        self.removers = self._removers(self.lines, [])
        self.history: list[tuple[float, tuple[float, ...]]] = []  # (stream time s, lines Hz)
        self.n_seen = 0

    def _removers(self, lines: tuple[float, ...], old: list) -> list:
        """One causal notch per line (Hz, its state per input row, its
        section); the state kept when the number of lines is unchanged
        (a line that moved keeps its filter's state).  The canceller of the
        batch needs its zero-phase look-ahead (the tracked phase and amplitude
        around each sample): a causal run takes the tracked lines out with
        notches (``handling.width_hz`` wide; ``NOTCH_WIDTH_HZ`` for "cancel")."""
        width = self.handling.width_hz if self.handling.method == "notch" else NOTCH_WIDTH_HZ
        ok = [f for f in lines if 0 < f < self.fs / 2 and width < f]
        keep = len(old) == len(ok)
        out = []
        for j, f in enumerate(ok):
            z = old[j][1] if keep else [np.zeros((1, 2)) for _ in range(self.n_in)]
            out.append((f, z, notch_sos(f, self.fs, width)))
        return out

    def _remove(self, u: np.ndarray, start: int, stop: int) -> None:
        seg = u[:, start:stop]
        est_total = np.zeros_like(seg)
        for _, state, sos in self.removers:
            for j in range(seg.shape[0]):
                y, state[j] = scipy.signal.sosfilt(sos, seg[j], zi=state[j])
                est_total[j] += seg[j] - y
        u[:, start:stop] = seg - est_total

    def apply(self, u: np.ndarray) -> np.ndarray:
        """Take the lines out of u (n_in, n) in place and return it."""
        events = self.tracker.push(u.sum(axis=0)) if self.tracker is not None else []
        start = 0
        for off, found in [*events, (u.shape[1], None)]:
            if self.removers and off > start:
                self._remove(u, start, off)
            start = off
            if found is None:
                continue
            hz = tuple(x.hz for x in found)
            if same_lines(hz, self.lines):
                continue
            self.lines = hz
            self.removers = self._removers(hz, self.removers)
            t_s = (self.n_seen + off) / self.fs
            self.history.append((round(t_s, 2), tuple(round(f, 3) for f in hz)))
        self.n_seen += u.shape[1]
        return u

    @property
    def line_hz(self) -> float | None:
        """The strongest line taken out last (None: none)."""
        return self.lines[0] if self.lines and self.removers else None

    def notes(self) -> list[str]:
        if not self.history:
            return []
        return [
            "lines tracked: "
            + ", ".join(
                f"{'/'.join(f'{x:.2f}' for x in f) + ' Hz' if f else 'none'} from {t:.0f} s"
                for t, f in self.history
            )
        ]


def line_follower(config: EstimateConfig, fs_hz: float, n_in: int) -> LineFollower:
    """The causal line removal ``config`` asks for (none when notches are off)."""
    on = config.use_lines and config.line_hz is not None
    track = on and config.line_hz == "auto"
    fixed = float(config.line_hz) if on and not track else None  # type: ignore[arg-type]
    return LineFollower(fs_hz, n_in, fixed, track, config.line_handling)
