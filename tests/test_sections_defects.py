"""Per-200 m sections and isolated defects (estimator/sections.py, estimator/defects.py),
checked against closed forms and independently computed band-passed dips."""

from __future__ import annotations

import numpy as np
import pyarrow as pa
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from estimator.bands import Band, bandpass
from estimator.defects import detect_defects
from estimator.sections import compute_sections
from schemas.dataset import DEFECT_FIELDS, SECTION_FIELDS
from schemas.errors import ParameterError
from schemas.limits import Severity, load_limits

LIMITS = load_limits()
STEP = 0.25


def grid(start_m: float, length_m: float) -> np.ndarray:
    return start_m + STEP * np.arange(int(round(length_m / STEP)))


# --------------------------------------------------------------------------- sections


def test_sections_align_to_multiples_of_200_m_and_sd_is_the_sample_sd() -> None:
    x = grid(12037.25, 700.0)  # 12037.25 .. 12737.0
    rng = np.random.default_rng(3)
    level = rng.normal(0.0, 1.0, x.size)
    s = compute_sections(x, level, np.ones(x.size, bool), np.full(x.size, 44.0), LIMITS)
    assert s.chainage_start_m.tolist() == [12000.0, 12200.0, 12400.0, 12600.0]
    assert (s.chainage_end_m - s.chainage_start_m == 200.0).all()
    for k, lo in enumerate(s.chainage_start_m):
        inside = (x >= lo) & (x < lo + 200.0)
        assert s.estimate.coverage_pct[k] == pytest.approx(100.0 * inside.sum() / 800)
        if s.estimate.coverage_pct[k] >= LIMITS.sections.min_coverage_pct:
            assert s.sd_mm[k] == pytest.approx(np.std(level[inside], ddof=1), rel=1e-9)
            assert s.estimate.max_abs_mm[k] == pytest.approx(np.max(np.abs(level[inside])))
    # the first section holds 651 grid points (81.4 %), the last 549 (68.6 %): both above 50 %
    assert s.estimate.coverage_pct[0] == pytest.approx(100 * 651 / 800)
    assert s.estimate.coverage_pct[-1] == pytest.approx(100 * 549 / 800)
    assert s.mean_speed_kmh == pytest.approx(np.full(4, 44.0 * 3.6))


def test_a_section_boundary_point_belongs_to_the_section_it_starts() -> None:
    x = grid(12000.0, 400.25)  # ends exactly on 12400
    s = compute_sections(x, np.zeros(x.size), np.ones(x.size, bool), np.full(x.size, 30.0), LIMITS)
    assert s.chainage_start_m.tolist() == [12000.0, 12200.0, 12400.0]
    assert s.estimate.coverage_pct.tolist() == [100.0, 100.0, 100.0 / 800]


def test_masked_share_lowers_coverage_and_empties_thin_sections_as_null() -> None:
    x = grid(0.0, 600.0)
    level = np.sin(2 * np.pi * x / 12.0)
    valid = np.ones(x.size, bool)
    valid[(x >= 200) & (x < 300)] = False  # section 2: 50 % exactly, kept
    valid[(x >= 400) & (x < 550)] = False  # section 3: 25 %: no figure
    level[~valid] = np.nan
    s = compute_sections(x, level, valid, np.full(x.size, 40.0), LIMITS)
    assert s.estimate.coverage_pct.tolist() == [100.0, 50.0, 25.0]
    assert np.isfinite(s.sd_mm[:2]).all() and np.isnan(s.sd_mm[2])
    assert s.quality_class[2] is None and s.quality_class[0] is not None
    t = s.to_arrow()
    assert t.schema == pa.schema(SECTION_FIELDS)
    for name in ("sd_mm", "max_abs_mm", "quality_class"):
        assert t.column(name).null_count == 1
    # no NaN anywhere in the Arrow table: NULL instead
    for col in t.columns:
        if pa.types.is_floating(col.type):
            v = col.to_numpy(zero_copy_only=False)
            assert not np.isnan(v[~np.asarray(col.is_null())]).any()
    # no reference given: its columns are all NULL
    assert t.column("reference_sd_mm").null_count == len(s)


