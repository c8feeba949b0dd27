"""estimator.inputs: the in-place, blockwise zero-phase filter is scipy's, bit
for bit, and so is the memory-bounded input preparation (row by row, in
blocks) against the same chain on whole arrays."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.signal

from estimator.gaps import bridge, fill_gaps, nan_runs
from estimator.inputs import (
    decimation_factor,
    extend_forward,
    extend_forward_inplace,
    gap_fill_orders,
    model_settle_s,
    prepare_inputs,
    sample_rate_hz,
    sosfiltfilt_inplace,
    spread_decimate,
)
from estimator.lines import LINE_WIDTH_HZ, notch_sos
from estimator.profile import EstimateConfig

FILTERS = {
    "anti-alias (butter 8, 100 Hz at 1 kHz)": scipy.signal.butter(8, 100.0, fs=1000.0, output="sos"),
    "line notch 8.3 Hz": notch_sos(8.3, 1000.0, LINE_WIDTH_HZ),
    "band-pass (butter 2)": scipy.signal.butter(2, [0.01, 0.2], "bandpass", output="sos"),
}


@pytest.mark.parametrize("name", FILTERS)
@pytest.mark.parametrize("n", [61, 1000, 65537])
@pytest.mark.parametrize("block", [13, 4096])
def test_sosfiltfilt_inplace_equals_scipy_bit_for_bit(name: str, n: int, block: int) -> None:
    sos = FILTERS[name]
    x = np.cumsum(np.random.default_rng(n + block).normal(size=n)) * 1e3
    expected = scipy.signal.sosfiltfilt(sos, x)
    y = x.copy()
    out = sosfiltfilt_inplace(sos, y, block)
    assert out is y
    assert np.array_equal(y, expected)


def test_sosfiltfilt_inplace_too_short_raises_like_scipy() -> None:
    sos = FILTERS["anti-alias (butter 8, 100 Hz at 1 kHz)"]
    with pytest.raises(ValueError):
        scipy.signal.sosfiltfilt(sos, np.ones(20))
    with pytest.raises(ValueError):
        sosfiltfilt_inplace(sos, np.ones(20))


# --- prepare_inputs row by row (memory) is the whole-array chain, bit for bit ---


def _whole_array_prepare(t, f, d, v, params, config):
    """The chain as it was written on whole arrays: every step on (rows, n)
    arrays at the recording's rate, scipy's own sosfiltfilt, np.interp over
    every finite sample, the mask spread by a convolution."""
    fs = sample_rate_hz(t)
    spec = config.spec
    inputs = spec.inputs(f)
    bad = np.zeros(t.size, bool)
    filled = np.empty_like(inputs)
    for j in range(inputs.shape[0]):
        x = inputs[j]
        miss = ~np.isfinite(x)
        good = np.flatnonzero(~miss)
        filled[j] = x
        filled[j, miss] = np.interp(np.flatnonzero(miss), good, x[good])
        if config.gap_ar_s > 0:  # the AR fill of the short dropouts (estimator.gaps), row by row
            filled[j] = fill_gaps(x, int(round(config.max_gap_s * fs)), *gap_fill_orders(config, fs))[0]
        _, long_gaps = bridge(x, int(round(config.max_gap_s * fs)))
        bad |= long_gaps
    sos = scipy.signal.butter(2, 2.0, fs=fs, output="sos")
    dist = np.maximum.accumulate(scipy.signal.sosfiltfilt(sos, d))
    # the model's settling after every long dropout, after the start, and where its
    # look-back in distance sees them (coach10's rear bogie)
    hit = bad.copy()
    hit[0] = True
    if spec.uses_history:
        hit |= (spec.expand(np.vstack([hit.astype(float)] * inputs.shape[0]), dist, params) > 0).any(axis=0)
    bad = extend_forward(
        hit, int(round(model_settle_s(spec, params, fs, config.highpass_hz, 0.5, config.settle_share) * fs))
    )
    speed = np.gradient(dist, 1.0 / fs) if v is None else v
    bad |= ~(speed >= max(config.min_speed_mps, 1e-3))
    u = spec.expand(filled, dist, params)
    u = u - u[:, : int(round(fs / config.highpass_hz))].mean(axis=1, keepdims=True)
    q = decimation_factor(config.model_rate_hz, config.step_m, fs, speed)
    aa = scipy.signal.butter(8, 0.4 * fs / q, fs=fs, output="sos")
    u = scipy.signal.sosfiltfilt(aa, u, axis=1)[:, ::q]
    bad = np.convolve(bad.astype(np.float64), np.ones(2 * q + 1), mode="same")[::q] > 0
    return u, dist[::q], speed[::q], (t[::q] - t[0]).astype(np.float64), bad, q


@pytest.mark.parametrize("model", ["coach10", "halfcoach3", "halfcoach5"])
@pytest.mark.parametrize("overwrite", [False, True])
@pytest.mark.parametrize("gap_ar_s", [0.0, EstimateConfig().gap_ar_s])
def test_prepare_inputs_equals_the_whole_array_chain(model: str, overwrite: bool, gap_ar_s: float) -> None:
    rng = np.random.default_rng(7)
    n, fs = 150_000, 1000.0  # more than two 65536-sample blocks
    t = (np.arange(n) * (1e9 / fs)).astype(np.int64)
    v = 40.0 + 3.0 * np.sin(np.arange(n) / fs / 11.0)
    d = np.floor(np.cumsum(v) / fs / 0.01) * 0.01  # a pulse staircase
    f = 50e3 + 2e3 * rng.standard_normal((4, n))
    f[1, 20_000:20_030] = np.nan  # bridged
    f[2, 90_000:90_400] = np.nan  # masked, and the settling after it
    config = EstimateConfig(model=model, gap_ar_s=gap_ar_s)
    params = config.spec.params_type()
    expected = _whole_array_prepare(t, f, d, v, params, config)
    fc, dc = f.copy(), d.copy()
    got = prepare_inputs(t, fc, dc, v, params, config, overwrite_input=overwrite)
    assert got.decimation == expected[5] > 1
    for name, a, b in zip(
        ("u", "distance", "speed", "time", "bad"),
        (got.u, got.distance_m, got.speed_mps, got.time_rel_ns, got.bad),
        expected[:5],
        strict=True,
    ):
        assert a.shape == b.shape and np.array_equal(a, b), name
    assert overwrite or (np.array_equal(fc, f, equal_nan=True) and np.array_equal(dc, d))


def test_bridge_equals_interp_over_every_finite_sample() -> None:
    rng = np.random.default_rng(3)
    for _ in range(500):
        n = int(rng.integers(1, 300))
        x = rng.normal(size=n) * 10 ** rng.uniform(-3, 6)
        x[rng.random(n) < rng.uniform(0, 0.9)] = np.nan
        x[rng.random(n) < 0.02] = np.inf
        miss = ~np.isfinite(x)
        good = np.flatnonzero(~miss)
        expected = np.zeros(n) if good.size == 0 else x.copy()
        if good.size:
            expected[miss] = np.interp(np.flatnonzero(miss), good, x[good])
        filled, long_gaps = bridge(x, 3)
        assert np.array_equal(filled, expected)
        long_expected = np.zeros(n, bool) if good.size else np.ones(n, bool)
        for a, b in nan_runs(miss) if good.size else []:
            long_expected[a:b] = b - a > 3
        assert np.array_equal(long_gaps, long_expected)


def test_blockwise_masks_equal_the_whole_array_ones() -> None:
    rng = np.random.default_rng(4)
    for _ in range(500):
        n, q = int(rng.integers(30, 400)), int(rng.integers(1, 12))
        bad = rng.random(n) < rng.uniform(0, 0.05)
        k, block = int(rng.integers(0, 60)), int(rng.integers(1, 50))
        assert np.array_equal(extend_forward_inplace(bad.copy(), k, block), extend_forward(bad, k))
        expected = np.convolve(bad.astype(np.float64), np.ones(2 * q + 1), mode="same")[::q] > 0
        assert np.array_equal(spread_decimate(bad, q), expected)


def test_expand_rows_are_expand() -> None:
    u = np.cumsum(np.random.default_rng(5).standard_normal((2, 5000)), axis=1)
    d = np.cumsum(np.full(5000, 0.04))
    for model in ("coach10", "halfcoach5"):
        spec = EstimateConfig(model=model).spec
        p = spec.params_type()
        assert np.array_equal(np.vstack(list(spec.expand_rows(u, d, p))), spec.expand(u, d, p))
