"""Lines tracked all along a run (batch and streaming), dropouts filled by AR
interpolation, filters restarted after a stop (issue #11 items 3 and 5)."""

from __future__ import annotations

import numpy as np
import pytest

from estimator.batch import estimate_profile, restart_segments
from estimator.causal_band import CausalBand
from estimator.gaps import bridge, fill_gaps
from estimator.lines import detect_lines_hz, remove_tracked_inplace, track_lines
from estimator.models import VehicleParams
from estimator.models.coach10 import Coach10Params
from estimator.models.halfcoach5 import HalfCoach5Params
from estimator.profile import EstimateConfig, Geometry
from estimator.streaming import StreamingEstimator

FS = 1000.0


def _lines_record(n_s: float = 240.0, seed: int = 1):
    """Broadband 'track' content, a line at 13.3 Hz all along, and a line
    that appears at 100 s at 7.0 Hz and drifts up by 0.4 Hz in 140 s."""
    rng = np.random.default_rng(seed)
    n = int(n_s * FS)
    t = np.arange(n) / FS
    broad = np.cumsum(rng.standard_normal(n)) * 30.0
    broad -= np.convolve(broad, np.ones(2001) / 2001, mode="same")  # no slow drift
    f_inst = 7.0 + 0.4 * np.clip(t - 100.0, 0.0, None) / 140.0
    wander = np.where(t > 100.0, 600.0 * np.sin(2 * np.pi * np.cumsum(f_inst) / FS), 0.0)
    fixed = 400.0 * np.sin(2 * np.pi * 13.3 * t + 0.4)
    return t, broad, wander, fixed, f_inst


def test_track_lines_follows_a_late_and_wandering_line_and_a_fixed_one() -> None:
    t, broad, wander, fixed, f_inst = _lines_record()
    track = track_lines(broad + wander + fixed, FS)
    starts = np.asarray(track.starts)
    for k, lines in enumerate(track.lines):
        a = starts[k]
        b = starts[k + 1] if k + 1 < len(starts) else t.size
        assert any(abs(f - 13.3) < 0.05 for f in lines)  # the fixed line, in every block
        mid = a + 5000  # the block's first look: the minute centred here
        late = t[mid] > 100.0 + 30.0  # that minute holds the drifting line all along
        near = [f for f in lines if abs(f - f_inst[mid]) < 0.1]
        if late:
            assert near, (t[a], lines, f_inst[mid])
        if t[b - 1] < 100.0 - 30.0:
            assert not near  # not before it appears
    assert len(track.starts) > 3  # it moved with the line


def test_detect_lines_finds_nothing_in_broadband_content() -> None:
    _, broad, *_ = _lines_record(seed=7)
    looks = [detect_lines_hz(broad[a : a + 60_000], FS) for a in range(0, broad.size - 60_000, 10_000)]
    assert sum(len(x) for x in looks) == 0


def test_tracked_notch_removes_the_lines_and_keeps_the_rest() -> None:
    t, broad, wander, fixed, _ = _lines_record()
    x = broad + wander + fixed
    track = track_lines(x, FS)
    y = remove_tracked_inplace(x.copy(), FS, track)
    late = t > 140.0
    err_before = np.std((x - broad)[late])
    err_after = np.std((y - broad)[late])
    assert err_after < 0.25 * err_before  # measured 0.18: lines removed where they are
    # off the lines the content is kept: band 1-5 Hz, far from both lines
    import scipy.signal

    sos = scipy.signal.butter(4, [1.0, 5.0], btype="bandpass", fs=FS, output="sos")
    kept = scipy.signal.sosfiltfilt(sos, y)
    ref = scipy.signal.sosfiltfilt(sos, broad)
    assert np.std(kept[late] - ref[late]) < 0.05 * np.std(ref[late])


@pytest.mark.parametrize("model", ["halfcoach5", "coach10"])
def test_streaming_with_tracked_lines_equals_causal_batch(model: str) -> None:
    """Lines tracked in the stream (several, changing) and in the causal batch:
    the same looks at the same samples whatever the chunking; coach10 with its
    defaults (the lines out of the measured inputs, before its rear bogie's
    inputs are made from them)."""
    t_s, broad, wander, fixed, _ = _lines_record(n_s=200.0, seed=3)
    n = t_s.size
    t = (np.arange(n) * 1e6).astype(np.int64)
    v = 35.0 + 3.0 * np.sin(t_s / 9.0)
    d = np.cumsum(v) / FS
    f = 60e3 + np.vstack([broad, broad, 0.8 * broad, 0.8 * broad]) + wander + fixed
    params: VehicleParams = Coach10Params() if model == "coach10" else HalfCoach5Params()
    # coach10 with its defaults; halfcoach5 with the lines asked for
    cfg = EstimateConfig() if model == "coach10" else EstimateConfig(model="halfcoach5", notches=True)
    geo = Geometry()
    batch = estimate_profile(t, f, d, v, params, geo, cfg, causal=True)
    assert any(n.startswith("lines tracked") for n in batch.notes)
    for size in (n, 1000, 4321):
        st = StreamingEstimator(params, geo, cfg, FS)
        chunks = [
            st.push(t[a : a + size], f[:, a : a + size], d[a : a + size], v[a : a + size])
            for a in range(0, n, size)
        ]
        chunks.append(st.finish())
        s = st.assemble(chunks)
        assert len(st.line_history) >= 2 and any(abs(x - 13.3) < 0.05 for x in st.line_history[-1][1])
        np.testing.assert_array_equal(s.valid, batch.valid)
        ok = batch.valid
        scale = np.nanmax(np.abs(batch.estimate_mm))
        assert np.max(np.abs(s.estimate_mm[ok] - batch.estimate_mm[ok])) <= 1e-9 * scale
        assert s.delay_m == pytest.approx(batch.delay_m, rel=1e-9)
        assert s.line_hz == batch.line_hz