def test_quality_class_follows_the_speed_band_thresholds_and_line_speed_overrides() -> None:
    x = grid(0.0, 400.0)
    unit = np.sin(2 * np.pi * x / 10.0) * np.sqrt(2.0)  # sd 1.0 (over whole periods)
    for speed_kmh in (60.0, 150.0, 250.0):
        band = LIMITS.band_for(speed_kmh)
        bounds = band.sd_class_limits_mm
        for sd, expect in ((bounds[0] * 0.9, "A"), (bounds[1] * 0.99, "B"), (bounds[2] * 1.1, "D")):
            s = compute_sections(
                x, sd * unit, np.ones(x.size, bool), np.full(x.size, speed_kmh / 3.6), LIMITS
            )
            assert s.speed_band == [band.name, band.name]
            assert s.quality_class == [expect, expect], (speed_kmh, sd)
    s = compute_sections(
        x, 1.1 * unit, np.ones(x.size, bool), np.full(x.size, 250 / 3.6), LIMITS, line_speed_kmh=70.0
    )
    assert s.speed_band == ["V<=80", "V<=80"] and s.quality_class == ["A", "A"]


def test_reference_columns_are_computed_the_same_way() -> None:
    x = grid(1000.0, 400.0)
    est = np.sin(2 * np.pi * x / 8.0)
    ref = 2.0 * est
    ref[:40] = np.nan
    s = compute_sections(
        x, est, np.ones(x.size, bool), np.full(x.size, 40.0), LIMITS, reference_mm=ref, band="D1"
    )
    assert s.reference is not None
    assert s.reference.sd_mm == pytest.approx(2.0 * s.sd_mm, rel=2e-3)
    assert s.reference.coverage_pct.tolist() == [95.0, 100.0]
    t = s.to_arrow()
    assert t.column("band").to_pylist() == ["D1", "D1"]
    assert t.column("reference_quality_class").null_count == 0


@settings(max_examples=30, deadline=None)
@given(st.floats(-5000.0, 5000.0), st.floats(10.0, 1500.0))
def test_sections_cover_the_grid_exactly_once(start: float, length: float) -> None:
    x = np.round(start / STEP) * STEP + STEP * np.arange(int(length / STEP))
    s = compute_sections(x, np.zeros(x.size), np.ones(x.size, bool), np.full(x.size, 40.0), LIMITS)
    assert s.chainage_start_m[0] <= x[0] < s.chainage_end_m[0]
    assert s.chainage_start_m[-1] <= x[-1] < s.chainage_end_m[-1]
    assert (np.diff(s.chainage_start_m) == 200.0).all()
    assert np.all(np.mod(s.chainage_start_m, 200.0) == 0.0)
    assert s.estimate.coverage_pct.sum() * 800 / 100 == pytest.approx(x.size)


@pytest.mark.parametrize(
    ("args", "message"),
    [
        ((np.arange(10.0)[::-1], np.zeros(10), np.ones(10, bool), np.zeros(10)), "must increase"),
        ((np.arange(10.0), np.zeros(9), np.ones(10, bool), np.zeros(10)), "equal length"),
        ((np.r_[0.0, 0.25, 0.75], np.zeros(3), np.ones(3, bool), np.zeros(3)), "uniform grid"),
        ((np.zeros(1), np.zeros(1), np.ones(1, bool), np.zeros(1)), "no sections"),
    ],
)
def test_sections_refuse_bad_grids(
    args: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray], message: str
) -> None:
    with pytest.raises(ParameterError, match=message):
        compute_sections(*args, LIMITS)


# --------------------------------------------------------------------------- defects


