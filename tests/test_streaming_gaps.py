"""Streaming fills short force dropouts as the batch does, with a bounded
look-ahead (issue #11 item 5): the chunked fill equals the whole-record one
whatever the chunking, no bin changes once emitted, the look-ahead is
measured, and the delay stays the batch causal path's."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from estimator.batch import estimate_profile
from estimator.causal_gaps import DropoutFill, Released, fill_dropouts
from estimator.gaps import fill_gaps, fill_reach
from estimator.inputs import gap_fill_orders
from estimator.models.halfcoach5 import HalfCoach5Params
from estimator.profile import EstimateConfig, Geometry
from estimator.streaming import StreamingEstimator

FS = 1000.0
CFG = EstimateConfig(model="halfcoach5", line_hz=None)
MAX_GAP = int(round(CFG.max_gap_s * FS))
REACH = fill_reach(*gap_fill_orders(CFG, FS))


def _signal(n: int, seed: int) -> np.ndarray:
    """Two rows of oscillating 'forces' [N] with a little noise."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) / FS
    base = 6e4 + 4e3 * np.sin(2 * np.pi * 9.0 * t) + 2e3 * np.sin(2 * np.pi * 3.1 * t + 1.0)
    return np.vstack([base, np.roll(base, 70)]) + 50.0 * rng.standard_normal((2, n))


def _holed(u: np.ndarray, seed: int) -> np.ndarray:
    """Dropouts of every kind: short, exactly max_gap, one longer, a cluster of
    close short ones, one row only, at the very start and at the very end."""
    rng = np.random.default_rng(seed)
    g = u.copy()
    n = u.shape[1]
    g[:, :7] = np.nan  # the stream's lead
    for a in (900, 1700, 2400, 4200, 4700, 7100, 9300, 10400, 11200):
        g[:, a : a + int(rng.integers(1, MAX_GAP + 1))] = np.nan
    g[:, 3000 : 3000 + MAX_GAP] = np.nan  # exactly the longest short one
    g[:, 3100 : 3100 + MAX_GAP + 1] = np.nan  # the shortest long one, close after it
    g[:, 5200:5230] = np.nan  # a cluster: three short ones within one AR context
    g[:, 5300:5310] = np.nan
    g[:, 5350:5390] = np.nan
    g[1, 6400:6420] = np.nan  # one row only
    g[0, 6410:6480] = np.nan  # overlapping, long in that row
    g[:, 8000:8900] = np.nan  # a long one
    g[:, n - 12 :] = np.nan  # the stream's end
    return g


def _chunked(fill: DropoutFill, u: np.ndarray, cuts: np.ndarray) -> list[Released]:
    n = u.shape[1]
    t = np.arange(n, dtype=np.int64) * 1_000_000
    d = np.arange(n) * 0.04
    bounds = np.r_[0, cuts, n]
    out = [fill.push(u[:, a:b], t[a:b], d[a:b], None) for a, b in zip(bounds[:-1], bounds[1:], strict=True)]
    return out + [fill.finish()]


