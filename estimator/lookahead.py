"""The held-back (fixed-lag) stream: the batch estimate, emitted block by block
once a known look-ahead of data past each block is in.

The causal stream (:class:`estimator.streaming.StreamingEstimator`) emits a
bin as soon as it is gridded, so it can only apply causal filters: notches
at the tracked lines, the causal 5 s of the equalizer, a causal band-pass
(a ~11 m delay).  This one waits: the recording is cut into blocks of
``block_s`` seconds (by sample index, so the cut does not depend on how the
stream is chunked); block j's bins are emitted once the data run
``ahead_s`` seconds past the block's end *and* ``ahead_m`` metres of track
past it under the rearmost wheelset (or ``ahead_m / min_speed_mps`` seconds
have passed: below that speed the bins are masked anyway).  They are then
computed by the batch estimate itself (:func:`estimator.batch.estimate_profile`,
zero-phase: the line canceller, the whole equalizer G, the zero-phase
band-pass, the batch's masks) on a window of the recording from
``history_s`` before the block to the end of its look-ahead, and only the
block's bins are kept.  A bin is computed once and never changed.

What it does not share with the batch over the whole record: the lines are
looked for in the window (the batch looks at a minute centred on each 10 s
block), the model starts from rest ``history_s`` before the block (the batch
from the run's start: the window's start is masked as the run's start is,
and ``history_s`` keeps that mask out of the block), and the decimation
factor is the window's.  How close it comes is measured (docs/accuracy-log.md
"Streaming").
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from estimator.batch import batch_inputs, estimate_prepared
from estimator.lines import detect_lines
from estimator.models import VehicleParams
from estimator.profile import EstimateConfig, Geometry, Profile, finish_profile, make_plan
from estimator.streaming import ProfileChunk, cat_chunks, check_chunk
from schemas.errors import ParameterError


@dataclass(frozen=True)
class Lookahead:
    """How far a held-back stream waits before it emits a block.

    ahead_s: data past the block's end [s]; ahead_m: track past the block's
    last bin under the rearmost wheelset [m] (waived after ``ahead_m /
    min_speed_mps`` seconds: a stop); block_s: the block length [s] (a bin
    waits between ahead and ahead + block); history_s: the data before a
    block its window starts with [s] (the model starts from rest there);
    lines_s: the lines are looked for on this much of the stream before the
    window's end [s] (at least the 24 s :func:`estimator.lines.detect_lines` needs);
    wait_lines: the first bins wait until the first ``lines_s`` are in and take
    the lines found there (False: they go out as soon as their look-ahead is
    in, with the lines found on the stream so far: none before its first 24 s;
    the bins of every window that ends after ``lines_s`` are the same either way).
    """

    ahead_s: float = 2.0
    ahead_m: float = 40.0
    block_s: float = 3.0
    history_s: float = 12.0
    lines_s: float = 30.0
    wait_lines: bool = True

    def __post_init__(self) -> None:
        for name in ("ahead_s", "ahead_m", "history_s", "lines_s"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v >= 0):
                raise ParameterError(f"look-ahead {name} {v!r} must be >= 0")
        if not (np.isfinite(self.block_s) and self.block_s > 0):
            raise ParameterError(f"look-ahead block_s {self.block_s!r} must be > 0")

    def summary(self) -> str:
        return (
            f"held back {self.ahead_s:g} s and {self.ahead_m:g} m past each {self.block_s:g} s block, "
            f"{self.history_s:g} s of history"
            + ("" if self.wait_lines else "; the first bins not held for the lines")
        )


class LookaheadEstimator:
    """Held-back streaming estimate (module docstring): :meth:`push` chunks as
    :class:`estimator.streaming.StreamingEstimator`; each returns the bins
    whose look-ahead is complete, in travel order, which no later push
    changes; :meth:`finish` the rest.  The output depends on the samples
    only, not on the chunking.  :attr:`waited` measures the look-ahead each
    emitted bin had.

    Examples
    --------
    >>> from estimator.models.coach10 import Coach10Params
    >>> la = LookaheadEstimator(Coach10Params(), Geometry(), EstimateConfig(line_hz=None), 1000.0)
    >>> la.delay_m
    0.0
    """

    def __init__(
        self,
        params: VehicleParams,
        geometry: Geometry,
        config: EstimateConfig,
        fs_hz: float,
        lookahead: Lookahead | None = None,
    ) -> None:
        self.params, self.geometry, self.config, self.fs = params, geometry, config, float(fs_hz)
        self.lookahead = lookahead or Lookahead()
        la = self.lookahead
        plan = make_plan(params, geometry, config, self.fs, None)
        self._d0, self._step = plan.d0, config.step_m
        self._rear_m = float(np.min(plan.offsets_m))  # the rearmost output point (negative: behind)
        self._n_block = max(int(round(la.block_s * self.fs)), 1)
        self._n_ahead = int(round(la.ahead_s * self.fs))
        self._n_wait_max = max(
            self._n_ahead, int(np.ceil(la.ahead_m / max(config.min_speed_mps, 1e-3) * self.fs))
        )
        self._n_hist = int(round(la.history_s * self.fs))
        # the buffered recording: samples [self._i0, self._i0 + len) of the stream
        self._i0 = 0
        self._t: np.ndarray = np.zeros(0, np.int64)
        self._f: np.ndarray = np.zeros((4, 0))
        self._d: np.ndarray = np.zeros(0)  # running maximum of the raw distance (NaN held)
        self._d_raw: np.ndarray = np.zeros(0)
        self._v: np.ndarray | None = None
        self._has_speed: bool | None = None
        self._dmax = -np.inf
        self._t0: int | None = None
        self._block = 0  # the next block to emit
        self._next_k: int | None = None  # the next grid index to emit
        self._waited_m: list[np.ndarray] = []
        self._waited_s: list[np.ndarray] = []
        self._windows = 0
        self._notes: list[str] = []
        self._line_hz: float | None = None
        # the lines are looked for on the last minute before each window's end (the batch:
        # the minute centred on each 10 s), the sum of the model's measured inputs
        self._find_lines = config.use_lines and config.line_hz == "auto"
        self._n_lines = int(round(la.lines_s * self.fs))
        self._s0 = 0
        self._sum = np.zeros(0)

    # -- input -------------------------------------------------------------------------------

    def push(
        self,
        time_ns: np.ndarray,
        forces_n: np.ndarray,
        distance_m: np.ndarray,
        speed_mps: np.ndarray | None,
    ) -> ProfileChunk:
        """One chunk: time_ns (n,), forces_n (4, n) [N], distance_m (n,) [m], speed_mps (n,) or None."""
        time_ns, forces, distance_m, self._has_speed = check_chunk(
            time_ns, forces_n, distance_m, speed_mps, self._has_speed
        )
        if time_ns.size == 0:
            return self._empty()
        if self._t0 is None:
            self._t0 = int(time_ns[0])
        run = np.fmax.accumulate(np.concatenate([[self._dmax], distance_m]))[1:]
        self._dmax = float(run[-1])
        self._t = np.concatenate([self._t, time_ns.astype(np.int64)])
        self._f = np.hstack([self._f, forces])
        self._d = np.concatenate([self._d, run])
        self._d_raw = np.concatenate([self._d_raw, distance_m])
        if speed_mps is not None:
            v = np.asarray(speed_mps, dtype=np.float64)
            self._v = v.copy() if self._v is None else np.concatenate([self._v, v])
        if self._find_lines:
            self._sum = np.concatenate([self._sum, np.sum(self.config.spec.inputs(forces), axis=0)])
        out = []
        while (e := self._ready()) is not None:
            out.append(self._emit(e, last=False))
        return cat_chunks(out) if out else self._empty()

    def finish(self) -> ProfileChunk:
        """Every bin not yet emitted (the stream ends: no more look-ahead to wait for)."""
        if self._t0 is None or self._t.size == 0:
            return self._empty()
        return self._emit(self._i0 + self._t.size, last=True)

    # -- blocks ------------------------------------------------------------------------------

    def _cut_m(self, j: int) -> float:
        """Block j's first bin [m, travelled distance]: where the rearmost wheelset
        was at the block's first sample (-inf before the stream's start)."""
        i = j * self._n_block - self._i0
        if j == 0 or i < 0:
            return -np.inf
        return float(self._d[i]) + self._rear_m if np.isfinite(self._d[i]) else -np.inf

    def _ready(self) -> int | None:
        """The end (exclusive, stream sample index) of the next block's window,
        if its look-ahead is in; None otherwise."""
        end = (self._block + 1) * self._n_block  # the block's end
        n = self._i0 + self._t.size
        if n <= end:
            return None
        first = end + self._n_ahead  # the earliest the window may end
        if n <= first or (self._find_lines and self.lookahead.wait_lines and n < self._n_lines):
            return None  # (at the start, the first lines_s are in before a bin goes out)
        need = self._cut_m(self._block + 1) - self._rear_m + self.lookahead.ahead_m
        seg = self._d[first - self._i0 :]
        hit = np.flatnonzero(seg >= need)
        if hit.size:
            e = first + int(hit[0]) + 1
        elif n > end + self._n_wait_max:
            e = end + self._n_wait_max + 1
        else:
            return None
        return min(max(e, first + 1), end + self._n_wait_max + 1)

    def _emit(self, e: int, *, last: bool) -> ProfileChunk:
        """Block ``self._block``'s bins (``last``: every bin left), from the batch
        estimate on the window [block start - history, e)."""
        j = self._block
        lo_m = self._cut_m(j)
        hi_m = np.inf if last else self._cut_m(j + 1)
        s = max(j * self._n_block - self._n_hist, 0)
        t_start = int(self._t[s - self._i0])
        prof = self._window(s, e, last)
        self._block += 1
        # the buffer keeps what the next block's window needs
        keep = max(self._block * self._n_block - self._n_hist, 0)
        if keep > self._i0:
            cut = keep - self._i0
            self._t, self._f, self._d, self._d_raw = (
                self._t[cut:],
                self._f[:, cut:],
                self._d[cut:],
                self._d_raw[cut:],
            )
            if self._v is not None:
                self._v = self._v[cut:]
            self._i0 = keep
        if self._find_lines and keep - self._n_lines > self._s0:
            cut = keep - self._n_lines - self._s0
            self._sum, self._s0 = self._sum[cut:], self._s0 + cut
        if prof is None:
            return self._empty()
        d_bins = self.geometry.sign * (prof.chainage_m - self.geometry.start_chainage_m)
        order = np.argsort(d_bins, kind="stable")
        k = np.round((d_bins[order] - self._d0) / self._step).astype(np.int64)
        d_grid = self._d0 + self._step * k
        take = (d_grid >= lo_m) & (d_grid < hi_m)
        if self._next_k is not None:
            take &= k >= self._next_k
        if not take.any():
            return self._empty()
        k_lo = int(k[take][0]) if self._next_k is None else self._next_k
        k_hi = int(k[take][-1]) + 1
        m = k_hi - k_lo
        # every grid index from the last emitted on (those the window lacks: masked)
        est = np.full(m, np.nan)
        valid = np.zeros(m, bool)
        t_rel = np.full(m, -1, np.int64)
        speed = np.full(m, np.nan)
        sel = order[take]
        idx = k[take] - k_lo
        inside = (idx >= 0) & (idx < m)
        sel, idx = sel[inside], idx[inside]
        est[idx] = prof.estimate_mm[sel]
        valid[idx] = prof.valid[sel]
        assert self._t0 is not None  # bins no sample fell in have the window's start - 1
        t_rel[idx] = np.where(prof.time_ns[sel] >= t_start, prof.time_ns[sel] - self._t0, -1)
        speed[idx] = prof.speed_mps[sel]
        self._next_k = k_hi
        grid = self._d0 + self._step * (k_lo + np.arange(m))
        if not last:
            self._count_wait(grid, t_rel, e)
        return ProfileChunk(
            distance_m=grid,
            chainage_m=self.geometry.chainage(grid),
            time_rel_ns=t_rel,
            speed_mps=speed,
            valid=valid,
            estimate_mm=np.where(valid, est, np.nan),
        )

    def _window(self, s: int, e: int, last: bool) -> Profile | None:
        """The batch estimate of stream samples [s, e) (None: too short for the band)."""
        a, b = s - self._i0, e - self._i0
        if b - a < 2:
            return None
        v = None if self._v is None else self._v[a:b]
        try:
            x = batch_inputs(
                self._t[a:b],
                self._f[:, a:b],
                self._d_raw[a:b],
                v,
                self.params,
                self.config,
                lines_hz=self._lines_before(e) if self._find_lines else None,
            )
            ends = (s > 0, not last)  # a cut inside the run, not its own start / end
            prof = estimate_prepared(x, self.params, self.geometry, self.config, inner_ends=ends)
        except ParameterError as exc:
            if "too short for band" in exc.problem or "too few" in exc.problem:
                return None
            raise
        self._windows += 1
        if prof.line_hz is not None:
            self._line_hz = prof.line_hz
        return prof

    def _lines_before(self, e: int) -> tuple[float, ...]:
        """The lines [Hz] in the ``lines_s`` of the stream before sample ``e`` (dropouts
        bridged linearly, as :func:`estimator.lines.resolve_lines` bridges them)."""
        if self.lookahead.wait_lines:
            e = max(e, self._n_lines)  # at the start: the first lines_s of the stream
        seg = self._sum[max(e - self._n_lines - self._s0, 0) : e - self._s0]
        good = np.isfinite(seg)
        if good.sum() < 2:
            return ()
        idx = np.arange(seg.size)
        return tuple(f.hz for f in detect_lines(np.interp(idx, idx[good], seg[good]), self.fs))

    def _count_wait(self, grid: np.ndarray, t_rel: np.ndarray, e: int) -> None:
        """The look-ahead each emitted bin had: track under the rearmost wheelset
        past it in its window [m], and the time from its own time stamp to the
        last sample in when it was sent [s]."""
        i = min(e, self._i0 + self._t.size) - 1 - self._i0
        if i < 0:
            return
        assert self._t0 is not None
        d_in = float(self._d[i]) + self._rear_m  # what the window saw past the bin
        t_in = float(self._t[-1] - self._t0)  # when it was sent: the last sample in
        self._waited_m.append(d_in - grid)
        ok = t_rel >= 0
        self._waited_s.append((t_in - t_rel[ok]) / 1e9)

    @property
    def waited(self) -> tuple[float, float, float, float]:
        """Measured over the bins emitted by :meth:`push` so far (not :meth:`finish`,
        whose bins waited for the stream's end): (shortest look-ahead [m] of
        track under the rearmost wheelset past the bin in its window, its mean
        [m], the longest wait [s] from the bin's own time stamp to the last
        sample in when it was sent, its mean [s]; the start waits for the
        lines' first ``lines_s``)."""
        m = np.concatenate(self._waited_m) if self._waited_m else np.zeros(0)
        s = np.concatenate(self._waited_s) if self._waited_s else np.zeros(0)
        if not m.size:
            return 0.0, 0.0, 0.0, 0.0
        return (
            float(m.min()),
            float(m.mean()),
            float(s.max()) if s.size else 0.0,
            float(s.mean()) if s.size else 0.0,
        )

    @property
    def rear_offset_m(self) -> float:
        """The rearmost output point relative to the odometry reference [m] (negative: behind)."""
        return self._rear_m

    @property
    def delay_m(self) -> float:
        """The output's shift [m]: none, its filters are the batch's zero-phase
        ones (the stream's wait is :attr:`waited`)."""
        return 0.0

    @property
    def line_hz(self) -> float | None:
        """The strongest line of the last window that had one (None: none)."""
        return self._line_hz

    def _empty(self) -> ProfileChunk:
        z = np.zeros(0)
        return ProfileChunk(z, z, z.astype(np.int64), z, z.astype(bool), z)

    def assemble(self, chunks: list[ProfileChunk]) -> Profile:
        """Concatenate chunks into a :class:`Profile` (chainage increasing)."""
        c = cat_chunks(chunks) if chunks else self._empty()
        min_m, mean_m, max_s, mean_s = self.waited
        notes = [
            f"held-back (look-ahead) stream: {self.lookahead.summary()}; the batch estimate on "
            f"{self._windows} windows, zero-phase (no delay)",
            f"measured look-ahead: at least {min_m:.1f} m (mean {mean_m:.1f} m) of track under the "
            f"rearmost wheelset past each bin; waited up to {max_s:.2f} s (mean {mean_s:.2f} s)",
        ]
        if self.config.equalizer is not None:
            eq = self.config.equalizer
            notes.append(
                f"equalizer applied (zero-phase, in each window): {eq.n_bands} bands, "
                f"{eq.edges_hz[0]:g}-{eq.edges_hz[-1]:g} Hz"
            )
        return finish_profile(
            self.geometry,
            self.config,
            self.params,
            c.distance_m,
            c.time_rel_ns.astype(np.float64),
            c.speed_mps,
            c.valid,
            c.estimate_mm,
            self._t0 or 0,
            notes,
            self.delay_m,
            self.line_hz,
        )