def raised_cosine_dip(x: np.ndarray, centre_m: float, depth_mm: float, length_m: float) -> np.ndarray:
    u = (x - centre_m) / length_m + 0.5
    out = np.zeros_like(x)
    inside = (u >= 0) & (u <= 1)
    out[inside] = -depth_mm * 0.5 * (1 - np.cos(2 * np.pi * u[inside]))
    return out


DIPS = [(1300.0, 6.0, 8.0), (1700.0, 12.0, 12.0), (2100.0, 3.0, 4.0), (2500.0, 8.0, 6.0)]


def d1_track(noise_mm: float = 0.0, seed: int = 0) -> tuple[np.ndarray, np.ndarray, list[np.ndarray]]:
    """Four raised-cosine dips, band-passed to D1 as the estimator does; each dip also alone."""
    x = grid(1000.0, 2000.0)
    bp = bandpass(Band.D1, STEP)
    alone = [bp.apply(raised_cosine_dip(x, c, d, w)) for c, d, w in DIPS]
    level = np.sum(alone, axis=0) + np.random.default_rng(seed).normal(0, noise_mm, x.size)
    return x, level, alone


def test_band_passed_dips_are_found_at_their_peak_with_their_amplitude() -> None:
    x, level, alone = d1_track()
    d = detect_defects(x, level, np.ones(x.size, bool), np.full(x.size, 150 / 3.6), LIMITS)
    assert len(d) == len(DIPS)  # overshoot lobes beside each dip are not defects of their own
    for k, one in enumerate(alone):
        i = int(np.argmax(np.abs(one)))
        assert d.chainage_m[k] == pytest.approx(x[i], abs=STEP)
        # the oracle: the band-passed dip's own extreme (the local mean of a band-passed dip is ~0)
        assert d.amplitude_mm[k] == pytest.approx(abs(one[i]), rel=0.02)
        assert d.peak_mm[k] < 0
        above = np.abs(one) >= LIMITS.detection.threshold_mm
        lo, hi = i, i
        while above[lo - 1]:
            lo -= 1
        while above[hi + 1]:
            hi += 1
        assert d.chainage_start_m[k] == pytest.approx(x[lo], abs=STEP)
        assert d.chainage_end_m[k] == pytest.approx(x[hi], abs=STEP)
        assert d.chainage_start_m[k] < d.chainage_m[k] < d.chainage_end_m[k]
    assert d.length_m == pytest.approx(d.chainage_end_m - d.chainage_start_m)
    assert d.speed_kmh == pytest.approx(np.full(4, 150.0))
    assert set(d.speed_band) == {"120<V<=160"}


def test_noise_below_the_threshold_moves_peaks_by_less_than_a_metre() -> None:
    x, level, alone = d1_track(noise_mm=0.15, seed=11)
    d = detect_defects(x, level, np.ones(x.size, bool), np.full(x.size, 40.0), LIMITS)
    assert len(d) == len(DIPS)
    for k, one in enumerate(alone):
        assert abs(d.chainage_m[k] - x[np.argmax(np.abs(one))]) < 1.0
        assert d.amplitude_mm[k] == pytest.approx(np.max(np.abs(one)), abs=0.4)


def test_severity_against_the_speed_band_limits() -> None:
    x, level, _ = d1_track()
    for speed_kmh in (70.0, 150.0, 250.0):
        d = detect_defects(x, level, np.ones(x.size, bool), np.full(x.size, speed_kmh / 3.6), LIMITS)
        band = LIMITS.band_for(speed_kmh)
        assert d.severity == [band.severity(a) for a in d.amplitude_mm]
    d = detect_defects(x, level, np.ones(x.size, bool), np.full(x.size, 250 / 3.6), LIMITS)
    assert Severity.IMMEDIATE_ACTION in d.severity or Severity.INTERVENTION in d.severity
    slow = detect_defects(
        x, level, np.ones(x.size, bool), np.full(x.size, 250 / 3.6), LIMITS, line_speed_kmh=60.0
    )
    assert set(slow.speed_band) == {"V<=80"}
    assert all(s.rank <= f.rank for s, f in zip(slow.severity, d.severity, strict=True))
    worst = d.worst(2)
    assert d.amplitude_mm[worst[0]] == d.amplitude_mm.max()