def _inside_gaps_and_lookahead(g: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Chunk boundaries inside dropouts and inside the look-ahead after them."""
    bad = ~np.isfinite(g).all(axis=0)
    starts = np.flatnonzero(np.diff(bad.astype(int)) == 1) + 1
    stops = np.flatnonzero(np.diff(bad.astype(int)) == -1) + 1
    cuts = [*(starts + 1), *((starts + stops) // 2), *(stops + REACH // 2), *(stops + REACH - 1)]
    cuts += list(rng.integers(1, g.shape[1], 20))
    return np.unique(np.clip(cuts, 1, g.shape[1] - 1))


def test_chunked_fill_is_fill_gaps_on_the_whole_record() -> None:
    """The stream's fill equals the whole record's (fill_gaps per row, long
    runs held), for boundaries inside gaps and inside the look-ahead."""
    u = _signal(12_000, seed=1)
    g = _holed(u, seed=2)
    whole, long = fill_dropouts(g, CFG, FS)
    for j in range(g.shape[0]):  # the short runs are exactly the batch's fill (gaps.fill_gaps)
        batch, batch_long = fill_gaps(g[j], MAX_GAP, *gap_fill_orders(CFG, FS))
        short = ~np.isfinite(g[j]) & ~batch_long
        np.testing.assert_array_equal(whole[j][short], batch[short])
        assert batch_long[3100 : 3100 + MAX_GAP + 1].all() and not batch_long[3000 : 3000 + MAX_GAP].any()
    rng = np.random.default_rng(3)
    ref_held = None
    for cuts in (np.zeros(0, np.int64), np.arange(1, g.shape[1]), _inside_gaps_and_lookahead(g, rng)):
        parts = _chunked(DropoutFill(CFG, FS, 2), g, cuts)
        filled = np.hstack([p.u for p in parts])
        np.testing.assert_allclose(filled, whole, rtol=1e-12, atol=0)
        np.testing.assert_array_equal(np.concatenate([p.long for p in parts]), long)
        np.testing.assert_array_equal(
            np.concatenate([p.time_ns for p in parts]), np.arange(g.shape[1]) * 10**6
        )
        # the look-ahead depends on the samples, not on the chunking
        held = np.concatenate([p.held for p in parts])
        if ref_held is not None:
            np.testing.assert_array_equal(held, ref_held)
        ref_held = held
    assert np.isfinite(whole).all()


def test_short_dropout_waits_for_its_reach_and_the_wait_is_measured() -> None:
    """A 30 ms dropout holds the stream back until REACH samples after it are
    in, not longer; samples away from it go through at once."""
    u = _signal(6000, seed=4)
    g = u.copy()
    g[:, 2000:2030] = np.nan
    fill = DropoutFill(CFG, FS, 2)
    t, d = np.arange(6000, dtype=np.int64), np.zeros(6000)
    out = [fill.push(g[:, i : i + 1], t[i : i + 1], d[i : i + 1], None).time_ns.size for i in range(6000)]
    released = np.cumsum(out)
    assert released[1999] == 2000  # no wait before the dropout
    assert released[2030 + REACH - 2] == 2000  # the dropout and what follows wait ...
    assert released[2030 + REACH - 1] == 2030 + REACH  # ... for its reach, then go
    assert released[-1] == 6000
    fill2 = DropoutFill(CFG, FS, 2)
    held = np.concatenate([fill2.push(g, t, d, None).held, fill2.finish().held])
    assert held.max() == 2030 + REACH - 2001  # the dropout's first sample waited longest
    assert held[:2000].max() == 0 and held[2030 + REACH :].max() == 0


def _record(n: int = 60_000, seed: int = 5):
    rng = np.random.default_rng(seed)
    t_s = np.arange(n) / FS
    t = (np.arange(n) * 1e6).astype(np.int64)
    v = 40.0 + 4.0 * np.sin(t_s / 8.0)
    d = np.cumsum(v) / FS
    base = 60e3 + 4e3 * np.sin(2 * np.pi * d / 9.0) + 2e3 * np.sin(2 * np.pi * d / 4.3)
    f = np.vstack([base, base, np.roll(base, 60), np.roll(base, 60)]) + 200 * rng.standard_normal((4, n))
    return t, f, d, v


def _stream(params, cfg, t, f, d, v, size: int | np.ndarray):
    st = StreamingEstimator(params, Geometry(), cfg, FS)
    cuts = np.asarray(size) if isinstance(size, np.ndarray) else np.arange(size, t.size, size)
    bounds = np.r_[0, cuts, t.size]
    chunks = [
        st.push(t[a:b], f[:, a:b], d[a:b], v[a:b]) for a, b in zip(bounds[:-1], bounds[1:], strict=True)
    ]
    chunks.append(st.finish())
    return st, chunks, st.assemble(chunks)


def _assert_streams_as_batch(params, cfg, t, f, d, v, batch, sizes):
    """Streaming ``f`` in every chunking of ``sizes`` masks exactly what ``batch``
    masks and gives its estimate (to 1e-9 of its peak); returns the last run."""
    for size in sizes:
        st, _, s = _stream(params, cfg, t, f, d, v, size)
        np.testing.assert_array_equal(s.valid, batch.valid)
        ok = batch.valid
        scale = np.nanmax(np.abs(batch.estimate_mm))
        assert np.max(np.abs(s.estimate_mm[ok] - batch.estimate_mm[ok])) <= 1e-9 * scale
        yield st, s


def test_streaming_fill_recovers_the_signal_as_batch_does() -> None:
    """Three 40 ms dropouts: streaming now fills them (unmasked) and its
    estimate stays as close to the clean run's as the batch's does; the
    straight-line fill (gap_ar_s=0) moves it far more."""
    t, f, d, v = _record()
    g = f.copy()
    for a in (20_000, 31_000, 42_000):
        g[:, a : a + 40] = np.nan
    params = HalfCoach5Params()
    diffs = {}
    for ar in (0.0, 0.05):
        cfg = EstimateConfig(model="halfcoach5", line_hz=None, gap_ar_s=ar)
        _, _, clean = _stream(params, cfg, t, f, d, v, 1000)
        _, _, hit = _stream(params, cfg, t, g, d, v, 1000)
        np.testing.assert_array_equal(hit.valid, clean.valid)  # short dropouts: nothing masked
        diffs[ar] = np.nanmax(np.abs(hit.estimate_mm - clean.estimate_mm))
        if ar:
            b_clean = estimate_profile(t, f, d, v, params, Geometry(), cfg).estimate_mm
            b_hit = estimate_profile(t, g, d, v, params, Geometry(), cfg).estimate_mm
            batch_diff = np.nanmax(np.abs(b_hit - b_clean))
            scale = np.nanmax(np.abs(clean.estimate_mm))
            assert diffs[ar] < 0.03 * scale  # measured 0.017 (0.19 mm of 11 mm)
            assert diffs[ar] < 1.25 * batch_diff  # measured 1.03: the batch's recovery
    assert diffs[0.05] < 0.6 * diffs[0.0], diffs  # measured 0.41


def test_streaming_equals_causal_batch_with_cuts_in_gaps_and_lookahead() -> None:
    """Chunk boundaries inside dropouts and inside the look-ahead after them:
    the same profile and delay as the batch causal path, every chunking."""
    t, f, d, v = _record(seed=6)
    g = f.copy()
    rng = np.random.default_rng(7)
    for a in rng.choice(np.arange(2000, t.size - 3000, 1500), 14, replace=False):
        g[:, a : a + int(rng.integers(2, MAX_GAP + 1))] = np.nan
    g[:, 30_000:30_300] = np.nan  # one long one: masked with its settle
    g[2, 45_000:45_020] = np.nan  # one channel only
    params = HalfCoach5Params()
    batch = estimate_profile(t, g, d, v, params, Geometry(), CFG, causal=True)
    cuts = _inside_gaps_and_lookahead(g, rng)
    for st, s in _assert_streams_as_batch(params, CFG, t, g, d, v, batch, (cuts, 997, t.size)):
        assert s.delay_m == pytest.approx(batch.delay_m, rel=1e-9)  # measured on the filled run
        assert 0 < st.lookahead[0] <= st.lookahead_bound_s
    # only the long dropout is masked now (with its settle): 3.2 % of the profile
    # masked, against 30.0 % when every dropout is (max_gap_s=0, the old streaming rule)
    everything = estimate_profile(t, g, d, v, params, Geometry(), replace(CFG, max_gap_s=0.0), causal=True)
    assert batch.masked_share < 0.05 and everything.masked_share > 0.25


def test_no_bin_changes_after_it_is_emitted() -> None:
    """Two streams that share their first 25 000 samples and differ afterwards
    (other forces, another dropout) emit exactly the same bins up to and
    including the push where they part, because the short dropout just
    before it holds everything after it back until its fill's look-ahead is
    in; then they differ (the fill uses what came after).  Every bin is
    emitted once, in order, and is the final profile's."""
    t, f, d, v = _record(seed=8)
    g = f.copy()
    g[:, 24_950:24_990] = np.nan
    other = g.copy()
    rng = np.random.default_rng(9)
    other[:, 25_000:] += 3e3 * rng.standard_normal((4, t.size - 25_000))
    other[:, 25_100:25_130] = np.nan
    params = HalfCoach5Params()
    cuts = np.arange(700, t.size, 700)  # push 35 is [24 500, 25 200): the one where they part
    _, ca, pa = _stream(params, CFG, t, g, d, v, cuts)
    _, cb, _ = _stream(params, CFG, t, other, d, v, cuts)
    for a, b in zip(ca[:36], cb[:36], strict=True):
        np.testing.assert_array_equal(a.estimate_mm, b.estimate_mm)
        np.testing.assert_array_equal(a.valid, b.valid)
    assert ca[35].time_rel_ns.max() / 1e6 < 24_950  # nothing from the dropout on yet
    assert ca[36].time_rel_ns.max() / 1e6 > 24_990  # the fill known (24 990 + REACH <= 25 900): through
    assert not np.array_equal(ca[36].estimate_mm, cb[36].estimate_mm, equal_nan=True)
    dist = np.concatenate([c.distance_m for c in ca])
    assert np.all(np.diff(dist) > 0)
    np.testing.assert_array_equal(np.concatenate([c.estimate_mm for c in ca]), pa.estimate_mm)


def test_streaming_without_dropouts_has_no_lookahead() -> None:
    t, f, d, v = _record(n=30_000, seed=10)
    st, _, _ = _stream(HalfCoach5Params(), CFG, t, f, d, v, 500)
    assert st.lookahead == (0.0, 0.0, 0.0)
    assert st.lookahead_bound_s == pytest.approx((MAX_GAP + REACH) / FS)


def test_first_valid_bins_after_a_start_at_speed_match_a_stream_already_running() -> None:
    """A stream that starts at speed (the model starts from rest, not from the
    moving vehicle's state) masks the model's settling first, as after a long
    dropout (coach10: from where its rear bogie has left the start, one bogie
    spacing on); its first valid bins are then within 10 % of the rms of a
    stream that had been running for 30 s (measured 4.2 % from 1.44 s on;
    6.7 % with the fixed 1 s, 21 % without the settle, coach10), and within
    1 % 250 m later (measured 0.5 %)."""
    from estimator.models.coach10 import Coach10Params

    t, f, d, v = _record(n=80_000, seed=11)
    params = Coach10Params()
    cfg = replace(CFG, model="coach10")
    _, _, whole = _stream(params, cfg, t, f, d, v, 1000)
    k = 30_000
    late_st, _, late = _stream(params, cfg, t[k:], f[:, k:], d[k:], v[k:], 1000)
    start_s = (late.time_ns - late.time_ns.min()) / 1e9
    rear_s = 2 * params.l_b / v[k]  # the rear bogie reaches the start
    assert not late.valid[start_s < rear_s + late_st.settle_s - 0.05].any()
    pos = np.searchsorted(whole.chainage_m, late.chainage_m[0])
    w = whole.estimate_mm[pos : pos + late.chainage_m.size]
    ok = late.valid & np.isfinite(w)
    first = int(np.flatnonzero(ok)[0])
    err = np.abs(late.estimate_mm - w) / np.nanstd(w[ok])
    assert np.nanmax(err[first : first + 100]) < 0.1
    assert np.nanmax(err[first + 1000 : first + 1100]) < 0.01


def test_causal_restarts_mask_the_models_settling_from_where_the_rear_bogie_leaves() -> None:
    """``gap_settle="model"`` (the default): the causal paths mask the model's
    own settling time (``model_settle_s``, as the batch) after a long dropout
    and after the start, counted from the last sample whose look-back
    (coach10's rear bogie, 2 l_b behind) still meets them; "fixed" masks
    ``gap_settle_s`` from the dropout itself and ignores the look-back."""
    from estimator.causal_gaps import causal_restarts, causal_settle_s
    from estimator.inputs import band_low_hz, model_settle_s
    from estimator.models.coach10 import Coach10Params

    params = Coach10Params()
    cfg = replace(CFG, model="coach10")
    n = 20_000
    d = np.arange(n) * 0.04  # 40 m/s
    long = np.zeros(n, bool)
    long[10_000:10_300] = True
    settle = causal_settle_s(cfg, cfg.spec, params, FS)
    assert settle == model_settle_s(cfg.spec, params, FS, cfg.highpass_hz, band_low_hz(cfg)) > 0.5
    k = int(round(settle * FS))
    # the rear bogie's input is interpolated at d - 2 l_b: it meets a masked sample
    # while that position lies before the next unmasked one
    rear_at = d - 2 * params.l_b
    start_end = int(np.searchsorted(rear_at, d[1]))  # ~450 samples: 18 m at 40 m/s
    gap_end = int(np.searchsorted(rear_at, d[10_300]))
    assert start_end == pytest.approx(451, abs=1) and gap_end == pytest.approx(10_750, abs=1)
    got = causal_restarts(long, d, cfg.spec, params, cfg, FS, 2)
    want = np.zeros(n, bool)
    want[: start_end + k] = True  # the start, the rear bogie over it (values clamp), then the settling
    want[10_000 : gap_end + k] = True  # the dropout, the rear bogie over it, the settling
    np.testing.assert_array_equal(got, want)
    fixed = replace(cfg, gap_settle="fixed")
    got = causal_restarts(long, d, cfg.spec, params, fixed, FS, 2)
    want = np.zeros(n, bool)
    want[:1000] = True  # gap_settle_s from the stream's start
    want[10_000 : 10_300 + 1000] = True
    np.testing.assert_array_equal(got, want)


def test_streaming_equals_causal_batch_with_the_models_settling_and_look_back() -> None:
    """coach10 with a long dropout: the streaming run masks exactly what the
    batch causal path masks (the model's settling and the rear bogie's
    look-back, ``gap_settle="model"``) and gives the same estimate, every
    chunking, cuts inside the dropout and inside the look-back included; the
    masked stretch after the dropout ends where the rear bogie has passed it
    and the model has settled (within a bin), later than "fixed"'s."""
    from estimator.models.coach10 import Coach10Params

    t, f, d, v = _record(n=60_000, seed=13)
    g = f.copy()
    g[:, 30_000:30_300] = np.nan
    params = Coach10Params()
    results = {}
    for mode in ("model", "fixed"):
        cfg = replace(CFG, model="coach10", gap_settle=mode)
        batch = estimate_profile(t, g, d, v, params, Geometry(), cfg, causal=True)
        rear = int(np.searchsorted(d, d[30_299] + 2 * params.l_b))
        cuts = np.array([1000, 30_150, 30_300, rear - 3, rear + 5, 45_000])
        st, _ = list(_assert_streams_as_batch(params, cfg, t, g, d, v, batch, (cuts, 997, t.size)))[-1]
        t_s = (batch.time_ns - batch.time_ns.min()) / 1e9
        after = (t_s > 30.0) & (t_s < 40.0)
        results[mode] = float(t_s[after & ~batch.valid].max())  # the end of the masked stretch [s]
        end = 30.3 + (rear - 30_300) / FS + st.settle_s if mode == "model" else 30.3 + cfg.gap_settle_s
        assert results[mode] == pytest.approx(end, abs=0.25 / v[30_000] + 2 * params.a / v[30_000])
    assert results["model"] > results["fixed"] + 0.3  # the look-back's 0.4 s, minus 0.05 s of settling
