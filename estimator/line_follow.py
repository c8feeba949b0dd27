"""Narrow lines (~8 Hz) tracked and notched causally, all along a run
(:class:`LineTracker`, :class:`LineFollower`), shared by the stream and
the batch causal run."""

from __future__ import annotations

import numpy as np
import scipy.signal

from estimator.lines import LINE_UPDATE_S, LINE_WINDOW_S, detect_lines_hz, lines_sos, same_lines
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
    >>> [(off, round(lines[0], 1)) for off, lines in looks]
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

    def push(self, x: np.ndarray) -> list[tuple[int, tuple[float, ...]]]:
        """Feed samples (n,); returns one (offset, lines) per look it took in
        them: the lines it sees (Hz, strongest first; () for none) on the
        window ending just before sample ``offset`` of ``x``.  When it looks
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
        events: list[tuple[int, tuple[float, ...]]] = []
        i = 0
        while i < kept.size:
            take = max(step - self.since, int(np.ceil(0.5 * n_keep)) - self.buf.size, 1)
            part = kept[i : i + take]
            self.buf = np.concatenate([self.buf, part])[-n_keep:]
            self.since += part.size
            i += part.size
            if self.since >= step and self.buf.size >= 0.5 * n_keep:
                self.since = 0
                events.append((int(pos[i - 1]) + 1, detect_lines_hz(self.buf - self.buf.mean(), self.fs)))
        return events


class LineFollower:
    """The time-domain line notches of a causal run, on the model inputs
    chunk by chunk: a fixed line (``line_hz`` a number), none, or (``track``)
    every line a :class:`LineTracker` sees, each look's lines notched from
    the sample after its window on (filter state carried; a changed number
    of lines starts those notches from rest).  Chunk-independent."""

    def __init__(self, fs_hz: float, n_in: int, line_hz: float | None, track: bool) -> None:
        self.fs = fs_hz
        self.tracker = LineTracker(fs_hz) if track else None
        self.lines: tuple[float, ...] = () if line_hz is None else (float(line_hz),)
        self.sos = lines_sos(self.lines, fs_hz)
        self.z = [np.zeros((0 if self.sos is None else self.sos.shape[0], 2)) for _ in range(n_in)]
        self.history: list[tuple[float, tuple[float, ...]]] = []  # (stream time s, lines Hz)
        self.n_seen = 0

    def apply(self, u: np.ndarray) -> np.ndarray:
        """Notch u (n_in, n) in place and return it."""
        events = self.tracker.push(u.sum(axis=0)) if self.tracker is not None else []
        start = 0
        for off, found in [*events, (u.shape[1], None)]:
            if self.sos is not None and off > start:
                for j in range(u.shape[0]):
                    u[j, start:off], self.z[j] = scipy.signal.sosfilt(self.sos, u[j, start:off], zi=self.z[j])
            start = off
            if found is None or same_lines(found, self.lines):
                continue
            self.lines = found
            self.sos = lines_sos(found, self.fs)
            n_sec = 0 if self.sos is None else self.sos.shape[0]
            if n_sec != self.z[0].shape[0]:
                self.z = [np.zeros((n_sec, 2)) for _ in self.z]
            t_s = (self.n_seen + off) / self.fs
            self.history.append((round(t_s, 2), tuple(round(f, 3) for f in found)))
        self.n_seen += u.shape[1]
        return u

    @property
    def line_hz(self) -> float | None:
        """The strongest line notched last (None: none)."""
        return self.lines[0] if self.lines and self.sos is not None else None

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
    """The causal line notches ``config`` asks for (none when notches are off)."""
    on = config.use_notches and config.line_hz is not None
    track = on and config.line_hz == "auto"
    fixed = float(config.line_hz) if on and not track else None  # type: ignore[arg-type]
    return LineFollower(fs_hz, n_in, fixed, track)
