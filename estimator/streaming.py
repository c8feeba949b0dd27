"""The streaming estimate: causal, chunk by chunk with carried filter state, as
on board; a known delay, reported in metres."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.signal

from estimator.causal_band import CausalBand, delay_from_bins_m
from estimator.causal_gaps import DropoutFill, Released, causal_settle_s, hold_nan, settle_note
from estimator.correction import CausalEqualizer, equalizer_notes
from estimator.gridding import Gridder
from estimator.inputs import extend_forward
from estimator.line_follow import line_follower
from estimator.models import VehicleParams
from estimator.profile import (
    EstimateConfig,
    Geometry,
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
    after it is returned.  With the lines on (``config.use_lines``) and
    ``config.line_hz="auto"`` the narrow lines are tracked continuously
    (:class:`LineTracker`: re-detected every ``LINE_UPDATE_S`` on the last
    ``LINE_WINDOW_S``) and taken out of the measured inputs by causal
    notches that follow them; a number fixes one, None turns it off.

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
        self._nominal_delay_m = causal_delay_m(config)
        self._raw_bins: list[np.ndarray] = []
        self._valid_bins: list[np.ndarray] = []
        self.n_in = self.plan.model.n_in - (2 if self.plan.spec.uses_history else 0)
        # the lines come out of the measured inputs (the rear bogie's are made from them)
        self._lines = line_follower(config, self.fs, self.n_in)
        self._u0_meas: np.ndarray | None = None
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
        # the equalizer's causal part (estimator.correction), its input history carried
        self._eq = (
            None
            if config.equalizer is None
            else CausalEqualizer(config.equalizer, self.fs, self.plan.model.n_out)
        )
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
        time_ns, forces, distance_m, self._has_speed = check_chunk(
            time_ns, forces_n, distance_m, speed_mps, self._has_speed
        )
        if time_ns.size == 0:
            return self._empty()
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
        if self._u0_meas is None:
            self._u0_meas = u[:, 0].copy()
        u = self._lines.apply(u - self._u0_meas[:, None])
        u, hit = self._expand(u, d, hit)
        bad_t = self._settle(hit)
        if self._u0 is None:
            self._u0 = u[:, 0].copy()
        u = u - self._u0[:, None]
        y, self._z_model = self.plan.model.apply(u, self._z_model)
        if self._eq is not None:
            y = self._eq.push(y)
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
        notes += equalizer_notes(self.config)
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


def cat_chunks(chunks: list[ProfileChunk]) -> ProfileChunk:
    """Consecutive chunks as one."""
    return ProfileChunk(
        *(np.concatenate([getattr(c, f) for c in chunks]) for f in ProfileChunk.__dataclass_fields__)
    )


def check_chunk(
    time_ns: np.ndarray,
    forces_n: np.ndarray,
    distance_m: np.ndarray,
    speed_mps: np.ndarray | None,
    has_speed: bool | None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, bool | None]:
    """One pushed chunk as arrays, checked (:func:`check_inputs`), and whether the stream
    has a speed channel: ``has_speed`` as known before it (None: no sample yet); a
    stream gives ``speed_mps`` in every chunk or in none."""
    time_ns = np.asarray(time_ns)
    forces = np.atleast_2d(np.asarray(forces_n, dtype=np.float64))
    distance_m = np.asarray(distance_m, dtype=np.float64)
    check_inputs(time_ns, forces, distance_m, speed_mps)
    if time_ns.size == 0:
        return time_ns, forces, distance_m, has_speed
    if has_speed is not None and has_speed != (speed_mps is not None):
        raise ParameterError("speed_mps given in some chunks and None in others: give it always or never")
    return time_ns, forces, distance_m, speed_mps is not None