def test_ar_fill_follows_oscillations_a_straight_line_cuts() -> None:
    rng = np.random.default_rng(0)
    t = np.arange(20_000) / FS
    x = (
        1e5
        + 5e3 * np.sin(2 * np.pi * 9.0 * t)
        + 2e3 * np.sin(2 * np.pi * 17.0 * t + 1)
        + 100 * rng.standard_normal(t.size)
    )
    y = x.copy()
    y[5000:5045] = np.nan  # 45 ms: bridged, not masked
    y[9000:9200] = np.nan  # 200 ms: longer than max_gap, linear and masked
    ar, long_ar = fill_gaps(y, 50, 50, 500)
    lin, long_lin = bridge(y, 50)
    np.testing.assert_array_equal(long_ar, long_lin)
    assert long_ar[9000:9200].all() and not long_ar[5000:5045].any()
    e_ar = np.abs(ar - x)[5000:5045].max()
    e_lin = np.abs(lin - x)[5000:5045].max()
    assert e_ar < 0.3 * e_lin  # measured 0.17
    np.testing.assert_array_equal(ar[9000:9200], lin[9000:9200])
    np.testing.assert_array_equal(ar[np.isfinite(y)], x[np.isfinite(y)])


def test_ar_fill_cuts_the_models_ringing_after_a_short_dropout() -> None:
    """What the fill is for: a 40 ms dropout (bridged, unmasked) moves the
    estimate far less with the AR fill than with a straight line."""
    rng = np.random.default_rng(2)
    n = 60_000
    t_s = np.arange(n) / FS
    t = (np.arange(n) * 1e6).astype(np.int64)
    d = 45.0 * t_s
    base = 60e3 + 4e3 * np.sin(2 * np.pi * d / 9.0) + 2e3 * np.sin(2 * np.pi * d / 4.3)
    f = np.vstack([base, base, np.roll(base, 60), np.roll(base, 60)]) + 200 * rng.standard_normal((4, n))
    g = f.copy()
    g[:, 30_000:30_040] = np.nan
    params, geo = HalfCoach5Params(), Geometry()
    diffs = {}
    for ar in (0.0, 0.05):
        cfg = EstimateConfig(model="halfcoach5", gap_ar_s=ar)
        clean = estimate_profile(t, f, d, None, params, geo, cfg).estimate_mm
        hit = estimate_profile(t, g, d, None, params, geo, cfg).estimate_mm
        diffs[ar] = np.nanmax(np.abs(hit - clean))
    assert diffs[0.05] < 0.2 * diffs[0.0], diffs


def test_restart_segments_split_at_stops_only() -> None:
    valid = np.ones(100, bool)
    slow = np.zeros(100, bool)
    valid[20:25] = False  # a dropout: bridged, no restart
    valid[50:70] = False
    slow[55:65] = True  # a stop
    assert restart_segments(valid, slow) == [(0, 50), (70, 100)]
    assert restart_segments(np.ones(10, bool), np.zeros(10, bool)) == [(0, 10)]


def test_causal_band_restarts_after_a_stop_and_masks_its_start_up() -> None:
    from estimator.models.halfcoach5 import HalfCoach5Params as P
    from estimator.profile import make_plan

    plan = make_plan(P(), Geometry(), EstimateConfig(model="halfcoach5"), FS, None)
    m = 6000
    raw = np.sin(np.arange(m) * 0.25 / 8.0)
    raw[3000:3400] = 50.0  # the model's output during a stop: not the track
    valid = np.ones(m, bool)
    valid[3000:3400] = False
    slow = np.zeros(m, bool)
    slow[3100:3300] = True
    whole = CausalBand(plan).run(raw, valid, slow)
    band = CausalBand(plan)
    parts = [band.run(raw[a : a + 777], valid[a : a + 777], slow[a : a + 777]) for a in range(0, m, 777)]
    for k in range(3):
        np.testing.assert_allclose(np.concatenate([p[k] for p in parts]), whole[k], rtol=0, atol=1e-12)
    est, ok, _ = whole
    assert band.restarts == 1
    assert not ok[3400 : 3400 + plan.edge_bins].any() and ok[3400 + plan.edge_bins :].all()
    # whatever the model gave during the stop, the estimate after it is the same
    other = raw.copy()
    other[3000:3400] = -7.0
    est2, ok2, _ = CausalBand(plan).run(other, valid, slow)
    np.testing.assert_array_equal(ok, ok2)
    np.testing.assert_allclose(est[3400:], est2[3400:], rtol=0, atol=1e-12)
    assert np.abs(est[2990:3000] - est2[2990:3000]).max() == 0.0