def test_masked_samples_hide_a_defect_and_nan_speed_is_null() -> None:
    x, level, _ = d1_track()
    valid = np.ones(x.size, bool)
    valid[np.abs(x - 1700.0) < 20.0] = False
    speed = np.full(x.size, np.nan)
    d = detect_defects(x, level, valid, speed, LIMITS)
    assert len(d) == 3 and np.all(np.abs(d.chainage_m - 1700.0) > 15.0)
    t = d.to_arrow()
    assert t.schema == pa.schema(DEFECT_FIELDS)
    assert t.column("speed_kmh").null_count == 3
    assert t.column("severity").to_pylist() == [s.value for s in d.severity]


def test_a_flat_or_tiny_profile_has_no_defects() -> None:
    x = grid(0.0, 500.0)
    assert len(detect_defects(x, np.zeros(x.size), np.ones(x.size, bool), np.zeros(x.size), LIMITS)) == 0
    assert detect_defects(x[:2], np.zeros(2), np.ones(2, bool), np.zeros(2), LIMITS).to_arrow().num_rows == 0


def test_defects_refuse_bad_input() -> None:
    with pytest.raises(ParameterError, match="equal length"):
        detect_defects(np.arange(5.0), np.zeros(4), np.ones(5, bool), np.zeros(5), LIMITS)
    with pytest.raises(ParameterError, match="must increase"):
        detect_defects(np.arange(5.0)[::-1], np.zeros(5), np.ones(5, bool), np.zeros(5), LIMITS)


@pytest.mark.parametrize(
    "module", ["estimator.sections", "estimator.defects", "estimator.unassessed", "schemas.limits"]
)
def test_docstring_examples_hold(module: str) -> None:
    import doctest
    import importlib

    result = doctest.testmod(importlib.import_module(module))
    assert result.attempted > 0 and result.failed == 0


# --------------------------------------------------------------------------- report analyses


def test_welch_spectra_hold_the_variance_and_skip_gaps() -> None:
    from estimator.analysis import welch_spectra

    x = grid(0.0, 4000.0)
    rng = np.random.default_rng(5)
    ref = np.sin(2 * np.pi * x / 10.0) + 0.5 * np.sin(2 * np.pi * x / 4.0)
    est = 0.8 * ref + rng.normal(0, 0.05, x.size)
    est[4000:4100] = np.nan  # a masked stretch: no zero-filled hole in the spectrum
    s = welch_spectra(ref, est, STEP, segment_m=200.0)
    df = 1.0 / 200.0
    # Parseval: the PSD integrates to the variance (0.5 + 0.125 for the two sines)
    assert np.sum(s.reference_psd) * df == pytest.approx(0.625, rel=0.03)
    for lo, hi, expect in ((3.0, 6.0, 4.0), (6.0, 20.0, 10.0)):
        sel = (s.wavelength_m > lo) & (s.wavelength_m < hi)
        assert s.wavelength_m[sel][np.argmax(s.reference_psd[sel])] == pytest.approx(expect)
    i10 = np.argmin(np.abs(s.wavelength_m - 10.0))
    assert s.estimate_psd[i10] / s.reference_psd[i10] == pytest.approx(0.64, rel=0.02)
    # two valid stretches of 1000 m and 2975 m: 9 + 28 segments of 200 m at 50 % overlap
    assert s.segments == 9 + 28
    with pytest.raises(ParameterError, match="no valid stretch"):
        welch_spectra(ref[:100], est[:100], STEP)


