"""The batch estimate: the whole recording at once, zero-phase filters, no delay."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import scipy.signal

from estimator.bands import bandpass
from estimator.gaps import bridge
from estimator.gridding import Gridder
from estimator.inputs import prepare_inputs, resolve_line, sample_rate_hz
from estimator.models import VehicleParams
from estimator.profile import (
    EstimateConfig,
    Geometry,
    Profile,
    check_inputs,
    check_length,
    finish_profile,
    make_plan,
)
from estimator.streaming import StreamingEstimator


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
    causal : run the streaming (causal) computation in one chunk instead of
        the zero-phase batch one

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
    time_ns = np.asarray(time_ns)
    forces = np.atleast_2d(np.asarray(forces_n, dtype=np.float64))
    distance_m = np.asarray(distance_m, dtype=np.float64)
    check_inputs(time_ns, forces, distance_m, speed_mps)
    check_length(distance_m, config)
    fs = sample_rate_hz(time_ns)
    spec = config.spec
    if causal:
        line_hz = resolve_line(config, spec.inputs(forces), fs)
        st = StreamingEstimator(params, geometry, replace(config, line_hz=line_hz), fs)
        chunks = [st.push(time_ns, forces, distance_m, speed_mps), st.finish()]
        return st.assemble(chunks)

    x = prepare_inputs(time_ns, forces, distance_m, speed_mps, params, config)
    line_hz, q = x.line_hz, x.decimation
    plan = make_plan(params, geometry, config, fs, line_hz)
    notes = list(x.notes) + list(plan.notes)
    u, bad_t, dist, speed, t_rel = x.u, x.bad, x.distance_m, x.speed_mps, x.time_rel_ns
    if q > 1:
        plan = replace(plan, model=spec.design(params, x.fs_hz, config.highpass_hz))
        notes.append(f"model run at {fs / q:g} Hz (anti-aliased, decimated by {q})")
    y, _ = plan.model.apply(u)
    if config.zero_phase_highpass:
        y = undo_highpass_phase(y, fs / q, config.highpass_hz)
    g = Gridder(y.shape[0], plan.d0, config.step_m)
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
