"""The batch estimate: the whole recording at once, zero-phase filters, no delay."""

from __future__ import annotations

import functools
from dataclasses import replace

import numpy as np
import scipy.signal

from estimator.bands import Band, bandpass
from estimator.causal_band import CausalBand, delay_from_bins_m
from estimator.causal_gaps import causal_restarts, causal_settle_s, fill_dropouts, hold_nan, settle_note
from estimator.correction import CausalEqualizer, equalizer_notes
from estimator.filter_cache import model_filter
from estimator.gaps import bridge, fill_gaps, nan_runs
from estimator.gridding import Gridder
from estimator.inputs import SETTLE_SHARE, ModelInputs, prepare_inputs, sample_rate_hz
from estimator.line_follow import line_follower
from estimator.models import VehicleParams
from estimator.profile import (
    EstimateConfig,
    Geometry,
    Plan,
    Profile,
    causal_delay_m,
    check_inputs,
    check_length,
    finish_profile,
    make_plan,
)


def estimate_profile(
    time_ns: np.ndarray,
    forces_n: np.ndarray,
    distance_m: np.ndarray,
    speed_mps: np.ndarray | None,
    params: VehicleParams,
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
    causal : the causal computation (forward-only filters over the whole
        record, :func:`causal_profile`) instead of the zero-phase one

    Examples
    --------
    >>> t = np.arange(20000) * 1_000_000  # 20 s at 1 kHz
    >>> f = np.full((4, t.size), 50e3)
    >>> d = 40.0 * t / 1e9
    >>> from estimator.models.coach10 import Coach10Params
    >>> p = estimate_profile(t, f, d, None, Coach10Params(), Geometry())
    >>> bool(np.nanmax(np.abs(p.estimate_mm)) < 1e-6)
    True
    """
    config = config or EstimateConfig()
    if causal:
        time_ns, forces, distance_m = checked(time_ns, forces_n, distance_m, speed_mps, config)
        return causal_profile(
            time_ns, forces, distance_m, speed_mps, params, geometry, config, sample_rate_hz(time_ns)
        )
    x = batch_inputs(time_ns, forces_n, distance_m, speed_mps, params, config)
    return estimate_prepared(x, params, geometry, config)


def checked(
    time_ns: np.ndarray,
    forces_n: np.ndarray,
    distance_m: np.ndarray,
    speed_mps: np.ndarray | None,
    config: EstimateConfig,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The arrays of :func:`estimate_profile` as arrays, their shapes and the run's length checked."""
    time_ns = np.asarray(time_ns)
    forces = np.atleast_2d(np.asarray(forces_n, dtype=np.float64))
    distance_m = np.asarray(distance_m, dtype=np.float64)
    check_inputs(time_ns, forces, distance_m, speed_mps)
    check_length(distance_m, config)
    return time_ns, forces, distance_m


def batch_inputs(
    time_ns: np.ndarray,
    forces_n: np.ndarray,
    distance_m: np.ndarray,
    speed_mps: np.ndarray | None,
    params: VehicleParams,
    config: EstimateConfig,
    *,
    model_rate_hz: float | None = None,
    overwrite_input: bool = False,
    lines_hz: tuple[float, ...] | None = None,
) -> ModelInputs:
    """The first half of the batch estimate (:func:`estimate_profile`): the
    checks and the model's inputs (:func:`prepare_inputs`, same arguments);
    :func:`estimate_prepared` is the rest.  A caller holding a long recording
    can drop it in between (memory: a 2 h run at 1 kHz is ~0.4 GB of arrays,
    its model inputs a few tens of MB)."""
    time_ns, forces, distance_m = checked(time_ns, forces_n, distance_m, speed_mps, config)
    return prepare_inputs(
        time_ns,
        forces,
        distance_m,
        speed_mps,
        params,
        config,
        model_rate_hz=model_rate_hz,
        overwrite_input=overwrite_input,
        lines_hz=lines_hz,
    )


def estimate_prepared(
    x: ModelInputs,
    params: VehicleParams,
    geometry: Geometry,
    config: EstimateConfig,
    *,
    inner_ends: tuple[bool, bool] = (False, False),
) -> Profile:
    """The batch estimate from its prepared inputs (:func:`batch_inputs`).
    ``inner_ends``: whether the record's start / end is a cut inside a longer
    run (a window of it, :mod:`estimator.lookahead`) rather than the run's own:
    a stop or a masked stretch reaching such an end is treated as the whole
    run's batch treats one inside it (the filters cut there, the band-pass's
    reach masked beside it)."""
    fs, spec = x.recording_hz, config.spec
    line_hz, q = x.line_hz, x.decimation
    plan = make_plan(params, geometry, config, fs, line_hz)
    notes = list(x.notes) + list(plan.notes)
    u, bad_t, dist, speed, t_rel = x.u, x.bad, x.distance_m, x.speed_mps, x.time_rel_ns
    if q > 1:
        plan = replace(plan, model=model_filter(spec, params, x.fs_hz, config.highpass_hz))
        notes.append(f"model run at {fs / q:g} Hz (anti-aliased, decimated by {q})")
    y, _ = plan.model.apply(u)
    if config.zero_phase_highpass:
        y = undo_highpass_phase(y, fs / q, config.highpass_hz)
    if config.equalizer is not None:  # the calibrated correction G(f), zero-phase, in time
        y = config.equalizer.apply(y, fs / q)
        notes.append(
            f"equalizer applied: {config.equalizer.n_bands} bands, {config.equalizer.edges_hz[0]:g}-"
            f"{config.equalizer.edges_hz[-1]:g} Hz"
        )
    k0, vals, badg = grid_whole(plan, config.step_m, y, dist, t_rel, speed, bad_t)
    raw = vals[0]
    valid = ~badg & np.isfinite(raw)
    est = np.full(raw.size, np.nan)
    unfilled = np.full(raw.size, np.nan)  # the band-passed model output, masks not filled (defects)
    pieces = restart_segments(valid, vals[2] < max(config.min_speed_mps, 1e-3), inner_ends)
    inner = ~valid.copy()  # the masked stretches inside pieces, before the filters' edges are added
    for a, b in pieces:  # each stretch between two stops filtered on its own: restarted cleanly
        have = np.flatnonzero(valid[a:b])
        i0, i1 = (a + int(have[0]), a + int(have[-1]) + 1) if have.size else (a, b)
        # masked stretches inside are filled; before the first and after the last valid
        # bin the model's own output stays (continuous with the level: the filters start
        # on the model's smooth start from rest, not on a kink in its slow transient)
        level = raw[a:b].copy()
        level[i0 - a : i1 - a] = fill_masked_level(np.where(valid[i0:i1], raw[i0:i1], np.nan), plan.edge_bins)
        raw_f, _ = bridge(level, b - a)  # non-finite model output (none expected): a line
        if plan.rev_sos is not None:
            raw_f = scipy.signal.sosfiltfilt(plan.rev_sos, raw_f)
        est[a:b] = bandpass(config.band, config.step_m).apply(raw_f, zero_phase=True)
        # the model's own output across the masked stretches (its settling, its response to
        # the bridged inputs): not the track, but where a defect the mask hides still shows
        raw_u, _ = bridge(raw[a:b], b - a)
        if plan.rev_sos is not None:
            raw_u = scipy.signal.sosfiltfilt(plan.rev_sos, raw_u)
        unfilled[a:b] = bandpass(config.band, config.step_m).apply(raw_u, zero_phase=True)
        valid[a : max(a + plan.edge_bins, i0)] = False  # the filters' edges (and the start)
        valid[min(b - plan.edge_bins, i1) : b] = False
    if MASK_LEAK:
        valid &= ~beside_masks(inner, pieces, leak_bins(config.band, config.step_m), inner_ends)
    if len(pieces) > 1:
        notes.append(
            f"filters restarted after {len(pieces) - 1} stop(s) (speed below {config.min_speed_mps:.1f} m/s)"
        )
    d_grid = plan.d0 + config.step_m * (k0 + np.arange(raw.size))
    return finish_profile(
        geometry,
        config,
        params,
        d_grid,
        vals[1],
        vals[2],
        valid,
        est,
        x.t0_ns,
        notes,
        0.0,
        line_hz,
        masked_level=unfilled,
    )


#: masked stretches of the level up to this many AR orders long are filled by AR
#: interpolation (longer: a straight line; cost grows with the cube of the length)
LEVEL_FILL_MAX_ORDERS = 8


def fill_masked_level(level: np.ndarray, order: int) -> np.ndarray:
    """The model's level on the grid (m,) with its masked bins (NaN) filled for
    the band-pass: by least-squares AR interpolation (:func:`estimator.gaps.fill_gaps`,
    AR(``order``), ``order`` = the band's longest wavelength in bins, four
    orders of context) so that the zero-phase band-pass, which reaches its
    impulse response's length into both sides of a masked stretch, sees the
    track carried on across it rather than a straight line that cuts its
    oscillations (that cut leaked ~0.5 x the signal's rms into the 5-10 m
    before every masked dropout, world B at 200 km/h); the ends and longer
    stretches: :func:`estimator.gaps.bridge`."""
    if np.isfinite(level).all():
        return level
    filled, _ = fill_gaps(level, LEVEL_FILL_MAX_ORDERS * order, order, 4 * order)
    return filled


#: mask the band-pass's reach beside every masked stretch inside the run (the fill
#: there is a guess: the zero-phase band-pass carries its error that far)
MASK_LEAK = True


@functools.lru_cache(maxsize=16)
def leak_bins(band: Band, step_m: float) -> int:
    """How far [bins] the zero-phase band-pass's impulse response reaches: where
    its envelope falls below ``SETTLE_SHARE`` of its peak for good (the share
    the model's settling uses; D1 at 0.25 m: 11.25 m)."""
    bp = bandpass(band, step_m)
    n = 2 * int(np.ceil(4 * band.wavelengths_m[1] / step_m)) + 1
    x = np.zeros(n)
    x[n // 2] = 1.0
    h = np.abs(bp.apply(x, zero_phase=True)[n // 2 :])
    return int(np.flatnonzero(h > SETTLE_SHARE * h[0])[-1]) + 1


def beside_masks(
    masked: np.ndarray,
    pieces: list[tuple[int, int]],
    reach: int,
    inner_ends: tuple[bool, bool] = (False, False),
) -> np.ndarray:
    """The bins within ``reach`` of a masked run of ``masked`` (m,) that lies
    inside one of ``pieces`` (not at its ends: the filters' edges are masked
    there already; ``inner_ends``: except at the grid's start / end when it
    is a cut inside a longer run, :func:`estimate_prepared`), on both sides."""
    out = np.zeros(masked.size, bool)
    n = masked.size
    for a, b in pieces:
        for lo, hi in nan_runs(masked[a:b]):
            at_start = lo == 0 and not (inner_ends[0] and a == 0)
            at_end = hi == b - a and not (inner_ends[1] and b == n)
            if at_start or at_end:
                continue
            out[a + max(lo - reach, 0) : a + lo] = True
            out[a + hi : a + min(hi + reach, b - a)] = True
    return out


def restart_segments(
    valid: np.ndarray, slow: np.ndarray, inner_ends: tuple[bool, bool] = (False, False)
) -> list[tuple[int, int]]:
    """The stretches [a, b) of the grid to filter each on its own: split at
    every masked run of bins that contains a ``slow`` bin (a stop or a crawl:
    the model's output there is not the track, and no bridge across it is
    either); masked runs without a slow bin (dropouts) stay bridged.  Each
    stretch keeps at least one valid bin; empty grids give [(0, n)].
    ``inner_ends``: the grid's start / end is a cut inside a longer run, so a
    stop reaching it is cut off as one inside the run is."""
    n = valid.size
    runs = nan_runs(~valid)
    cuts = [
        (int(a), int(b))
        for a, b in runs
        if slow[a:b].any() and (0 < a or inner_ends[0]) and (b < n or inner_ends[1])
    ]
    bounds, start = [], 0
    for a, b in cuts:
        if valid[start:a].any():
            bounds.append((start, a))
        start = b
    if valid[start:n].any() or not bounds:
        bounds.append((start, n) if start < n else (0, n))  # (a window all stop: one piece)
    return bounds


def grid_whole(
    plan: Plan,
    step_m: float,
    y: np.ndarray,
    distance_m: np.ndarray,
    t_rel: np.ndarray,
    speed: np.ndarray,
    bad: np.ndarray,
) -> tuple[int, np.ndarray, np.ndarray]:
    """The model's outputs y (n_out, n) of a whole record on the distance grid:
    (first grid index, rows [level mm, time, speed] (3, m), masked bins (m,))."""
    g = Gridder(y.shape[0], plan.d0, step_m)
    pos = [distance_m + off for off in plan.offsets_m]
    rows = [np.vstack([1e3 * y[i], t_rel, speed]) for i in range(y.shape[0])]
    k0, vals, badg = g.push(pos, rows, bad)
    _, v1, b1 = g.flush()
    return k0, np.hstack([vals, v1]), np.concatenate([badg, b1])


def undo_highpass_phase(y: np.ndarray, fs_hz: float, highpass_hz: float) -> np.ndarray:
    """Run the model's high-pass once more, backwards in time: the pair is
    zero-phase (|HP|^2, which is 1 to 1e-4 in D1), so the 0.1 Hz high-pass
    no longer leads the long wavelengths (batch only; starts steady)."""
    sos = scipy.signal.butter(2, highpass_hz, btype="highpass", fs=fs_hz, output="sos")
    rev = y[:, ::-1] - y[:, -1:]
    return scipy.signal.sosfilt(sos, rev, axis=1)[:, ::-1]


def causal_profile(
    time_ns: np.ndarray,
    forces: np.ndarray,
    distance_m: np.ndarray,
    speed_mps: np.ndarray | None,
    params: VehicleParams,
    geometry: Geometry,
    config: EstimateConfig,
    fs: float,
) -> Profile:
    """The causal estimate of a whole record at once: every filter run
    forward only (``sosfilt`` from rest) over the whole array, no chunks, no
    carried state; what :class:`estimator.streaming.StreamingEstimator` must
    reproduce chunk by chunk.  The lines ("auto") are tracked all along as
    the streaming run tracks them (:class:`estimator.line_follow.LineFollower`);
    after a stop the filters restart (:class:`estimator.causal_band.CausalBand`); short
    dropouts are filled as the batch fills them, long ones held at the last
    value and masked, and the model's settling after them and after the start
    (:func:`estimator.causal_gaps.causal_restarts`, by ``gap_settle`` as the
    batch; :func:`estimator.causal_gaps.fill_dropouts`: the fill looks ahead by at
    most ``max_gap_s`` + the AR context, as the streaming run holds back); the speed, when derived, is the causal
    0.5 s low-pass of the backward difference of distance."""
    spec = config.spec
    u = spec.inputs(forces)
    fixed = None if config.line_hz == "auto" else config.line_hz
    plan = make_plan(params, geometry, config, fs, fixed)  # type: ignore[arg-type]
    u, long_gaps = fill_dropouts(u, config, fs)  # short ones as the batch fills them; long ones held
    d = np.fmax.accumulate(np.concatenate([[-np.inf], distance_m]))[1:]
    d = np.where(np.isfinite(d), d, 0.0)
    # masked, and the model's settling after each long dropout and after the start (it starts from rest)
    bad_t = causal_restarts(long_gaps, d, spec, params, config, fs, u.shape[0])
    u = u - u[:, :1]
    lines = line_follower(config, fs, u.shape[0])  # the lines tracked as the streaming run does
    u = lines.apply(u)  # out of the measured inputs (the rear bogie's are made from them)
    if spec.uses_history:
        u = spec.expand(u, d, params)
    u = u - u[:, :1]
    line_hz = lines.line_hz
    y, _ = plan.model.apply(u)
    if config.equalizer is not None:  # its causal part, as the streaming run applies it
        y = CausalEqualizer(config.equalizer, fs, y.shape[0]).push(y)
    if speed_mps is not None:
        speed = hold_nan(np.asarray(speed_mps, dtype=np.float64)[None, :], np.zeros(1))[0]
    else:
        raw_v = np.diff(np.concatenate([[d[0]], d])) * fs
        a = np.exp(-1.0 / (0.5 * fs))
        speed, _ = scipy.signal.lfilter([1 - a], [1, -a], raw_v, zi=np.array([raw_v[0] * a]))
    bad_t |= ~(speed >= max(config.min_speed_mps, 1e-3))
    t_rel = (time_ns - time_ns[0]).astype(np.float64)
    k0, vals, badg = grid_whole(plan, config.step_m, y, d, t_rel, speed, bad_t)
    valid = ~badg & np.isfinite(vals[0])
    band = CausalBand(plan)  # masked bins hold the previous bin; the filters restart after a stop
    est, valid, raw = band.run(vals[0], valid, vals[2] < max(config.min_speed_mps, 1e-3))
    nominal = causal_delay_m(config)
    delay = delay_from_bins_m(raw, plan, config, nominal, valid=valid)
    notes = list(plan.notes) + [
        settle_note(config, causal_settle_s(config, spec, params, fs)),
        f"causal run: measured delay {delay:.2f} m (group delay at the band centre: {nominal:.2f} m)",
    ]
    notes += equalizer_notes(config)
    if band.restarts:
        notes.append(f"filters restarted after {band.restarts} stop(s)")
    notes += lines.notes()
    d_grid = plan.d0 + config.step_m * (k0 + np.arange(raw.size))
    return finish_profile(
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
        delay,
        line_hz,
    )