def test_r_by_speed_bins_within_a_run() -> None:
    from estimator.analysis import r_by_speed

    x = grid(0.0, 3000.0)
    rng = np.random.default_rng(2)
    ref = rng.normal(0, 1, x.size)
    speed = np.where(x < 1500, 152.0, 167.0)
    noise = np.where(x < 1500, 0.2, 1.0)
    est = ref + rng.normal(0, 1, x.size) * noise
    b = r_by_speed(ref, est, speed, bin_kmh=5.0)
    assert b.speed_kmh.tolist() == [152.5, 167.5]
    assert b.r[0] == pytest.approx(1 / np.sqrt(1 + 0.04), abs=0.01)
    assert b.r[1] == pytest.approx(1 / np.sqrt(2), abs=0.02)
    assert b.n_samples.tolist() == [6000, 6000]
    few = r_by_speed(ref, est, speed, min_samples=7000)
    assert few.speed_kmh.size == 0


def test_an_opposite_peak_is_dropped_as_a_lobe_only_when_small_enough() -> None:
    x = grid(0.0, 400.0)

    def bump(at: float, amp: float) -> np.ndarray:
        t = (x - at) / 1.2
        return amp * np.exp(-(t**2) / 2)

    ratio = LIMITS.detection.lobe_ratio
    ones, speed = np.ones(x.size, bool), np.full(x.size, 40.0)
    # a dip with a hump 6 m away at 0.9 x ratio of its size: the hump is a lobe
    lobe = detect_defects(x, bump(200, -5.0) + bump(206, 5.0 * ratio * 0.9), ones, speed, LIMITS)
    assert lobe.chainage_m.tolist() == pytest.approx([200.0])
    # the same hump at 1.1 x ratio: not explained by the dip, both listed
    both = detect_defects(x, bump(200, -5.0) + bump(206, 5.0 * ratio * 1.1), ones, speed, LIMITS)
    assert both.chainage_m == pytest.approx([200.0, 206.0], abs=0.3)
    # same sign, close: two defects, never merged
    pair = detect_defects(x, bump(200, -5.0) + bump(205, -2.0), ones, speed, LIMITS)
    assert len(pair) == 2
    # far enough apart, a small opposite peak is a defect of its own
    far = detect_defects(
        x, bump(200, -5.0) + bump(200 + LIMITS.detection.min_separation_m + 1, 2.0), ones, speed, LIMITS
    )
    assert len(far) == 2


# --------------------------------------------------------------------------- not assessed: masked stretches


