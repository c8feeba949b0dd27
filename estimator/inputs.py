"""Input preparation, shared by the batch estimate and the calibration.

    forces (4, n) --model inputs--> bridged dropouts (long ones masked, and
    ``gap_settle_s`` after them) --> [the narrow lines in time taken out,
    zero-phase: :mod:`estimator.lines`] --> the model's own inputs
    (``expand``) from a steady start --> anti-alias + decimation to about
    ``model_rate_hz``; odometry smoothed, speed from the channel or
    the distance, low speed masked.

Everything here is independent of the vehicle parameters that calibration
fits (the bogie spacing a model looks back by is geometry, not fitted), so
calibration prepares once and runs the model many times.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from estimator.filter_cache import butter_sos, model_filter, sosfiltfilt_inplace
from estimator.gaps import bridge, fill_gaps
from estimator.lines import remove_tracked_inplace, resolve_lines
from estimator.models import VehicleParams
from estimator.models.base import ModelSpec
from schemas.errors import ParameterError

if TYPE_CHECKING:
    from estimator.profile import EstimateConfig


def sample_rate_hz(time_ns: np.ndarray) -> float:
    """The nominal rate of a uniformly sampled time base (median step)."""
    if time_ns.size < 2:
        raise ParameterError(f"time base has {time_ns.size} sample(s): too few")
    dt = np.median(np.diff(time_ns)) / 1e9
    if not dt > 0:
        raise ParameterError("time base has no positive step")
    return float(1.0 / dt)


def gap_fill_orders(config: EstimateConfig, fs: float) -> tuple[int, int]:
    """(AR order, context samples) of the dropout fill (:func:`estimator.gaps.fill_gaps`)."""
    order = int(round(config.gap_ar_s * fs))
    return order, 10 * order


#: an impulse response has died out when it is down to this share (40 dB): the band-pass's
#: reach (estimator.batch.leak_bins); the model's settling after a restart uses
#: ``EstimateConfig.settle_share`` (10 %: what it leaves is below the run's own error)
SETTLE_SHARE = 0.01


def model_settle_s(
    spec: ModelSpec,
    params: VehicleParams,
    fs_hz: float,
    highpass_hz: float,
    band_low_hz: float,
    share: float = SETTLE_SHARE,
) -> float:
    """The time [s] the model's slowest mode takes to decay to ``share``
    of a wrong start (after a filled long dropout, or from rest at the run's
    start): ln(1 / share) / sigma_min over the model's poles, leaving out the
    high-pass's own poles and every mode slower than ``band_low_hz`` (the
    lowest frequency the band reaches at the lowest valid speed: such a
    transient is a drift the band-pass removes; a calibration may produce
    one, e.g. a real pole at 0.05 / s, whose 88 s "settling" would mask a
    whole run)."""
    poles = np.asarray(model_filter(spec, params, fs_hz, highpass_hz).poles_per_s(), dtype=complex)
    w = 2 * np.pi * highpass_hz
    hp = w * np.exp(0.75j * np.pi)  # the Butterworth high-pass pole (upper half plane)
    near_hp = np.abs(np.where(poles.imag < 0, poles.conj(), poles) - hp) < 1e-6 * w
    in_band = np.abs(poles) >= 2 * np.pi * band_low_hz
    sigma = -poles.real[~near_hp & in_band]
    sigma = sigma[sigma > 0]
    return float(np.log(1.0 / share) / sigma.min()) if sigma.size else 0.0


def band_low_hz(config: EstimateConfig) -> float:
    """The lowest frequency [Hz] the band reaches at the lowest valid speed."""
    return max(config.min_speed_mps, 1e-3) / config.band.wavelengths_m[1]


def restart_mask(
    bad: np.ndarray,
    distance_m: np.ndarray,
    spec: ModelSpec,
    params: VehicleParams,
    n_settle: int,
    n_meas: int,
) -> np.ndarray:
    """Where the model has not settled: every masked sample of ``bad`` (n,)
    and the run's first sample (the model starts from rest), where the
    model's look-back in distance (``spec.expand``: coach10's rear bogie
    runs over the dropout one bogie spacing later) sees them, and ``n_settle``
    samples after each of those."""
    hit = bad.copy()
    hit[0] = True
    if spec.uses_history:
        seen = spec.expand(np.repeat(hit[None, :].astype(np.float64), n_meas, axis=0), distance_m, params)
        hit |= (seen > 0).any(axis=0)
    return extend_forward_inplace(hit, n_settle)


def start_level(u: np.ndarray, fs_hz: float, highpass_hz: float) -> np.ndarray:
    """The level the model's inputs u (n,) or (k, n) are taken from (shape
    () or (k, 1)): their mean over the first 1 / ``highpass_hz`` seconds
    (the slowest the model sees).  The model starts at rest, as if that
    level had acted forever; a single first value instead holds that
    instant's dynamic force (~15 kN rms), which the high-passed free chain
    turns into a static offset of metres (its DC gain 1 / w_hp^2) reached
    over the first ~10 s: a ramp whose slope the 0.25 m bins alias into D1."""
    n = max(1, min(u.shape[-1], int(round(fs_hz / highpass_hz))))
    return np.mean(u[..., :n], axis=-1, keepdims=u.ndim > 1)


def decimation_factor(model_rate_hz: float | None, step_m: float, fs: float, speed_mps: np.ndarray) -> int:
    """Decimation factor for the model in batch mode: down to ``model_rate_hz``
    but keeping at least one sample per grid bin at the run's top speed."""
    if model_rate_hz is None or model_rate_hz >= fs:
        return 1
    # on a copy it may reorder (memory: one copy of the speed, not two)
    v_top = float(np.nanpercentile(speed_mps.copy(), 99.9, overwrite_input=True)) if speed_mps.size else 0.0
    q = int(fs // model_rate_hz)
    if v_top > 0:
        q = min(q, int(step_m * fs / (1.2 * v_top)))
    return max(q, 1)


def extend_forward(bad: np.ndarray, n: int, last_bad: int | None = None) -> np.ndarray:
    """The rule "masked, and ``n`` samples after every masked sample" (the model
    rings from the fill of a dropout): True also for ``n`` samples after every
    True (causal: only looks back).  ``last_bad``: where the last True before
    ``bad`` was, relative to its first sample (negative), for a stream fed in
    chunks; None: none."""
    if n <= 0 or not (bad.any() or last_bad is not None):
        return bad
    idx = np.arange(bad.size)
    before = -(n + 1) if last_bad is None else last_bad
    last = np.maximum.accumulate(np.where(bad, idx, before))
    return bad | ((idx - last) <= n)


def extend_forward_inplace(bad: np.ndarray, n: int, block: int = 1 << 16) -> np.ndarray:
    """:func:`extend_forward` written into ``bad``, in blocks of ``block``
    samples with the last masked sample carried (memory: no full-length
    index arrays)."""
    last: int | None = None  # the last True before the block, relative to the block's start
    for i in range(0, bad.size, block):
        blk = bad[i : i + block]
        hit = np.flatnonzero(blk)
        bad[i : i + block] = extend_forward(blk, n, last)
        if hit.size:
            last = int(hit[-1])
        if last is not None:
            last -= blk.size
    return bad


@dataclass(frozen=True)
class ModelInputs:
    """A run ready for the model, at the model's rate ``fs_hz``; arrays (m,) or (n_in, m)."""

    u: np.ndarray  # model inputs [N], from a steady start (:func:`start_level` subtracted)
    distance_m: np.ndarray  # smoothed travelled distance of the odometry reference
    speed_mps: np.ndarray
    time_rel_ns: np.ndarray  # float, from the first sample
    bad: np.ndarray  # masked samples: long dropouts (+ settling), low speed
    fs_hz: float  # the rate of these arrays
    decimation: int  # fs of the recording / fs_hz
    line_hz: float | None  # the strongest line taken out of the inputs (None: none)
    notes: tuple[str, ...]  # what was masked
    recording_hz: float  # the rate of the recording (fs_hz * decimation)
    t0_ns: np.int64  # the recording's first time stamp


def prepare_inputs(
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
    """The model's inputs from a recording (see the module docstring).

    time_ns (n,) uniform, forces_n (4, n) [N] (NaN = dropout), distance_m (n,),
    speed_mps (n,) or None (then derived from distance).  ``params`` gives the
    geometry of models that look back in distance; ``model_rate_hz``
    overrides ``config.model_rate_hz`` (the rate the model runs at);
    ``lines_hz``: the lines found by the caller (``line_hz="auto"``:
    :func:`estimator.lines.resolve_lines`), None: looked for here.

    Memory (a 2 h run at 1 kHz: one row at the recording's rate is 58 MB):
    beside the caller's arrays this holds the measured inputs, the smoothed
    distance and one model input row at the recording's rate, each row
    filtered in place and decimated before the next is made.
    ``overwrite_input``: ``forces_n`` and ``distance_m`` (float64) are used
    as that working space (their values are lost; the result is the same).
    """
    fs = sample_rate_hz(time_ns)
    spec = config.spec
    inputs = measured_inputs(spec, forces_n, overwrite_input=overwrite_input)
    track = resolve_lines(config, inputs, fs, lines_hz)  # the lines, block by block (continuous)
    line_hz = None if track is None else track.strongest_hz()
    notes: list[str] = (
        [] if track is None else [f"lines ({config.line_handling.summary()}): {track.summary()}"]
    )
    bad = np.zeros(time_ns.size, bool)
    for j in range(inputs.shape[0]):  # filled in place: inputs becomes the filled inputs
        inputs[j], long_gaps = fill_gaps(
            inputs[j], int(round(config.max_gap_s * fs)), *gap_fill_orders(config, fs)
        )
        bad |= long_gaps
        if track is not None:  # the lines out of the measured inputs (the rear bogie's are made from them)
            remove_tracked_inplace(inputs[j], fs, track, config.line_handling)
    dist = smooth_distance(distance_m, fs, overwrite_input=overwrite_input)
    if config.gap_settle == "model":
        settle_s = model_settle_s(
            spec, params, fs, config.highpass_hz, band_low_hz(config), config.settle_share
        )
        bad = restart_mask(bad, dist, spec, params, int(round(settle_s * fs)), inputs.shape[0])
        notes.append(f"masked {settle_s:.2f} s after each long dropout and the start (the model's settling)")
    else:
        bad = extend_forward_inplace(bad, int(round(config.gap_settle_s * fs)))
    if bad.any():
        notes.append(
            f"{bad.mean():.1%} of samples in force dropouts longer than {config.max_gap_s} s "
            "and the model's settling after them: masked"
        )
    if speed_mps is None:
        speed = np.gradient(dist, 1.0 / fs)
    else:
        speed, _ = bridge(np.asarray(speed_mps, dtype=np.float64), time_ns.size)
    bad |= ~(speed >= max(config.min_speed_mps, 1e-3))
    rate = config.model_rate_hz if model_rate_hz is None else model_rate_hz
    q = decimation_factor(rate, config.step_m, fs, speed)
    if q > 1:  # copies: views would keep the full-rate arrays alive
        speed = speed[::q].copy()
    t_rel = (time_ns[::q] - time_ns[0]).astype(np.float64)
    if q > 1:  # a decimated sample is masked if a masked one is within q samples of it
        bad = spread_decimate(bad, q)
    # the model's inputs (``expand``) one row at a time, each from a steady start
    # (as if the first force had acted forever), then the zero-phase
    # anti-alias filter in place and in blocks (bit for bit scipy's sosfiltfilt,
    # without its full-length temporaries), decimated as soon as it is filtered
    aa = butter_sos(8, 0.4 * fs / q, fs) if q > 1 else None
    rows = []
    for row in spec.expand_rows(inputs, dist, params):
        r = row.copy() if np.may_share_memory(row, inputs) else row
        r -= start_level(r, fs, config.highpass_hz)
        if aa is not None:  # zero-phase anti-alias, then the model at fs / q (its dynamics are far below)
            r = sosfiltfilt_inplace(aa, r)[::q].copy()
        rows.append(r)
        del row, r
    del inputs
    u = np.vstack(rows)
    del rows
    if q > 1:
        dist = dist[::q].copy()
    return ModelInputs(u, dist, speed, t_rel, bad, fs / q, q, line_hz, tuple(notes), fs, time_ns[0])


def spread_decimate(mask: np.ndarray, q: int) -> np.ndarray:
    """``np.convolve(mask, np.ones(2 q + 1), "same")[::q] > 0`` for a boolean
    ``mask`` (n,): True where a True lies within ``q`` samples of every q-th
    sample, made from the q-sample blocks' ORs (memory: no full-length
    float copy and convolution)."""
    blocks = np.logical_or.reduceat(mask, np.arange(0, mask.size, q)) if mask.size else mask.copy()
    out = blocks.copy()  # [kq, kq + q - 1]
    out[1:] |= blocks[:-1]  # [kq - q, kq - 1]
    after = mask[q::q]  # kq + q
    out[: after.size] |= after
    return out


def measured_inputs(
    spec: ModelSpec, forces_n: np.ndarray, block: int = 1 << 16, *, overwrite_input: bool = False
) -> np.ndarray:
    """``spec.inputs(forces_n)`` (elementwise across the four forces) computed
    in blocks of ``block`` samples into one array (memory: no full-length
    temporaries beside it); ``overwrite_input``: into the first rows of
    ``forces_n`` itself (float64, (4, n))."""
    n = forces_n.shape[1]
    first = spec.inputs(forces_n[:, :block])
    if overwrite_input and forces_n.dtype == np.float64 and first.shape[0] <= forces_n.shape[0]:
        out = forces_n[: first.shape[0]]
    else:
        out = np.empty((first.shape[0], n))
    out[:, : first.shape[1]] = first
    for i in range(block, n, block):  # each block's inputs are made before it is overwritten
        out[:, i : i + block] = spec.inputs(forces_n[:, i : i + block])
    return out


def smooth_distance(
    distance_m: np.ndarray, fs_hz: float, cutoff_hz: float = 2.0, *, overwrite_input: bool = False
) -> np.ndarray:
    """Remove the pulse quantisation staircase: zero-phase low-pass of the
    distance in time, then made non-decreasing (a train does not reverse);
    filtered in place in one new array (``overwrite_input``: in ``distance_m``
    itself if it is float64)."""
    d = (
        np.asarray(distance_m, dtype=np.float64)
        if overwrite_input
        else np.array(distance_m, dtype=np.float64)
    )
    if d.size < 16:
        return np.maximum.accumulate(d)
    sos = butter_sos(2, cutoff_hz, fs_hz)
    return np.maximum.accumulate(sosfiltfilt_inplace(sos, d), out=d)
