"""From forces in time to a longitudinal-level profile in distance.

    forces (4, n) --model inputs (sum, or front/rear sums)--> [~8 Hz line notch, time]
    --model + 0.1 Hz high-pass (time)--> rail level under each output point (t)
    odometry --> travelled distance of each output point --> 0.25 m bins (averaged:
    the anti-alias) --> mean of the outputs --> [once-per-revolution notch, distance]
    --> EN 13848 band-pass in distance --> profile [mm]

The band-pass runs in the distance domain, so it is fixed in wavelength
whatever the speed; the model runs in time, where its dynamics are.

Two ways to run: batch (:func:`estimate_profile`, zero-phase filters, no
delay) and streaming (:class:`StreamingEstimator`, causal, chunk by chunk
with carried filter state; ``estimate_profile(..., causal=True)`` is the
same computation in one chunk).  Streaming has a known delay, reported in
metres: the group delay of the causal distance-domain filters at the band's
centre wavelength.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Any, Literal

import numpy as np
import scipy.signal

from estimator import halfcoach3
from estimator.bands import Band, bandpass
from estimator.gaps import bridge
from estimator.inputs import prepare_inputs, resolve_line, sample_rate_hz
from estimator.lines import LINE_WIDTH_HZ, notch_sos
from estimator.models import DEFAULT_MODEL, MODELS, ModelSpec, TimeFilter, get_model
from estimator.params import _PositiveParams
from schemas.errors import ParameterError

__all__ = [
    "MODELS",
    "EstimateConfig",
    "Geometry",
    "Profile",
    "StreamingEstimator",
    "estimate_profile",
    "filter_reference",
]

REV_NOTCH_WIDTH = 0.04  # cycles/m (-3 dB); the line is exactly periodic in odometer metres


@dataclass(frozen=True)
class EstimateConfig:
    """Settings of the processing chain (SI units).

    notches: None = the model's default (off for the paper's ``halfcoach3``,
    on for the others); line_hz: the time-domain line to notch, "auto" =
    detect it in the forces; wheel_circumference_m: the once-per-revolution
    line's wavelength in odometer metres (None: not notched).
    """

    model: str = DEFAULT_MODEL
    band: Band = Band.D1
    step_m: float = 0.25
    highpass_hz: float = halfcoach3.HIGHPASS_HZ
    min_speed_mps: float = 30 / 3.6  # below this D1 falls into the high-pass: masked
    max_gap_s: float = 0.05  # NaN dropouts up to this long are bridged, longer are masked
    # and so is this long after a masked dropout: the model rings from the fill
    gap_settle_s: float = 1.0
    notches: bool | None = None
    line_hz: float | Literal["auto"] | None = "auto"
    # batch: the model runs at about this rate (None: the recording's)
    model_rate_hz: float | None = 250.0
    # batch: undo the 0.1 Hz high-pass's phase with a backward pass
    zero_phase_highpass: bool = False
    wheel_circumference_m: float | None = None

    def __post_init__(self) -> None:
        get_model(self.model)
        if not (np.isfinite(self.step_m) and self.step_m > 0):
            raise ParameterError(f"step_m {self.step_m!r} must be > 0")
        if not self.min_speed_mps >= 0:
            raise ParameterError(f"min_speed_mps {self.min_speed_mps!r} must be >= 0")
        if self.model_rate_hz is not None and not self.model_rate_hz >= 50.0:
            raise ParameterError(f"model_rate_hz {self.model_rate_hz!r} must be >= 50 Hz (or None)")
        if not self.gap_settle_s >= 0:
            raise ParameterError(f"gap_settle_s {self.gap_settle_s!r} must be >= 0")
        if not self.max_gap_s >= 0:
            raise ParameterError(f"max_gap_s {self.max_gap_s!r} must be >= 0")
        if self.wheel_circumference_m is not None and not self.wheel_circumference_m > 2 * self.step_m:
            raise ParameterError(
                f"wheel circumference {self.wheel_circumference_m!r} m must be > {2 * self.step_m} m"
            )

    @property
    def spec(self) -> ModelSpec:
        return get_model(self.model)

    @property
    def use_notches(self) -> bool:
        return self.spec.notches_default if self.notches is None else self.notches

    def to_dict(self) -> dict[str, Any]:
        return {
            "model": self.model,
            "band": self.band.value,
            "step_m": self.step_m,
            "highpass_hz": self.highpass_hz,
            "min_speed_mps": self.min_speed_mps,
            "max_gap_s": self.max_gap_s,
            "gap_settle_s": self.gap_settle_s,
            "notches": self.use_notches,
            "line_hz": self.line_hz,
            "wheel_circumference_m": self.wheel_circumference_m,
            "model_rate_hz": self.model_rate_hz,
        }


@dataclass(frozen=True)
class Geometry:
    """Where the measurement sits on the line."""

    start_chainage_m: float = 0.0
    direction: str = "increasing"
    iws_offset_m: float = 0.0  # bogie centre ahead of the odometry/TG reference point

    def __post_init__(self) -> None:
        if self.direction not in ("increasing", "decreasing"):
            raise ParameterError(f"direction must be 'increasing' or 'decreasing', got {self.direction!r}")

    @property
    def sign(self) -> float:
        return 1.0 if self.direction == "increasing" else -1.0

    def grid_origin_m(self, step_m: float) -> float:
        """Travelled distance d0 such that chainage(d0 + k step) is a multiple of step."""
        return float((-self.sign * self.start_chainage_m) % step_m)

    def chainage(self, distance_m: np.ndarray) -> np.ndarray:
        return self.start_chainage_m + self.sign * distance_m


@dataclass(frozen=True)
class Profile:
    """A profile on a uniform chainage grid (increasing); arrays shape (n,).

    estimate_mm is NaN where ``valid`` is False.  delay_m: the known delay of
    a causal run (0 for zero-phase batch).
    """

    chainage_m: np.ndarray
    time_ns: np.ndarray
    speed_mps: np.ndarray
    valid: np.ndarray
    estimate_mm: np.ndarray
    config: EstimateConfig
    params: dict[str, float]
    notes: list[str] = field(default_factory=list)
    delay_m: float = 0.0
    line_hz: float | None = None

    @property
    def masked_share(self) -> float:
        return float(1.0 - self.valid.mean()) if self.valid.size else 1.0


def grid_for(chainage_m: np.ndarray, step_m: float) -> np.ndarray:
    """Grid points (multiples of ``step_m``) inside the span of ``chainage_m``."""
    lo, hi = np.nanmin(chainage_m), np.nanmax(chainage_m)
    first = np.ceil(lo / step_m - 1e-9) * step_m
    n = int(np.floor((hi - first) / step_m + 1e-9)) + 1
    return first + step_m * np.arange(max(n, 0))


def to_grid(track_m: np.ndarray, values: np.ndarray, grid_m: np.ndarray) -> np.ndarray:
    """Sample ``values`` known at positions ``track_m`` (monotonic, either way) on ``grid_m``."""
    if track_m[-1] < track_m[0]:
        track_m, values = track_m[::-1], values[::-1]
    return np.interp(grid_m, track_m, values, left=np.nan, right=np.nan)


# --------------------------------------------------------------------------- binning


class _Binner:
    """Average samples into distance bins centred on d0 + k step, chunk by chunk.

    ``push`` returns the bins completed so far (a bin is complete when a
    sample beyond it arrives); empty bins between two filled ones take the
    previous bin's values (the train moved more than a bin per sample).
    """

    def __init__(self, d0: float, step: float, n_rows: int) -> None:
        self.d0, self.step, self.n_rows = d0, step, n_rows
        self.cur: int | None = None
        self.sum = np.zeros(n_rows)
        self.cnt = 0
        self.bad = False
        self.last: np.ndarray | None = None

    def push(self, pos: np.ndarray, rows: np.ndarray, bad: np.ndarray) -> tuple[int, np.ndarray, np.ndarray]:
        """pos (n,) non-decreasing, rows (n_rows, n), bad (n,) -> (first index, means (n_rows, m), bad (m,))."""
        if pos.size == 0:
            return (self.cur or 0), np.zeros((self.n_rows, 0)), np.zeros(0, bool)
        idx = np.floor((pos - self.d0) / self.step + 0.5).astype(np.int64)
        if self.cur is None:
            self.cur = int(idx[0])
        idx = np.maximum(idx, self.cur)
        first = self.cur
        last_complete = int(idx[-1]) - 1  # bins up to here are complete after this chunk
        m = last_complete - first + 1
        if m <= 0:
            self.sum += rows.sum(axis=1)
            self.cnt += pos.size
            self.bad |= bool(bad.any())
            return first, np.zeros((self.n_rows, 0)), np.zeros(0, bool)
        rel = idx - first
        done = rel < m
        sums = np.zeros((self.n_rows, m))
        for r in range(self.n_rows):
            sums[r] = np.bincount(rel[done], weights=rows[r, done], minlength=m)
        cnt = np.bincount(rel[done], minlength=m).astype(np.float64)
        badc = np.bincount(rel[done], weights=bad[done].astype(np.float64), minlength=m) > 0
        sums[:, 0] += self.sum
        cnt[0] += self.cnt
        badc[0] |= self.bad
        means = np.empty_like(sums)
        have = cnt > 0
        means[:, have] = sums[:, have] / cnt[have]
        if not have.all():  # hold the previous bin through empty ones
            prev = self.last if self.last is not None else means[:, np.argmax(have)]
            for i in np.flatnonzero(~have):
                means[:, i] = means[:, i - 1] if i > 0 else prev
        self.last = means[:, -1].copy()
        rest = ~done
        self.sum = rows[:, rest].sum(axis=1)
        self.cnt = int(rest.sum())
        self.bad = bool(bad[rest].any())
        self.cur = last_complete + 1
        return first, means, badc

    def flush(self) -> tuple[int, np.ndarray, np.ndarray]:
        """The last, partial bin (if any samples are in it)."""
        if self.cur is None or self.cnt == 0:
            return (self.cur or 0), np.zeros((self.n_rows, 0)), np.zeros(0, bool)
        out = (self.sum / self.cnt)[:, None]
        first = self.cur
        self.cur += 1
        self.cnt = 0
        self.sum = np.zeros(self.n_rows)
        return first, out, np.array([self.bad])


class _Gridder:
    """One binner per model output (each at its own position along the bogie);
    emits the mean of the outputs on the grid indices all of them have reached.

    Rows per output: [level, time, speed]."""

    def __init__(self, n_out: int, d0: float, step: float) -> None:
        self.binners = [_Binner(d0, step, 3) for _ in range(n_out)]
        self.pending: list[tuple[int, np.ndarray, np.ndarray]] = [
            (0, np.zeros((3, 0)), np.zeros(0, bool))
        ] * n_out
        self.next: int | None = None

    def _add(self, i: int, first: int, vals: np.ndarray, bad: np.ndarray) -> None:
        f0, v0, b0 = self.pending[i]
        if v0.shape[1] == 0:
            self.pending[i] = (first, vals, bad)
        else:
            self.pending[i] = (f0, np.hstack([v0, vals]), np.concatenate([b0, bad]))

    def _emit(self) -> tuple[int, np.ndarray, np.ndarray]:
        starts = [p[0] for p in self.pending]
        ends = [p[0] + p[1].shape[1] for p in self.pending]
        if any(p[1].shape[1] == 0 for p in self.pending):
            return 0, np.zeros((3, 0)), np.zeros(0, bool)
        lo = max(starts) if self.next is None else self.next
        hi = min(ends)
        if hi <= lo:
            return lo, np.zeros((3, 0)), np.zeros(0, bool)
        acc = np.zeros((3, hi - lo))
        bad = np.zeros(hi - lo, bool)
        for i, (f0, v, b) in enumerate(self.pending):
            acc += v[:, lo - f0 : hi - f0]
            bad |= b[lo - f0 : hi - f0]
            self.pending[i] = (hi, v[:, hi - f0 :], b[hi - f0 :])
        self.next = hi
        return lo, acc / len(self.pending), bad

    def push(
        self, pos: list[np.ndarray], rows: list[np.ndarray], bad: np.ndarray
    ) -> tuple[int, np.ndarray, np.ndarray]:
        for i, bn in enumerate(self.binners):
            self._add(i, *bn.push(pos[i], rows[i], bad))
        return self._emit()

    def flush(self) -> tuple[int, np.ndarray, np.ndarray]:
        for i, bn in enumerate(self.binners):
            self._add(i, *bn.flush())
        return self._emit()


# --------------------------------------------------------------------------- shared set-up


@dataclass(frozen=True)
class _Plan:
    spec: ModelSpec
    model: TimeFilter
    offsets_m: np.ndarray  # per output, relative to the odometry reference, +forward
    line_sos: np.ndarray | None
    rev_sos: np.ndarray | None
    band_sos: np.ndarray
    edge_bins: int
    d0: float
    notes: tuple[str, ...]


def _plan(
    params: _PositiveParams,
    geometry: Geometry,
    config: EstimateConfig,
    fs: float,
    line_hz: float | None,
) -> _Plan:
    spec = config.spec
    model = spec.design(params, fs, config.highpass_hz)
    notes = []
    line_sos = rev_sos = None
    if config.use_notches:
        if line_hz is not None:
            line_sos = notch_sos(line_hz, fs, LINE_WIDTH_HZ)
            notes.append(f"notched a {line_hz:.2f} Hz line in the forces")
        if config.wheel_circumference_m is not None:
            rev_sos = notch_sos(1.0 / config.wheel_circumference_m, 1.0 / config.step_m, REV_NOTCH_WIDTH)
            notes.append(f"notched the once-per-revolution line at {config.wheel_circumference_m:.3f} m")
        else:
            notes.append("wheel circumference unknown (no tacho): once-per-revolution line not notched")
    band_sos = bandpass(config.band, config.step_m).sos
    edge = int(np.ceil(config.band.wavelengths_m[1] / config.step_m))
    return _Plan(
        spec,
        model,
        geometry.iws_offset_m + spec.offsets_m(params),
        line_sos,
        rev_sos,
        band_sos,
        edge,
        geometry.grid_origin_m(config.step_m),
        tuple(notes),
    )


def causal_delay_m(config: EstimateConfig) -> float:
    """Group delay [m] of the causal distance-domain filters at the band's
    centre wavelength (geometric mean of its edges)."""
    lo, hi = config.band.wavelengths_m
    fc = 1.0 / np.sqrt(lo * hi)  # cycles/m
    sos = bandpass(config.band, config.step_m).sos
    w = np.array([2 * np.pi * fc * config.step_m])

    def ph(s):
        return np.unwrap(np.angle(scipy.signal.sosfreqz(s, worN=np.concatenate([w * 0.999, w * 1.001]))[1]))  # noqa: E731

    gd = -(ph(sos)[1] - ph(sos)[0]) / (w[0] * 0.002)
    if config.use_notches and config.wheel_circumference_m is not None:
        rs = notch_sos(1.0 / config.wheel_circumference_m, 1.0 / config.step_m, REV_NOTCH_WIDTH)
        gd += -(ph(rs)[1] - ph(rs)[0]) / (w[0] * 0.002)
    return float(gd * config.step_m)


def _check_inputs(
    time_ns: np.ndarray, forces_n: np.ndarray, distance_m: np.ndarray, speed_mps: np.ndarray | None
) -> None:
    n = time_ns.size
    if (
        forces_n.shape != (4, n)
        or distance_m.shape != (n,)
        or (speed_mps is not None and speed_mps.shape != (n,))
    ):
        raise ParameterError(
            f"forces {forces_n.shape} (need (4, n)), distance {distance_m.shape}, "
            f"speed {None if speed_mps is None else speed_mps.shape} and time ({n},) disagree"
        )


def _check_length(distance_m: np.ndarray, config: EstimateConfig) -> None:
    hi = config.band.wavelengths_m[1]
    span = float(np.nanmax(distance_m) - np.nanmin(distance_m)) if distance_m.size else 0.0
    if not span >= 4 * hi:
        raise ParameterError(
            f"run covers {span:.1f} m: too short for band {config.band.value} "
            f"(needs >= {4 * hi:.0f} m, four of its longest wavelengths)"
        )


# --------------------------------------------------------------------------- batch


def estimate_profile(
    time_ns: np.ndarray,
    forces_n: np.ndarray,
    distance_m: np.ndarray,
    speed_mps: np.ndarray | None,
    params: _PositiveParams,
    geometry: Geometry,
    config: EstimateConfig | None = None,
    *,
    causal: bool = False,
) -> Profile:
    """Estimate the band-passed mean longitudinal level.

    Parameters
    ----------
    time_ns : (n,) int64, uniform sampling
    forces_n : (4, n) vertical wheel forces Q_fR, Q_fL, Q_rR, Q_rL [N], NaN = dropout
    distance_m : (n,) travelled distance of the odometry reference [m]
    speed_mps : (n,) train speed [m/s], or None (then derived from distance)
    params : the model's parameters (``HalfCoach3Params`` for ``halfcoach3``, ...)
    causal : run the streaming (causal) computation in one chunk instead of
        the zero-phase batch one

    Examples
    --------
    >>> t = np.arange(20000) * 1_000_000  # 20 s at 1 kHz
    >>> f = np.full((4, t.size), 50e3)
    >>> d = 40.0 * t / 1e9
    >>> from estimator.params import Coach10Params
    >>> p = estimate_profile(t, f, d, None, Coach10Params(), Geometry())
    >>> bool(np.nanmax(np.abs(p.estimate_mm)) < 1e-6)
    True
    """
    config = config or EstimateConfig()
    time_ns = np.asarray(time_ns)
    forces = np.atleast_2d(np.asarray(forces_n, dtype=np.float64))
    distance_m = np.asarray(distance_m, dtype=np.float64)
    _check_inputs(time_ns, forces, distance_m, speed_mps)
    _check_length(distance_m, config)
    fs = sample_rate_hz(time_ns)
    spec = config.spec
    if causal:
        line_hz = resolve_line(config, spec.inputs(forces), fs)
        st = StreamingEstimator(params, geometry, replace(config, line_hz=line_hz), fs)
        chunks = [st.push(time_ns, forces, distance_m, speed_mps), st.finish()]
        return st.assemble(chunks)

    x = prepare_inputs(time_ns, forces, distance_m, speed_mps, params, config)
    line_hz, q = x.line_hz, x.decimation
    plan = _plan(params, geometry, config, fs, line_hz)
    notes = list(x.notes) + list(plan.notes)
    u, bad_t, dist, speed, t_rel = x.u, x.bad, x.distance_m, x.speed_mps, x.time_rel_ns
    if q > 1:
        plan = replace(plan, model=spec.design(params, x.fs_hz, config.highpass_hz))
        notes.append(f"model run at {fs / q:g} Hz (anti-aliased, decimated by {q})")
    y, _ = plan.model.apply(u)
    if config.zero_phase_highpass:
        y = undo_highpass_phase(y, fs / q, config.highpass_hz)
    g = _Gridder(y.shape[0], plan.d0, config.step_m)
    pos = [dist + off for off in plan.offsets_m]
    rows = [np.vstack([1e3 * y[i], t_rel, speed]) for i in range(y.shape[0])]
    k0, vals, badg = g.push(pos, rows, bad_t)
    k1, v1, b1 = g.flush()
    vals, badg = np.hstack([vals, v1]), np.concatenate([badg, b1])
    raw = vals[0]
    valid = ~badg & np.isfinite(raw)
    raw_f, _ = bridge(np.where(valid, raw, np.nan), raw.size)
    if plan.rev_sos is not None:
        raw_f = scipy.signal.sosfiltfilt(plan.rev_sos, raw_f)
    est = bandpass(config.band, config.step_m).apply(raw_f, zero_phase=True)
    valid[: plan.edge_bins] = False
    valid[-plan.edge_bins :] = False
    d_grid = plan.d0 + config.step_m * (k0 + np.arange(raw.size))
    return _finish(
        geometry,
        config,
        params,
        d_grid,
        vals[1],
        vals[2],
        valid,
        est,
        time_ns[0],
        notes,
        0.0,
        line_hz,
    )


def undo_highpass_phase(y: np.ndarray, fs_hz: float, highpass_hz: float) -> np.ndarray:
    """Run the model's high-pass once more, backwards in time: the pair is
    zero-phase (|HP|^2, which is 1 to 1e-4 in D1), so the 0.1 Hz high-pass
    no longer leads the long wavelengths (batch only; starts steady)."""
    sos = scipy.signal.butter(2, highpass_hz, btype="highpass", fs=fs_hz, output="sos")
    rev = y[:, ::-1] - y[:, -1:]
    return scipy.signal.sosfilt(sos, rev, axis=1)[:, ::-1]


def _finish(
    geometry, config, params, d_grid, t_rel, speed, valid, est, t0_ns, notes, delay_m, line_hz
) -> Profile:
    chain = geometry.chainage(d_grid)
    order = slice(None) if geometry.sign > 0 else slice(None, None, -1)
    valid = valid & np.isfinite(est)
    if valid.size and valid.mean() < 1.0:
        notes.append(f"{1 - valid.mean():.1%} of the profile masked (standstill/low speed/gaps/ends)")
    time_out = np.where(np.isfinite(t_rel), t_rel, -1).astype(np.int64) + int(t0_ns)
    return Profile(
        chainage_m=chain[order],
        time_ns=time_out[order],
        speed_mps=speed[order],
        valid=valid[order],
        estimate_mm=np.where(valid, est, np.nan)[order],
        config=config,
        params=params.to_dict(),
        notes=notes,
        delay_m=delay_m,
        line_hz=line_hz,
    )


# --------------------------------------------------------------------------- streaming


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
    >>> from estimator.params import Coach10Params
    >>> st = StreamingEstimator(Coach10Params(), Geometry(), EstimateConfig(line_hz=None), 1000.0)
    >>> round(st.delay_m, 2) > 0
    True
    """

    def __init__(
        self, params: _PositiveParams, geometry: Geometry, config: EstimateConfig, fs_hz: float
    ) -> None:
        if config.line_hz == "auto":
            raise ParameterError(
                "streaming needs line_hz as a number or None (it cannot detect a line from a stream)"
            )
        self.config, self.geometry, self.params, self.fs = config, geometry, params, float(fs_hz)
        self.plan = _plan(params, geometry, config, self.fs, config.line_hz)  # type: ignore[arg-type]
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
        self._grid = _Gridder(self.plan.model.n_out, self.plan.d0, config.step_m)
        self._z_rev = np.zeros((1, 2))
        self._z_band = np.zeros((self.plan.band_sos.shape[0], 2))
        self._last_valid_raw = 0.0
        self._n_bins = 0
        self._have_good = False
        self._hist_d: np.ndarray | None = None
        self._last_bad = -(10**12)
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
        _check_inputs(time_ns, forces, distance_m, speed_mps)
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
        idx = np.arange(bad.size)
        last = np.where(bad, idx, -(10**12))
        last = np.maximum.accumulate(np.maximum(last, self._last_bad - self._n_seen))
        out = bad | ((idx - last) <= n_settle)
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
        back = 2 * float(getattr(self.params, "l_b", 0.0)) + 5.0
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
        if m:
            self._last_valid_raw = raw[-1]
        if not self._have_good and valid.any():
            self._have_good = True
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
        return _finish(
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


# --------------------------------------------------------------------------- reference


def filter_reference(
    ref_chainage_m: np.ndarray,
    level_mm: np.ndarray,
    grid_m: np.ndarray,
    band: Band,
    step_m: float,
    *,
    zero_phase: bool = True,
    direction: str = "increasing",
) -> np.ndarray:
    """The reference longitudinal level (shape (m,)) on ``grid_m``, band-passed as the estimate.

    ``zero_phase=False`` filters causally in the travel ``direction``, as a
    streaming estimate is (the paper filters both the same way)."""
    on_grid = to_grid(np.asarray(ref_chainage_m, float), np.asarray(level_mm, float), grid_m)
    have = np.isfinite(on_grid)
    if have.sum() < 2:
        return np.full(grid_m.shape, np.nan)
    filled, _ = bridge(on_grid, on_grid.size)
    if zero_phase:
        out = bandpass(band, step_m).apply(filled, zero_phase=True)
    else:
        order = slice(None) if direction == "increasing" else slice(None, None, -1)
        out = bandpass(band, step_m).apply(filled[order], zero_phase=False)[order]
    return np.where(have, out, np.nan)