def masked_track(lo_m: float, hi_m: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``d1_track`` with the estimate masked over [lo_m, hi_m): (x, estimate, valid, the level there)."""
    x, level, _ = d1_track()
    valid = ~((x >= lo_m) & (x < hi_m))
    return x, np.where(valid, level, np.nan), valid, np.where(valid, np.nan, level)


def stretches(x: np.ndarray, valid: np.ndarray, masked: np.ndarray | None = None):  # noqa: ANN201
    from estimator.unassessed import unassessed_stretches

    return unassessed_stretches(x, valid, np.full(x.size, 40.0), min_speed_mps=12.5, masked_level_mm=masked)


def test_a_dip_inside_a_masked_stretch_comes_out_masked_at_its_chainage() -> None:
    x, est, valid, there = masked_track(1680.0, 1725.0)  # the 12 mm dip at 1700 m, and its lobes
    gaps = stretches(x, valid, there)
    hidden = detect_defects(x, est, valid, np.full(x.size, 40.0), LIMITS, unassessed=gaps)
    assert np.all(np.abs(hidden.chainage_m - 1700.0) > 15.0)  # not searched: not listed
    d = detect_defects(x, est, valid, np.full(x.size, 40.0), LIMITS, masked_level_mm=there, unassessed=gaps)
    near = np.flatnonzero(np.abs(d.chainage_m - 1700.0) < 15.0)
    assert near.size == 1, d.chainage_m  # the dip, not its overshoot lobes
    (i,) = near
    assert d.status[i] == "masked" and d.mask_reason[i] == "gap"
    full = detect_defects(
        x, np.where(valid, est, there), np.ones(x.size, bool), np.full(x.size, 40.0), LIMITS
    )
    j = int(np.argmin(np.abs(full.chainage_m - 1700.0)))
    assert d.chainage_m[i] == pytest.approx(full.chainage_m[j], abs=0.01)  # where an unmasked run finds it
    assert d.amplitude_mm[i] == pytest.approx(full.amplitude_mm[j], rel=0.02)
    assert d.peak_mm[i] < 0
    # the other three dips are measured, untouched
    assert [d.status[k] for k in range(len(d)) if k != i] == ["confirmed"] * 3
    t = d.to_arrow()
    assert t.schema == pa.schema(DEFECT_FIELDS)
    assert t.filter(pa.compute.equal(t.column("status"), "masked")).column("chainage_m").to_pylist() == [
        d.chainage_m[i]
    ]


def test_a_dip_cut_by_a_mask_is_unconfirmed_and_one_row_once_the_mask_is_searched() -> None:
    x, est, valid, there = masked_track(1702.0, 1740.0)  # the mask starts 2 m past the dip's centre
    gaps = stretches(x, valid, there)
    d = detect_defects(x, est, valid, np.full(x.size, 40.0), LIMITS, unassessed=gaps)
    (i,) = np.flatnonzero(np.abs(d.chainage_m - 1700.0) < 15.0)
    assert d.status[i] == "unconfirmed" and d.mask_reason[i] == "gap"
    assert d.chainage_end_m[i] == pytest.approx(1702.0, abs=STEP)  # ends where the mask begins
    both = detect_defects(
        x, est, valid, np.full(x.size, 40.0), LIMITS, masked_level_mm=there, unassessed=gaps
    )
    near = np.flatnonzero(np.abs(both.chainage_m - 1700.0) < 15.0)
    assert near.size == 1
    assert both.status[near[0]] in ("unconfirmed", "masked")
    assert both.amplitude_mm[near[0]] >= d.amplitude_mm[i] - 1e-9


def test_searching_masked_stretches_leaves_the_measured_rows_as_they_were() -> None:
    rng = np.random.default_rng(5)
    x = grid(0.0, 3000.0)
    level = bandpass(Band.D1, STEP).apply(np.cumsum(rng.normal(0, 0.4, x.size)))
    valid = np.ones(x.size, bool)
    for c in rng.uniform(50, 2950, 12):
        valid[np.abs(x - c) < rng.uniform(2, 30)] = False
    est, there = np.where(valid, level, np.nan), np.where(valid, np.nan, level)
    speed = np.full(x.size, 40.0)
    alone = detect_defects(x, est, valid, speed, LIMITS)
    both = detect_defects(x, est, valid, speed, LIMITS, masked_level_mm=there)
    assert len(both.only("masked")) > 0
    ok = both.only("confirmed")
    assert np.array_equal(alone.chainage_m[alone.only("confirmed")], both.chainage_m[ok])
    assert np.array_equal(alone.amplitude_mm[alone.only("confirmed")], both.amplitude_mm[ok])
    # every flagged row lies in or against a masked stretch
    gaps = stretches(x, valid)
    for k in both.only("unconfirmed", "masked"):
        assert gaps.reason_near(both.chainage_start_m[k], both.chainage_end_m[k]) is not None


def test_unassessed_stretches_have_their_chainage_length_and_reason() -> None:
    from estimator.unassessed import unassessed_stretches

    x = grid(12000.0, 1000.0)
    valid = np.ones(x.size, bool)
    speed = np.full(x.size, 40.0)
    valid[:60] = False  # the filters' start
    valid[(x >= 12300.0) & (x < 12330.5)] = False  # a dropout, its settling and reach
    stop = (x >= 12600.0) & (x < 12650.0)
    valid[stop] = False
    speed[(x >= 12620.0) & (x < 12625.0)] = 0.0  # a stop inside that stretch
    masked = np.where(valid, np.nan, 1.0)
    masked[stop] = np.nan  # nothing kept over the stop
    u = unassessed_stretches(x, valid, speed, min_speed_mps=12.5, masked_level_mm=masked)
    assert u.reason == ["run_edge", "gap", "low_speed"]
    assert u.chainage_start_m.tolist() == [12000.0, 12300.0, 12600.0]
    assert u.chainage_end_m.tolist() == [12015.0, 12330.5, 12650.0]
    assert u.length_m.sum() == pytest.approx(STEP * (~valid).sum())
    assert u.min_speed_kmh[2] == 0.0 and u.min_speed_kmh[1] == pytest.approx(144.0)
    assert u.searched_pct.tolist() == [100.0, 100.0, 0.0]
    t = u.to_arrow()
    from schemas.dataset import UNASSESSED_FIELDS

    assert t.schema == pa.schema(UNASSESSED_FIELDS) and t.num_rows == 3
    assert u.reason_near(12330.7, 12340.0) == "gap"  # touching, within one step
    assert u.reason_near(12400.0, 12410.0) is None
    with pytest.raises(ParameterError, match="equal length"):
        unassessed_stretches(x, valid[:-1], speed, min_speed_mps=12.5)
    with pytest.raises(ParameterError, match="masked level"):
        unassessed_stretches(x, valid, speed, min_speed_mps=12.5, masked_level_mm=masked[:-1])
    with pytest.raises(ParameterError, match="min_speed_mps"):
        unassessed_stretches(x, valid, speed, min_speed_mps=-1.0)


def test_a_fully_masked_section_has_no_grade_and_says_why() -> None:
    x = grid(12100.0, 1000.0)  # 12100-13100: the first and last sections half outside the run
    level = np.sin(2 * np.pi * x / 10)
    valid = np.ones(x.size, bool)
    valid[(x >= 12400.0) & (x < 12600.0)] = False  # the whole section 12400-12600
    valid[(x >= 12650.0) & (x < 12700.0)] = False  # a quarter of 12600-12800
    speed = np.full(x.size, 40.0)
    gaps = stretches(x, valid)
    s = compute_sections(x, level, valid, speed, LIMITS, unassessed=gaps)
    by = {float(a): k for k, a in enumerate(s.chainage_start_m)}
    k = by[12400.0]
    assert s.status[k] == "not_graded" and s.unassessed_reasons[k] == "gap"
    assert s.estimate.coverage_pct[k] == 0.0
    assert np.isnan(s.sd_mm[k]) and s.quality_class[k] is None
    k = by[12600.0]
    assert s.status[k] == "partly_assessed" and s.unassessed_reasons[k] == "gap"
    assert s.estimate.coverage_pct[k] == pytest.approx(75.0) and s.quality_class[k] is not None
    assert s.status[by[12200.0]] == "assessed" and s.unassessed_reasons[by[12200.0]] is None
    assert s.status[by[12000.0]] == "partly_assessed" and s.unassessed_reasons[by[12000.0]] == "outside_run"
    t = s.to_arrow()
    assert t.schema == pa.schema(SECTION_FIELDS)
    row = t.filter(pa.compute.equal(t.column("chainage_start_m"), 12400.0)).to_pylist()[0]
    assert row["status"] == "not_graded" and row["sd_mm"] is None and row["quality_class"] is None


def test_defects_refuse_a_masked_level_of_another_shape() -> None:
    x = grid(0.0, 100.0)
    with pytest.raises(ParameterError, match="masked level"):
        detect_defects(
            x, np.zeros(x.size), np.ones(x.size, bool), np.zeros(x.size), LIMITS, masked_level_mm=np.zeros(3)
        )
