"""The streaming estimate: causal, chunk by chunk with carried filter state, as
on board; a known delay, reported in metres."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.signal

from estimator.gridding import Gridder
from estimator.inputs import extend_forward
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
    the true position by :attr:`delay_m` (the causal band-pass).  Dropouts
    are held at the last value and masked; the line to notch in time must be
    given (``config.line_hz`` a number or None), it cannot be detected from
    a stream.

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
        if config.line_hz == "auto":
            raise ParameterError(
                "streaming needs line_hz as a number or None (it cannot detect a line from a stream)"
            )
        self.config, self.geometry, self.params, self.fs = config, geometry, params, float(fs_hz)
        self.plan = make_plan(params, geometry, config, self.fs, config.line_hz)  # type: ignore[arg-type]
        self.delay_m = causal_delay_m(config)
        self.n_in = self.plan.model.n_in - (2 if self.plan.spec.uses_history else 0)
        self._u0: np.ndarray | None = None
        self._hold: np.ndarray | None = None
        self._z_line = [np.zeros((1, 2)) for _ in range(self.plan.model.n_in)]
        self._z_model: list[np.ndarray] | None = None
        self._dmax = -np.inf
        self._t0: int | None = None
        self._v_z: np.ndarray | None = None
        self._last_d: float | None = None
        self._grid = Gridder(self.plan.model.n_out, self.plan.d0, config.step_m)
        self._z_rev = np.zeros((1, 2))
        self._z_band = np.zeros((self.plan.band_sos.shape[0], 2))
        self._last_valid_raw = 0.0
        self._n_bins = 0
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
        u = _hold_nan(u, self._hold)
        self._hold = u[:, -1].copy()
        d = np.fmax.accumulate(np.concatenate([[self._dmax], distance_m]))[1:]
        d = np.where(np.isfinite(d), d, 0.0)
        self._dmax = float(d[-1])
        u = self._expand(u, d)
        if self._u0 is None:
            self._u0 = u[:, 0].copy()
        u = u - self._u0[:, None]
        if self.plan.line_sos is not None:
            for j in range(u.shape[0]):
                u[j], self._z_line[j] = scipy.signal.sosfilt(self.plan.line_sos, u[j], zi=self._z_line[j])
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

    def finish(self) -> ProfileChunk:
        """Flush the last partial bin; the stream ends."""
        return self._grid_stage(*self._grid.flush())

    def _speed(self, time_ns: np.ndarray, d: np.ndarray, speed_mps: np.ndarray | None) -> np.ndarray:
        if speed_mps is not None:
            v = np.asarray(speed_mps, dtype=np.float64)
            return _hold_nan(v[None, :], np.zeros(1))[0]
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
        raw = vals[0].copy()
        valid = ~badg & np.isfinite(raw)
        # masked bins keep the model's own (continuous) output: holding a value there and
        # jumping back would step the causal band-pass, and no causal bridge can look ahead
        for i in np.flatnonzero(~np.isfinite(raw)):
            raw[i] = raw[i - 1] if i > 0 else self._last_valid_raw
        self._last_valid_raw = raw[-1]
        if self.plan.rev_sos is not None:
            raw, self._z_rev = scipy.signal.sosfilt(self.plan.rev_sos, raw, zi=self._z_rev)
        est, self._z_band = scipy.signal.sosfilt(self.plan.band_sos, raw, zi=self._z_band)
        idx = self._n_bins + np.arange(m)
        valid &= idx >= self.plan.edge_bins  # the causal filters' start-up
        self._n_bins += m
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
        notes = list(self.plan.notes) + [f"causal (streaming) run: known delay {self.delay_m:.2f} m"]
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
            self.delay_m,
            self.config.line_hz if self.plan.line_sos is not None else None,  # type: ignore[arg-type]
        )


def _hold_nan(u: np.ndarray, hold: np.ndarray) -> np.ndarray:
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
