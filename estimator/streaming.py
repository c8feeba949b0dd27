"""The streaming estimate: causal, chunk by chunk with carried filter state, as
on board; a known delay, reported in metres."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.signal

from estimator.bands import bandpass
from estimator.gridding import Gridder
from estimator.inputs import extend_forward
from estimator.lines import (
    LINE_UPDATE_S,
    LINE_WINDOW_S,
    detect_lines_hz,
    lines_sos,
    same_lines,
)
from estimator.models import VehicleParams
from estimator.profile import (
    EstimateConfig,
    Geometry,
    Plan,
    Profile,
    causal_delay_m,
    check_inputs,
    finish_profile,
    make_plan,
)


@dataclass(frozen=True)
class ProfileChunk:
    """What one ``push`` produced: grid points in travel order (shape (m,))."""

    distance_m: np.ndarray  # travelled distance of the grid points (odometry reference frame)
    chainage_m: np.ndarray
    time_rel_ns: np.ndarray  # from the first sample of the stream
    speed_mps: np.ndarray
    valid: np.ndarray
    estimate_mm: np.ndarray  # NaN where not valid


class StreamingEstimator:
    """Causal, chunk-by-chunk estimate with carried filter state (on-board use).

    Feed consecutive chunks of the recording with :meth:`push`; each returns
    the grid points completed so far.  The output equals
    ``estimate_profile(..., causal=True)`` on the whole recording, and lags
    the true position by :attr:`delay_m`.  Dropouts are held at the last
    value and masked.  With notches on and ``config.line_hz="auto"`` the
    ~8 Hz line is tracked continuously (:class:`LineTracker`: re-detected
    every ``LINE_UPDATE_S`` on the last ``LINE_WINDOW_S``), and the notch
    follows it; a number fixes it, None turns it off.

    :attr:`delay_m` is *measured*, not assumed: the shift that best aligns
    the causal band-pass output with the zero-phase band-pass of the same
    gridded signal (what a batch estimate would give), over the stream so
    far (:meth:`measured_delay_m`); before enough track it is the filter's
    group delay at the band centre.

    Examples
    --------
    >>> from estimator.models.coach10 import Coach10Params
    >>> st = StreamingEstimator(Coach10Params(), Geometry(), EstimateConfig(line_hz=None), 1000.0)
    >>> round(st.delay_m, 2) > 0
    True
    """

    def __init__(
        self, params: VehicleParams, geometry: Geometry, config: EstimateConfig, fs_hz: float
    ) -> None:
        self.config, self.geometry, self.params, self.fs = config, geometry, params, float(fs_hz)
        first_line = None if config.line_hz == "auto" else config.line_hz
        self.plan = make_plan(params, geometry, config, self.fs, first_line)  # type: ignore[arg-type]
        self._lines = line_follower(config, self.fs, self.plan.model.n_in)
        self._nominal_delay_m = causal_delay_m(config)
        self._raw_bins: list[np.ndarray] = []
        self._valid_bins: list[np.ndarray] = []
        self.n_in = self.plan.model.n_in - (2 if self.plan.spec.uses_history else 0)
        self._u0: np.ndarray | None = None
        self._hold: np.ndarray | None = None
        self._z_model: list[np.ndarray] | None = None
        self._dmax = -np.inf
        self._t0: int | None = None
        self._v_z: np.ndarray | None = None
        self._last_d: float | None = None
        self._grid = Gridder(self.plan.model.n_out, self.plan.d0, config.step_m)
        self._band = CausalBand(self.plan)
        self._hist_d: np.ndarray | None = None
        self._last_bad: int | None = None  # sample index of the last dropout seen
        self._n_seen = 0
        self._hist_u: np.ndarray | None = None

    def push(
        self,
        time_ns: np.ndarray,
        forces_n: np.ndarray,
        distance_m: np.ndarray,
        speed_mps: np.ndarray | None,
    ) -> ProfileChunk:
        """One chunk: time_ns (n,), forces_n (4, n) [N], distance_m (n,) [m], speed_mps (n,) or None."""
        time_ns = np.asarray(time_ns)
        forces = np.atleast_2d(np.asarray(forces_n, dtype=np.float64))
        distance_m = np.asarray(distance_m, dtype=np.float64)
        check_inputs(time_ns, forces, distance_m, speed_mps)
        if time_ns.size == 0:
            return self._empty()
        cfg = self.config
        if self._t0 is None:
            self._t0 = int(time_ns[0])
        u = self.plan.spec.inputs(forces)
        bad_t = self._settle(~np.isfinite(u).all(axis=0))
        # dropouts: hold the last good value (causal bridge), and mask
        if self._hold is None:
            good = np.flatnonzero(~bad_t)
            self._hold = u[:, good[0]].copy() if good.size else np.zeros(self.n_in)
        u = hold_nan(u, self._hold)
        self._hold = u[:, -1].copy()
        d = np.fmax.accumulate(np.concatenate([[self._dmax], distance_m]))[1:]
        d = np.where(np.isfinite(d), d, 0.0)
        self._dmax = float(d[-1])
        u = self._expand(u, d)
        if self._u0 is None:
            self._u0 = u[:, 0].copy()
        u = u - self._u0[:, None]
        u = self._lines.apply(u)
        y, self._z_model = self.plan.model.apply(u, self._z_model)
        speed = self._speed(time_ns, d, speed_mps)
        bad_t |= ~(speed >= max(cfg.min_speed_mps, 1e-3))
        t_rel = (time_ns - self._t0).astype(np.float64)
        pos = [d + off for off in self.plan.offsets_m]
        rows = [np.vstack([1e3 * y[i], t_rel, speed]) for i in range(y.shape[0])]
        return self._grid_stage(*self._grid.push(pos, rows, bad_t))

    def _settle(self, bad: np.ndarray) -> np.ndarray:
        """Dropout samples, and ``gap_settle_s`` after each (the model rings from
        the held value); the count since the last dropout carries across chunks."""
        n_settle = int(round(self.config.gap_settle_s * self.fs))
        before = None if self._last_bad is None else self._last_bad - self._n_seen
        out = extend_forward(bad, n_settle, before)
        if bad.any():
            self._last_bad = self._n_seen + int(np.flatnonzero(bad)[-1])
        self._n_seen += bad.size
        return out

    def _expand(self, u: np.ndarray, d: np.ndarray) -> np.ndarray:
        """The model's inputs from the measured ones, keeping just enough history
        (one bogie spacing and a little) for models that look back in distance."""
        spec = self.plan.spec
        if not spec.uses_history:
            return u
        if self._hist_d is None:
            hd, hu = d, u
        else:
            assert self._hist_u is not None
            hd, hu = np.concatenate([self._hist_d, d]), np.hstack([self._hist_u, u])
        full = spec.expand(hu, hd, self.params)[:, -d.size :]
        back = spec.history_m(self.params) + 5.0
        keep = hd >= hd[-1] - back
        first = max(int(np.argmax(keep)) - 1, 0)
        if hd[0] >= hd[-1] - back:  # the stream's start is still needed (values before it clamp to it)
            first = 0
        self._hist_d, self._hist_u = hd[first:], hu[:, first:]
        return full

    @property
    def line_hz(self) -> float | None:
        """The strongest line notched now (None: none)."""
        return self._lines.line_hz

    @property
    def line_history(self) -> list[tuple[float, tuple[float, ...]]]:
        """(stream time s, lines Hz) each time the notched lines changed."""
        return self._lines.history

    def measured_delay_m(self, max_lag_m: float = 10.0) -> float:
        """Shift [m, along the travel direction] that best aligns the causal
        estimate with the zero-phase band-pass of the same gridded signal,
        measured on the stream so far (the group delay at the band centre
        until 4 of the band's longest wavelengths have passed)."""
        raw = np.concatenate(self._raw_bins) if self._raw_bins else np.zeros(0)
        ok = np.concatenate(self._valid_bins) if self._valid_bins else np.zeros(0, bool)
        return delay_from_bins_m(raw, self.plan, self.config, self._nominal_delay_m, max_lag_m, ok)

    @property
    def delay_m(self) -> float:
        return self.measured_delay_m()

    def finish(self) -> ProfileChunk:
        """Flush the last partial bin; the stream ends."""
        return self._grid_stage(*self._grid.flush())

    def _speed(self, time_ns: np.ndarray, d: np.ndarray, speed_mps: np.ndarray | None) -> np.ndarray:
        if speed_mps is not None:
            v = np.asarray(speed_mps, dtype=np.float64)
            return hold_nan(v[None, :], np.zeros(1))[0]
        # backward difference of distance, low-passed (0.5 s time constant), causal
        prev = self._last_d if self._last_d is not None else d[0]
        raw = np.diff(np.concatenate([[prev], d])) * self.fs
        self._last_d = float(d[-1])
        a = np.exp(-1.0 / (0.5 * self.fs))
        if self._v_z is None:
            self._v_z = np.array([raw[0] * a])
        v, self._v_z = scipy.signal.lfilter([1 - a], [1, -a], raw, zi=self._v_z)
        return v

    def _grid_stage(self, k0: int, vals: np.ndarray, badg: np.ndarray) -> ProfileChunk:
        m = vals.shape[1]
        if m == 0:
            return self._empty()
        # masked bins keep the model's own (continuous) output (NaN: the previous bin):
        # holding a value there and jumping back would step the causal band-pass, and no
        # causal bridge can look ahead; after a stop the filters restart (CausalBand)
        slow = vals[2] < max(self.config.min_speed_mps, 1e-3)
        valid = ~badg & np.isfinite(vals[0])
        est, valid, held = self._band.run(vals[0], valid, slow)
        self._raw_bins.append(held)
        self._valid_bins.append(valid)
        d_grid = self.plan.d0 + self.config.step_m * (k0 + np.arange(m))
        return ProfileChunk(
            distance_m=d_grid,
            chainage_m=self.geometry.chainage(d_grid),
            time_rel_ns=np.round(vals[1]).astype(np.int64),
            speed_mps=vals[2],
            valid=valid,
            estimate_mm=np.where(valid, est, np.nan),
        )

    def _empty(self) -> ProfileChunk:
        z = np.zeros(0)
        return ProfileChunk(z, z, z.astype(np.int64), z, z.astype(bool), z)

    def assemble(self, chunks: list[ProfileChunk]) -> Profile:
        """Concatenate chunks into a :class:`Profile` (chainage increasing)."""
        cat = lambda name: np.concatenate([getattr(c, name) for c in chunks])  # noqa: E731
        delay = self.delay_m
        notes = list(self.plan.notes) + [
            f"causal (streaming) run: measured delay {delay:.2f} m "
            f"(group delay at the band centre: {self._nominal_delay_m:.2f} m)"
        ]
        if self._band.restarts:
            notes.append(f"filters restarted after {self._band.restarts} stop(s)")
        notes += self._lines.notes()
        return finish_profile(
            self.geometry,
            self.config,
            self.params,
            cat("distance_m"),
            cat("time_rel_ns").astype(np.float64),
            cat("speed_mps"),
            cat("valid"),
            cat("estimate_mm"),
            self._t0 or 0,
            notes,
            delay,
            self.line_hz,
        )


class CausalBand:
    """The causal distance-domain stage (revolution notch, band-pass) over
    gridded bins, chunk by chunk, that restarts after a stop: the first valid
    bin after a masked run holding a slow bin (standstill, crawl) starts the
    filters again from steady state at its own value, and the next
    ``plan.edge_bins`` are masked as at the stream's start (the model's
    output during the stop is not the track, and a causal filter cannot
    bridge it).  Masked bins that are not finite hold the previous bin."""

    def __init__(self, plan: Plan) -> None:
        self.plan = plan
        self.z_band = np.zeros((plan.band_sos.shape[0], 2))
        self.z_rev = np.zeros((1, 2))
        self.last_raw = 0.0
        self.n = 0  # bins seen
        self.last_slow = -1  # last masked slow bin (absolute index)
        self.last_valid = -1  # last valid bin
        self.restart_at = 0  # where the filters last (re)started
        self.restarts = 0

    def run(
        self, raw: np.ndarray, valid: np.ndarray, slow: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """raw (m,) gridded model output (NaN allowed), valid (m,), slow (m,) ->
        (estimate (m,), valid (m,), the held pre-band-pass bins (m,))."""
        m = raw.size
        r0 = self.restart_at
        raw = raw.copy()
        for i in np.flatnonzero(~np.isfinite(raw)):
            raw[i] = raw[i - 1] if i > 0 else self.last_raw
        if m:
            self.last_raw = float(raw[-1])
        idx = self.n + np.arange(m)
        last_slow = np.maximum.accumulate(np.where(~valid & slow, idx, self.last_slow))
        prev_valid = np.concatenate(
            [[self.last_valid], np.maximum.accumulate(np.where(valid, idx, self.last_valid))[:-1]]
        )
        restart = valid & (last_slow > prev_valid) & (last_slow >= 0)
        if m:
            self.last_slow = int(last_slow[-1])
            self.last_valid = int(max(self.last_valid, idx[valid].max() if valid.any() else -1))
        est = np.empty(m)
        held = np.empty(m)
        cuts = [0, *np.flatnonzero(restart).tolist(), m]
        for a, b in zip(cuts[:-1], cuts[1:], strict=True):
            if b <= a:
                continue
            if restart[a]:
                self.restart_at = int(idx[a])
                self.restarts += 1
                if self.plan.rev_sos is not None:
                    self.z_rev = scipy.signal.sosfilt_zi(self.plan.rev_sos) * raw[a]
            x = raw[a:b]
            if self.plan.rev_sos is not None:
                x, self.z_rev = scipy.signal.sosfilt(self.plan.rev_sos, x, zi=self.z_rev)
            if restart[a]:
                self.z_band = scipy.signal.sosfilt_zi(self.plan.band_sos) * x[0]
            held[a:b] = x
            est[a:b], self.z_band = scipy.signal.sosfilt(self.plan.band_sos, x, zi=self.z_band)
        ok = valid & np.isfinite(est)
        # the start-up after the stream's start and after every restart
        ok &= idx >= np.maximum.accumulate(np.where(restart, idx, r0)) + self.plan.edge_bins
        self.n += m
        return est, ok, held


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
    [(1000, 7.6), (1000, 7.6), (1000, 7.6), (1000, 7.6), (1000, 7.6), (1000, 7.6)]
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


def delay_from_bins_m(
    raw: np.ndarray,
    plan: Plan,
    config: EstimateConfig,
    nominal_m: float,
    max_lag_m: float = 10.0,
    valid: np.ndarray | None = None,
) -> float:
    """Shift [m, along the travel direction] that best aligns the causal
    band-pass of the gridded (pre-band-pass) bins ``raw`` (n,) with their
    zero-phase band-pass, on the ``valid`` bins (None: all); ``nominal_m``
    until 4 of the band's longest wavelengths have passed."""
    step = config.step_m
    edge = plan.edge_bins
    ok = np.ones(raw.size, bool) if valid is None else np.asarray(valid, bool)
    if ok.sum() < 4 * edge + 10:
        return nominal_m
    raw, ok = raw[-400_000:], ok[-400_000:]  # the last 100 km at 0.25 m: enough, and bounded
    causal = np.where(ok, scipy.signal.sosfilt(plan.band_sos, raw), np.nan)
    zero = np.where(ok, bandpass(config.band, step).apply(raw, zero_phase=True), np.nan)
    return _best_shift_m(causal[edge:-edge], zero[edge:-edge], step, max_lag_m)


def _best_shift_m(late: np.ndarray, early: np.ndarray, step_m: float, max_lag_m: float) -> float:
    """Shift L [m] maximising sum late[i] early[i - L] (``late`` lags ``early`` by L), sub-bin."""
    n = int(round(max_lag_m / step_m))
    ok = np.isfinite(late) & np.isfinite(early)
    a = np.where(ok, late, 0.0)
    b = np.where(ok, early, 0.0)
    lags = np.arange(-n, n + 1)
    xc = np.array(
        [
            np.dot(a[max(k, 0) : a.size + min(k, 0)], b[max(-k, 0) : b.size - max(k, 0)])
            for k in range(-n, n + 1)
        ]
    )
    i = int(np.argmax(xc))
    d = 0.0
    if 0 < i < lags.size - 1:
        y0, y1, y2 = xc[i - 1 : i + 2]
        den = y0 - 2 * y1 + y2
        d = 0.5 * (y0 - y2) / den if den != 0 else 0.0
    return float((lags[i] + d) * step_m)


def line_follower(config: EstimateConfig, fs_hz: float, n_in: int) -> LineFollower:
    """The causal line notches ``config`` asks for (none when notches are off)."""
    on = config.use_notches and config.line_hz is not None
    track = on and config.line_hz == "auto"
    fixed = float(config.line_hz) if on and not track else None  # type: ignore[arg-type]
    return LineFollower(fs_hz, n_in, fixed, track)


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
