"""The streaming estimate: causal, chunk by chunk with carried filter state, as
on board; a known delay, reported in metres."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.signal

from estimator.bands import bandpass
from estimator.gaps import fill_gaps, fill_reach, nan_runs
from estimator.gridding import Gridder
from estimator.inputs import band_low_hz, extend_forward, gap_fill_orders, model_settle_s, restart_mask
from estimator.lines import (
    LINE_UPDATE_S,
    LINE_WINDOW_S,
    detect_lines_hz,
    lines_sos,
    same_lines,
)
from estimator.models import VehicleParams
from estimator.models.base import ModelSpec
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
from schemas.errors import ParameterError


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
    the true position by :attr:`delay_m`.  Dropouts are filled as the batch
    fills them (:class:`DropoutFill`): the short ones (<= ``max_gap_s``) by
    :func:`estimator.gaps.fill_gaps`, with a bounded look-ahead (samples
    after a short dropout are held back until its fill is known: up to
    :attr:`lookahead_bound_s`, 0.55 s at the defaults, after an isolated
    one, until the last one's after a cluster, none away from dropouts;
    :attr:`lookahead` measures it), the long ones held at the last
    value and masked, and after them and after the stream's start (the
    model starts from rest) the model's settling is masked as the batch
    masks it (:func:`causal_settle_s`: the model's own time with
    ``gap_settle="model"``, also where its look-back, coach10's rear bogie,
    meets them; ``gap_settle_s`` with "fixed").  No bin is changed
    after it is returned.  With notches on and ``config.line_hz="auto"`` the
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
        self._fill = DropoutFill(config, self.fs, self.n_in)
        self._has_speed: bool | None = None
        self._ahead_max_s = self._ahead_max_m = self._ahead_sum_s = 0.0
        self._ahead_n = 0
        self._u0: np.ndarray | None = None
        self._z_model: list[np.ndarray] | None = None
        self._dmax = -np.inf
        self._t0: int | None = None
        self._v_z: np.ndarray | None = None
        self._last_d: float | None = None
        self._grid = Gridder(self.plan.model.n_out, self.plan.d0, config.step_m)
        self._band = CausalBand(self.plan)
        self._hist_d: np.ndarray | None = None
        # the model restarts after a long dropout and at the stream's start (from rest,
        # not from the moving vehicle's state), so it settles first: "model" masks its
        # own settling time from the first sample and where its look-back meets them;
        # "fixed" gap_settle_s, the stream starting as a dropout ends
        self._look_back = config.gap_settle == "model"
        self.settle_s = causal_settle_s(config, self.plan.spec, params, self.fs)
        self._n_settle = int(round(self.settle_s * self.fs))
        # sample index of the last restart seen (None: none yet)
        self._last_bad: int | None = None if self._look_back else -1
        self._n_seen = 0
        self._hist_u: np.ndarray | None = None
        self._hist_hit: np.ndarray | None = None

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
        if self._has_speed is None:
            self._has_speed = speed_mps is not None
        if self._has_speed != (speed_mps is not None):
            raise ParameterError("speed_mps given in some chunks and None in others: give it always or never")
        if self._t0 is None:
            self._t0 = int(time_ns[0])
        u = self.plan.spec.inputs(forces)
        return self._consume(self._fill.push(u, time_ns, distance_m, speed_mps))

    def _consume(self, rel: Released) -> ProfileChunk:
        """The samples the dropout fill let through, through the model onto the grid."""
        if rel.time_ns.size == 0:
            return self._empty()
        cfg = self.config
        time_ns, distance_m, u = rel.time_ns, rel.distance_m, rel.u
        d = np.fmax.accumulate(np.concatenate([[self._dmax], distance_m]))[1:]
        d = np.where(np.isfinite(d), d, 0.0)
        self._dmax = float(d[-1])
        hit = rel.long
        if self._look_back and self._n_seen == 0:
            hit = hit.copy()
            hit[0] = True  # the stream's start: the model starts from rest
        u, hit = self._expand(u, d, hit)
        bad_t = self._settle(hit)
        if self._u0 is None:
            self._u0 = u[:, 0].copy()
        u = u - self._u0[:, None]
        u = self._lines.apply(u)
        y, self._z_model = self.plan.model.apply(u, self._z_model)
        speed = self._speed(time_ns, d, rel.speed_mps)
        self._count_lookahead(rel.held, speed)
        bad_t |= ~(speed >= max(cfg.min_speed_mps, 1e-3))
        t_rel = (time_ns - self._t0).astype(np.float64)
        pos = [d + off for off in self.plan.offsets_m]
        rows = [np.vstack([1e3 * y[i], t_rel, speed]) for i in range(y.shape[0])]
        return self._grid_stage(*self._grid.push(pos, rows, bad_t))

    def _count_lookahead(self, held: np.ndarray, speed: np.ndarray) -> None:
        if not held.size:
            return
        s = held / self.fs
        self._ahead_max_s = max(self._ahead_max_s, float(s.max()))
        self._ahead_max_m = max(self._ahead_max_m, float(np.max(s * np.abs(speed))))
        self._ahead_sum_s += float(s.sum())
        self._ahead_n += s.size

    @property
    def lookahead_bound_s(self) -> float:
        """The longest the dropout fill holds a sample back after an isolated
        short dropout [s]: one of ``max_gap_s`` waits for
        :func:`estimator.gaps.fill_reach` samples after it (dropouts closer
        than that to each other are filled together and wait for the last)."""
        return self._fill.bound / self.fs

    @property
    def lookahead(self) -> tuple[float, float, float]:
        """Measured so far: (longest look-ahead [s], its mean over the samples
        let through [s], the longest in track length [m]): how long after a
        sample arrived the model could consume it (the wait for a short
        dropout's fill), on top of the chunk's own wait and the causal
        filters' :attr:`delay_m`.  Depends on the samples only, not on the chunking."""
        mean = self._ahead_sum_s / self._ahead_n if self._ahead_n else 0.0
        return self._ahead_max_s, mean, self._ahead_max_m

    def _settle(self, bad: np.ndarray) -> np.ndarray:
        """The restarts ``bad`` (long dropout samples, the stream's start, where
        the look-back sees them), and :attr:`settle_s` after each (the model
        rings from the held value, and from rest); the count since the last
        restart carries across chunks."""
        last = None if self._last_bad is None else self._last_bad - self._n_seen
        out = extend_forward(bad, self._n_settle, last)
        if bad.any():
            self._last_bad = self._n_seen + int(np.flatnonzero(bad)[-1])
        self._n_seen += bad.size
        return out

    def _expand(self, u: np.ndarray, d: np.ndarray, hit: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The model's inputs from the measured ones, keeping just enough history
        (one bogie spacing and a little) for models that look back in distance;
        and the restarts ``hit`` (n,) with the samples whose look-back sees one
        (as :func:`estimator.inputs.restart_mask` on the whole record; only
        with ``gap_settle="model"``)."""
        spec = self.plan.spec
        if not spec.uses_history:
            return u, hit
        if self._hist_d is None:
            hd, hu, hh = d, u, hit
        else:
            assert self._hist_u is not None and self._hist_hit is not None
            hd, hu = np.concatenate([self._hist_d, d]), np.hstack([self._hist_u, u])
            hh = np.concatenate([self._hist_hit, hit])
        full = spec.expand(hu, hd, self.params)[:, -d.size :]
        if self._look_back and hh.any():
            seen = spec.expand(
                np.repeat(hh[None, :].astype(np.float64), hu.shape[0], axis=0), hd, self.params
            )
            hit = hit | (seen[:, -d.size :] > 0).any(axis=0)
        back = spec.history_m(self.params) + 5.0
        keep = hd >= hd[-1] - back
        first = max(int(np.argmax(keep)) - 1, 0)
        if hd[0] >= hd[-1] - back:  # the stream's start is still needed (values before it clamp to it)
            first = 0
        self._hist_d, self._hist_u, self._hist_hit = hd[first:], hu[:, first:], hh[first:]
        return full, hit

    @property
    def line_hz(self) -> float | None:
        """The strongest line notched now (None: none)."""
        return self._lines.line_hz

    @property
    def line_history(self) -> list[tuple[float, tuple[float, ...]]]:
        """(stream time s, lines Hz) each time the notched lines changed."""
        return self._lines.history

    def measured_delay_m(self, max_lag_m: float | None = None) -> float:
        """Shift [m, along the travel direction] that best aligns the causal
        estimate with the zero-phase band-pass of the same gridded signal,
        measured on the stream so far (the group delay at the band centre
        until 4 of the band's longest wavelengths have passed), searched
        within ``max_lag_m`` (None: the band's longest wavelength)."""
        raw = np.concatenate(self._raw_bins) if self._raw_bins else np.zeros(0)
        ok = np.concatenate(self._valid_bins) if self._valid_bins else np.zeros(0, bool)
        return delay_from_bins_m(raw, self.plan, self.config, self._nominal_delay_m, max_lag_m, ok)

    @property
    def delay_m(self) -> float:
        return self.measured_delay_m()

    def finish(self) -> ProfileChunk:
        """The samples still held back (their fill now known: the stream ends)
        and the last partial bin."""
        if self._t0 is None:
            return self._grid_stage(*self._grid.flush())
        return cat_chunks([self._consume(self._fill.finish()), self._grid_stage(*self._grid.flush())])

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
        ahead_s, mean_s, ahead_m = self.lookahead
        notes = list(self.plan.notes) + [
            settle_note(self.config, self.settle_s),
            f"causal (streaming) run: measured delay {delay:.2f} m "
            f"(group delay at the band centre: {self._nominal_delay_m:.2f} m)",
            f"dropout fill look-ahead: up to {ahead_s:.3f} s ({ahead_m:.1f} m), mean {mean_s:.4f} s "
            f"(bound {self.lookahead_bound_s:.3f} s)",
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


def causal_settle_s(config: EstimateConfig, spec: ModelSpec, params: VehicleParams, fs_hz: float) -> float:
    """How long [s] the causal paths (streaming and the batch causal one) mask
    after each long dropout and after the start: with ``config.gap_settle``
    "model" the model's own settling time, as the batch
    (:func:`estimator.inputs.model_settle_s`), else ``config.gap_settle_s``."""
    if config.gap_settle == "model":
        return model_settle_s(spec, params, fs_hz, config.highpass_hz, band_low_hz(config))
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


def cat_chunks(chunks: list[ProfileChunk]) -> ProfileChunk:
    """Consecutive chunks as one."""
    return ProfileChunk(
        *(np.concatenate([getattr(c, f) for c in chunks]) for f in ProfileChunk.__dataclass_fields__)
    )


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


def delay_from_bins_m(
    raw: np.ndarray,
    plan: Plan,
    config: EstimateConfig,
    nominal_m: float,
    max_lag_m: float | None = None,
    valid: np.ndarray | None = None,
) -> float:
    """Shift [m, along the travel direction] that best aligns the causal
    band-pass of the gridded (pre-band-pass) bins ``raw`` (n,) with their
    zero-phase band-pass, on the ``valid`` bins (None: all), within
    ``max_lag_m`` (None: the band's longest wavelength; the two-pass causal
    band-pass lags by ~11 m on D1); ``nominal_m`` until 4 of the band's
    longest wavelengths have passed."""
    step = config.step_m
    if max_lag_m is None:
        max_lag_m = config.band.wavelengths_m[1]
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
