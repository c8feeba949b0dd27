"""Where the batch estimate restarts: clusters of short dropouts (filled
jointly), long dropouts and the run's start (the model's own settling masked,
the masked level filled before the band-pass)."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.signal

from estimator.bands import Band
from estimator.batch import estimate_profile, leak_bins
from estimator.gaps import fill_gaps, gap_clusters, nan_runs
from estimator.inputs import model_settle_s
from estimator.models import get_model
from estimator.models.coach10 import Coach10Params, coach10_chain
from estimator.models.halfcoach5 import HalfCoach5Params, halfcoach5_chain
from estimator.profile import EstimateConfig, Geometry
from samples.simulate import SimConfig, synthesise_run

# --- a cluster of short dropouts: one least-squares AR problem ---


def _force_like(n: int, fs: float, seed: int) -> np.ndarray:
    """A force-like signal: a static load and three resonances (band-passed noise)."""
    rng = np.random.default_rng(seed)
    x = np.full(n, 200e3)
    for lo, hi in ((1.0, 3.0), (7.0, 9.0), (15.0, 18.0)):
        sos = scipy.signal.butter(2, [lo, hi], btype="bandpass", fs=fs, output="sos")
        x += 1e4 * scipy.signal.sosfilt(sos, rng.standard_normal(n)) / np.sqrt(hi - lo)
    return x


def test_gap_clusters_group_runs_without_context_between_them() -> None:
    runs = np.array([[100, 130], [136, 170], [400, 420], [700, 900], [905, 915]])
    # 6 samples between the first two (< 2 x 50): one cluster; the 200-sample run is too long
    assert gap_clusters(runs, max_gap=50, min_context=100) == [(0, 1), (2, 2), (4, 4)]


def test_a_cluster_of_dropouts_filled_jointly_recovers_the_signal_better_than_one_by_one() -> None:
    fs, order, context = 1000.0, 50, 500
    joint_err: list[float] = []
    single_err: list[float] = []
    scale: list[float] = []
    for seed in range(12):
        x = _force_like(6000, fs, seed)
        holes = np.zeros(x.size, bool)
        holes[3000:3035] = True  # 35 ms, 6 ms of data, 31 ms: world B's pattern
        holes[3041:3072] = True
        y = np.where(holes, np.nan, x)
        for joint, out in ((True, joint_err), (False, single_err)):
            filled, long_mask = fill_gaps(y, 50, order, context, joint=joint)
            assert not long_mask.any()  # every run is short: nothing masked
            assert np.array_equal(filled[~holes], x[~holes])
            out.append(np.sqrt(np.mean((filled[holes] - x[holes]) ** 2)))
        scale.append(np.std(x[2500:3500]))
    rel_joint = np.median(np.array(joint_err) / scale)
    rel_single = np.median(np.array(single_err) / scale)
    # one by one each run has 6 samples of context on one side: a straight line
    assert rel_joint < 0.3 * rel_single, (rel_joint, rel_single)
    assert rel_joint < 0.15


def test_a_joint_fill_of_one_run_is_the_single_run_fill() -> None:
    x = _force_like(4000, 1000.0, 3)
    y = x.copy()
    y[2000:2030] = np.nan
    a, _ = fill_gaps(y, 50, 50, 500, joint=True)
    b, _ = fill_gaps(y, 50, 50, 500, joint=False)
    np.testing.assert_allclose(a, b, rtol=0, atol=1e-6 * np.std(x))


# --- the model's settling time, from its poles ---


@pytest.mark.parametrize("share", [0.01, EstimateConfig().settle_share])
@pytest.mark.parametrize(
    "model, params, chain",
    [("coach10", Coach10Params(), coach10_chain), ("halfcoach5", HalfCoach5Params(), halfcoach5_chain)],
)
def test_model_settle_time_is_its_slowest_suspension_mode_down_to_the_share(
    model, params, chain, share
) -> None:
    # oracle: the literal (drifting) state space's eigenvalues, rigid zeros left out
    a, *_ = chain(params).literal_state_space()
    lam = np.linalg.eigvals(a)
    sigma = -lam.real[np.abs(lam) > 2 * np.pi * 0.5]  # rigid zeros and drifts below the band left out
    expected = np.log(1.0 / share) / sigma.min()
    got = model_settle_s(get_model(model), params, 250.0, 0.1, 0.5, share)
    assert got == pytest.approx(expected, rel=1e-6)


def test_the_default_settling_is_half_the_time_to_one_percent() -> None:
    """docs/accuracy-log.md ("Restarts"): the bins between the model's 10 % and 1 %
    settling carry no more error than the rest of the run, so the batch masks
    to 10 %: ln(10) / ln(100) of the time."""
    spec, p = get_model("coach10"), Coach10Params()
    short = model_settle_s(spec, p, 250.0, 0.1, 0.5, EstimateConfig().settle_share)
    assert short == pytest.approx(0.5 * model_settle_s(spec, p, 250.0, 0.1, 0.5, 0.01), rel=1e-9)


@pytest.mark.parametrize("share", [0.0, 1.0, -0.1, float("nan")])
def test_a_settle_share_outside_zero_to_one_is_refused(share: float) -> None:
    from schemas.errors import ParameterError

    with pytest.raises(ParameterError, match="settle_share .* must be in \\(0, 1\\)"):
        EstimateConfig(settle_share=share)


def test_a_mode_below_the_band_does_not_set_the_settling() -> None:
    """A calibration can leave a slow real pole (world B's unbounded halfcoach3:
    0.05 / s); its drift is below D1 at any valid speed and must not mask the run."""
    from estimator.inputs import band_low_hz
    from estimator.models.halfcoach3 import HalfCoach3Params

    spec, config = get_model("halfcoach3"), EstimateConfig(model="halfcoach3")
    # world B's unbounded fit (quick report seeds): a soft, overdamped primary, k1 / c1 = 0.05 / s
    slow = HalfCoach3Params(m1=2530.0, m2=2500.0, m3=22100.0, k1=15.1e3, c1=288e3, k2=1.02e6, c2=26.2e3)
    poles = spec.design(slow, 250.0, 0.1).poles_per_s()
    assert (np.abs(poles.imag) < 1e-9).any() and (-poles.real < 0.2).any()  # the slow real pole exists
    assert band_low_hz(config) == pytest.approx(50.0 / 3.6 / 25.0)  # D1's 25 m at the 50 km/h mask
    assert model_settle_s(spec, slow, 250.0, 0.1, band_low_hz(config)) < 2.0


# --- a simulated run: the start and a long dropout ---


@pytest.fixture(scope="module")
def run_a() -> dict:
    """2 km at 160 km/h (world A, its DAQ errors off): forces, distance, speed."""
    sim = synthesise_run(SimConfig(speed_kmh=160.0, length_km=2.0, seed=21, noise=False))
    names = ("Q_fR", "Q_fL", "Q_rR", "Q_rL")
    f = np.vstack([1e3 * sim.forces_kn[k] for k in names])
    t = np.round(sim.t_s * 1e9).astype(np.int64)
    return {"t": t, "f": f, "d": sim.x_tg_m.copy(), "v": sim.v_kmh / 3.6}


def _estimate(run: dict, f: np.ndarray, start: int = 0, config: EstimateConfig | None = None):
    return estimate_profile(
        run["t"][start:],
        f[:, start:],
        run["d"][start:],
        run["v"][start:],
        Coach10Params(),
        Geometry(),
        config or EstimateConfig(),
    )


def _on_common_bins(a, b) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    common, ia, ib = np.intersect1d(np.round(a.chainage_m, 3), np.round(b.chainage_m, 3), return_indices=True)
    return a.estimate_mm[ia], b.estimate_mm[ib], (b.time_ns[ib] - b.time_ns[0]) / 1e9


def test_the_start_transient_is_masked(run_a: dict) -> None:
    """Started 12 s into the run, the estimate agrees with the whole run's
    wherever it is valid: what the model's start from rest gets wrong is
    masked (its settling time) or absent (the inputs taken from their mean)."""
    whole = _estimate(run_a, run_a["f"])
    fs = 1e9 / np.median(np.diff(run_a["t"]))
    for t0 in (12.0, 21.0):  # two decimation phases
        late = _estimate(run_a, run_a["f"], int(t0 * fs))
        a, b, t_rel = _on_common_bins(whole, late)
        both = np.isfinite(a) & np.isfinite(b)
        assert both[(t_rel > 3.0) & np.isfinite(a)].all()  # valid again within seconds
        sig = np.sqrt(np.nanmean(whole.estimate_mm**2))
        for lo, hi in ((0.0, 3.0), (3.0, 8.0)):
            s = both & (t_rel >= lo) & (t_rel < hi)
            err = np.sqrt(np.mean((a[s] - b[s]) ** 2))
            assert err < 0.05 * sig, (t0, lo, hi, err / sig)


def test_beside_a_long_dropout_the_estimate_is_the_one_without_it(run_a: dict) -> None:
    """An 80 ms dropout (too long to bridge): masked with the model's settling
    after it and the band-pass's reach on both sides; the valid bins around
    it keep the estimate made without the dropout."""
    fs = 1e9 / np.median(np.diff(run_a["t"]))
    whole = _estimate(run_a, run_a["f"])
    f = run_a["f"].copy()
    starts = [int(s * fs) for s in (12.0, 22.0, 32.0)]
    for s in starts:
        f[:, s : s + 80] = np.nan
    holed = _estimate(run_a, f)
    a, b, _ = _on_common_bins(whole, holed)
    both = np.isfinite(a) & np.isfinite(b)
    sig = np.sqrt(np.nanmean(whole.estimate_mm**2))
    err = np.abs(a - b)[both]
    assert np.sqrt(np.mean(err**2)) < 0.02 * sig
    assert err.max() < 0.3 * sig
    # the masked stretches: each at least the dropout, the model's settling after it and
    # the band-pass's reach on both sides long, at most that and its look-back (the rear bogie)
    settle_s = model_settle_s(
        get_model("coach10"), Coach10Params(), 250.0, 0.1, 0.5, EstimateConfig().settle_share
    )
    v = float(np.median(run_a["v"]))
    reach_m = leak_bins(Band.D1, 0.25) * 0.25
    extra = ~np.isfinite(b) & np.isfinite(a)
    assert len(nan_runs(extra)) == len(starts)
    for lo, hi in nan_runs(extra):
        assert (hi - lo) * 0.25 >= v * (0.08 + settle_s) + 2 * reach_m - 2.0
        assert (hi - lo) * 0.25 <= v * (0.08 + settle_s + 0.1) + 2 * Coach10Params().l_b + 2 * reach_m + 2.0


def test_the_settling_the_default_no_longer_masks_agrees_with_the_estimate_without_the_dropout(
    run_a: dict,
) -> None:
    """The bins between the model's 10 % settling (the default) and its 1 %
    settling after an 80 ms dropout: valid now, and there the estimate is
    the one made without the dropout to within a tenth of the signal."""
    fs = 1e9 / np.median(np.diff(run_a["t"]))
    whole = _estimate(run_a, run_a["f"])
    f = run_a["f"].copy()
    for s in (12.0, 22.0, 32.0):
        f[:, int(s * fs) : int(s * fs) + 80] = np.nan
    strict = _estimate(run_a, f, config=EstimateConfig(settle_share=0.01))
    default = _estimate(run_a, f)
    a, b, _ = _on_common_bins(whole, default)
    _, c, _ = _on_common_bins(whole, strict)
    freed = np.isfinite(b) & ~np.isfinite(c) & np.isfinite(a)
    v = float(np.median(run_a["v"]))
    settle_s = model_settle_s(get_model("coach10"), Coach10Params(), 250.0, 0.1, 0.5, 0.01)
    # about half the settling of each dropout, front and rear bogie: freed, not a few stray bins
    assert freed.sum() * 0.25 > 3 * 0.5 * v * 0.5 * settle_s
    sig = np.sqrt(np.nanmean(whole.estimate_mm**2))
    assert np.sqrt(np.mean((a[freed] - b[freed]) ** 2)) < 0.1 * sig
