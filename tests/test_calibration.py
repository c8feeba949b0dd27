"""`trackforce calibrate` end to end on a small simulated run, and the
accuracy smoke test (the full campaign is `python -m samples.accuracy`)."""

from __future__ import annotations

import json
import tomllib
from pathlib import Path

import numpy as np
import pytest
from conftest import ingested_run  # noqa: E402
from typer.testing import CliRunner

from estimator.calibration import TRANSFER_KMH
from samples.simulate import SimConfig
from trackforce.cli import app

runner = CliRunner()


@pytest.fixture(scope="module")
def run160(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return ingested_run(tmp_path_factory, SimConfig(speed_kmh=160.0, length_km=3.0, seed=21), "c")


@pytest.mark.parametrize("model", ["halfcoach3", "halfcoach5", "coach10"])
def test_calibrate_writes_params_estimate_accepts(run160: Path, tmp_path: Path, model: str) -> None:
    out = tmp_path / f"{model}.toml"
    res = runner.invoke(app, ["calibrate", str(run160), "--model", model, "--out", str(out)])
    assert res.exit_code == 0, res.output
    assert "68 % interval" in res.output and f"model {model}" in res.output
    # the transfer check: what the posterior does at the slowest and fastest target speeds
    lo, hi = TRANSFER_KMH
    assert f"at {lo:5.0f} km/h the parameters' uncertainty moves the estimate by" in res.output
    assert f"at {hi:5.0f} km/h" in res.output
    assert f"fitted for D1 at {lo:.0f}-{hi:.0f} km/h" in res.output
    # the multi-start: the defaults and the swapped suspensions, the best named
    assert "multi-start: 3 starts (" in res.output and "swap " in res.output, res.output
    doc = tomllib.loads(out.read_text())
    assert doc["calibration"]["competing_modes"] >= 0
    assert doc["model"] == model
    cal = doc["calibration"]
    assert cal["r_fit"] > cal["r_start"]
    assert isinstance(cal["at_bound"], list)
    for name in cal["at_bound"]:  # flagged where the user reads it, not only in a table
        line = next(x for x in out.read_text().splitlines() if x.startswith(f"{name} ="))
        assert "AT BOUND" in line and any(name in x and "AT BOUND" in x for x in res.output.splitlines())
    assert all(v > 0 for v in doc["params"].values())
    # the calibrated intervals, as data: each holds its value, the 95 % one holds the 68 % one
    assert cal["interval_factors"][1] > cal["interval_factors"][0] >= 1.0
    assert set(cal["interval_68"]) == set(cal["interval_95"]) and cal["interval_68"]
    for name, (lo, hi) in cal["interval_68"].items():
        lo95, hi95 = cal["interval_95"][name]
        assert lo95 <= lo <= doc["params"][name] <= hi <= hi95, name
    res = runner.invoke(app, ["estimate", str(run160), "--params", str(out)])
    assert res.exit_code == 0, res.output
    assert runner.invoke(app, ["report", str(run160), "--no-figures"]).exit_code == 0
    m = json.loads((run160 / "metrics.json").read_text())
    assert m["model"] == model and m["r"] == pytest.approx(cal["r_fit"], abs=0.02)
    # the accuracy smoke test: calibrated, on the calibration run
    assert m["r"] > (0.85 if model == "halfcoach3" else 0.93)
    table = runner.invoke(app, ["report", str(run160.parent.parent), "--no-figures"])
    assert table.exit_code == 0 and run160.name in table.output and model in table.output


def test_calibrate_with_profile_intervals_writes_them(run160: Path, tmp_path: Path) -> None:
    """`calibrate --intervals profile`: the table and VEHICLE.toml say so; each interval holds
    its value, the 95 % one the 68 % one (that the fit is the same with either intervals:
    tests/test_calibration_profile.py)."""
    out = tmp_path / "profile.toml"
    res = runner.invoke(
        app,
        ["calibrate", str(run160), "--model", "halfcoach3", "--intervals", "profile", "--out", str(out)],
    )
    assert res.exit_code == 0, res.output
    assert "profile-likelihood intervals" in res.output and "calibrated intervals" not in res.output
    doc = tomllib.loads(out.read_text())
    cal = doc["calibration"]
    assert cal["intervals"] == "profile"
    assert "(profile likelihood)" in out.read_text()
    for name, (lo, hi) in cal["interval_68"].items():
        lo95, hi95 = cal["interval_95"][name]
        assert lo95 <= lo < doc["params"][name] < hi <= hi95, name
    assert runner.invoke(app, ["calibrate", str(run160), "--intervals", "wide"]).exit_code == 2


def test_two_runs_calibrated_together(
    run160: Path, tmp_path_factory: pytest.TempPathFactory, tmp_path: Path
) -> None:
    """One parameter set fitted to runs at two speeds; both listed in the TOML; the
    pooled fit is at least as good on each run as the seed parameters."""
    run100 = ingested_run(tmp_path_factory, SimConfig(speed_kmh=100.0, length_km=2.0, seed=22), "s100")
    out = tmp_path / "joint.toml"
    res = runner.invoke(
        app, ["calibrate", str(run160), str(run100), "--model", "halfcoach5", "--out", str(out)]
    )
    assert res.exit_code == 0, res.output
    doc = tomllib.loads(out.read_text())
    assert doc["calibration"]["runs"] == [str(run160), str(run100)]
    assert doc["calibration"]["r_fit"] > doc["calibration"]["r_start"]
    for run in (run160, run100):
        assert runner.invoke(app, ["estimate", str(run), "--model", "halfcoach5"]).exit_code == 0
        assert runner.invoke(app, ["report", str(run), "--no-figures"]).exit_code == 0
        seed_r = json.loads((run / "metrics.json").read_text())["r"]
        assert runner.invoke(app, ["estimate", str(run), "--params", str(out)]).exit_code == 0
        assert runner.invoke(app, ["report", str(run), "--no-figures"]).exit_code == 0
        assert json.loads((run / "metrics.json").read_text())["r"] > seed_r + 0.05


def test_model_mismatch_between_file_and_option_refused(run160: Path, tmp_path: Path) -> None:
    p = tmp_path / "v.toml"
    p.write_text('model = "halfcoach5"\n[params]\nm_w = 1500.0\n')
    res = runner.invoke(app, ["estimate", str(run160), "--params", str(p), "--model", "halfcoach3"])
    assert res.exit_code == 2 and "halfcoach5" in res.output


def test_seed_mode_is_paper_like(run160: Path) -> None:
    """Table 2 parameters on a vehicle they were not fitted for: correlated, clearly imperfect."""
    assert runner.invoke(app, ["estimate", str(run160), "--model", "halfcoach3"]).exit_code == 0
    assert runner.invoke(app, ["report", str(run160), "--no-figures"]).exit_code == 0
    m = json.loads((run160 / "metrics.json").read_text())
    assert 0.5 < m["r"] < 0.85


@pytest.mark.parametrize("speed_mps", [20.0, 44.4, 80.0])
def test_calibration_grids_by_the_estimates_bin_means(speed_mps: float) -> None:
    """The calibration's fast gridding (BinMap, prepared once) equals the batch
    estimate's gridder on the same samples, empty bins (fast train) included."""
    import numpy as np

    from estimator.gridding import BinMap, Gridder

    rng = np.random.default_rng(0)
    n = 20000
    dist = np.cumsum(np.abs(rng.normal(speed_mps / 250.0, speed_mps / 750.0, n))) + 3.1
    values = [rng.standard_normal(n) for _ in range(2)]
    pos = [dist + 1.25, dist - 1.25]
    g = Gridder(2, 0.1, 0.25)
    rows = [np.vstack([v, np.zeros(n), np.zeros(n)]) for v in values]
    k0, vals, _ = g.push(pos, rows, np.zeros(n, bool))
    _, last, _ = g.flush()
    bins = BinMap.of(pos, 0.1, 0.25)
    assert bins.k0 == k0
    np.testing.assert_allclose(bins.means(values), np.concatenate([vals[0], last[0]]), rtol=0, atol=1e-12)


def test_unidentified_parameter_that_matters_elsewhere_is_warned_with_the_fix() -> None:
    """The warning names the parameter, the speeds where its uncertainty matters (not the
    calibration run's own) and the fix (a second run at another speed); an unidentified
    parameter that does not matter anywhere is not warned about."""
    from estimator.calibration import TRANSFER_MATTERS, CalibrationResult, FittedParameter, TransferCheck
    from estimator.models.coach10 import Coach10Params

    def fp(name: str, ratio: float) -> FittedParameter:
        return FittedParameter(name, "x", 1.0, 1.0, 0.1, 0.1, 10.0, False, ratio)

    big, small = 2 * TRANSFER_MATTERS, TRANSFER_MATTERS / 2
    res = CalibrationResult(
        "coach10", Coach10Params(), (fp("k_s", 0.9), fp("k_t", 0.95), fp("m_w", 0.1)),
        0.8, 0.98, 1.0, 0.2, 0.0, 1000, 100.0, 10, 1.0, True, "ok",
        transfer=(
            TransferCheck(90.0, 0.2, {"k_s": big, "k_t": small, "m_w": big}),
            TransferCheck(160.0, 0.2, {"k_s": big, "k_t": big, "m_w": big}),  # the run's own speed
            TransferCheck(220.0, 0.1, {"k_s": small, "k_t": small, "m_w": big}),
        ),
        run_speeds_kmh=(158.0,),
    )  # fmt: skip
    assert res.unidentified == ["k_s", "k_t"]
    assert res.matters_elsewhere() == {"k_s": [90.0]}
    (warning,) = [w for w in res.warnings() if "not identified" in w]
    assert warning.startswith("k_s not identified by the calibration run(s) at 158 km/h")
    assert "k_s at 90 km/h" in warning and "k_t" not in warning
    assert "second run at another speed" in warning and "trackforce calibrate RUN_160 RUN_100" in warning


def test_identified_parameter_that_alone_moves_the_estimate_elsewhere_is_warned() -> None:
    """An identified parameter whose uncertainty alone moves the estimate by more than
    ``TRANSFER_MATTERS`` at a speed other than the run's (world B dev2's c_p at 220 km/h) is
    warned about with the speed, the figure and a run at that speed as the fix; at the run's
    own speed, or below the threshold, it is not; the unidentified warning is not repeated."""
    from estimator.calibration import TRANSFER_MATTERS, CalibrationResult, FittedParameter, TransferCheck
    from estimator.models.coach10 import Coach10Params

    def fp(name: str, ratio: float) -> FittedParameter:
        return FittedParameter(name, "x", 1.0, 1.0, 0.1, 0.1, 10.0, False, ratio)

    big, small = 0.226, TRANSFER_MATTERS / 2
    res = CalibrationResult(
        "coach10", Coach10Params(), (fp("c_p", 0.3), fp("k_s", 0.2), fp("k_t", 0.9)),
        0.8, 0.98, 1.0, 0.2, 0.0, 1000, 100.0, 10, 1.0, True, "ok",
        transfer=(
            TransferCheck(50.0, 0.2, {"c_p": 1.5 * TRANSFER_MATTERS, "k_s": small, "k_t": small}),
            TransferCheck(159.0, 0.3, {"c_p": big, "k_s": big, "k_t": small}),  # the run's own speed
            TransferCheck(220.0, 0.3, {"c_p": big, "k_s": small, "k_t": small}),
        ),
        run_speeds_kmh=(159.0,),
    )  # fmt: skip
    assert res.matters_elsewhere(identified=True) == {"c_p": [50.0, 220.0]}
    assert res.matters_elsewhere() == {}
    (warning,) = [w for w in res.warnings() if "identified by" in w]
    assert warning.startswith("c_p identified by the calibration run(s) at 159 km/h")
    assert "c_p at 50 km/h by 15.0%, 220 km/h by 22.6%" in warning and "k_s" not in warning
    assert "trackforce calibrate RUN_159 RUN_220" in warning  # where it moves the estimate most
    assert "all together, as the posterior correlates them, 30.0% at 220 km/h" in warning
    assert res.to_dict()["identified_matters_at_kmh"] == {"c_p": [50.0, 220.0]}
    quiet = CalibrationResult(
        "coach10", Coach10Params(), (fp("c_p", 0.3),), 0.8, 0.98, 1.0, 0.2, 0.0, 1000, 100.0, 10, 1.0,
        True, "ok", transfer=(TransferCheck(220.0, 0.05, {"c_p": small}),), run_speeds_kmh=(159.0,),
    )  # fmt: skip
    assert not [w for w in quiet.warnings() if "identified by" in w]


def test_an_interval_holds_the_competing_modes_within_its_likelihood_ratio_level() -> None:
    """The 68 % interval holds a mode within 0.5 of cost, the 95 % one a mode within 1.92;
    a mode beyond a level widens only the wider interval; the box clips both."""
    from estimator.calibration import INTERVAL_FACTORS, MODE_LEVELS, FittedParameter

    def fp(modes: tuple[tuple[float, float, float], ...]) -> FittedParameter:
        return FittedParameter("k", "N/m", 1.0, 1.0, 0.1, 0.01, 100.0, False, 0.1, 0.1, modes)

    f68, f95 = INTERVAL_FACTORS[68], INTERVAL_FACTORS[95]
    alone = fp(())
    assert alone.interval(68) == pytest.approx((np.exp(-0.1 * f68), np.exp(0.1 * f68)))
    near, far = (5.0, 0.05, MODE_LEVELS[68] - 0.1), (0.2, 0.05, MODE_LEVELS[95] - 0.1)
    both = fp((near, far))
    lo68, hi68 = both.interval(68)
    assert lo68 == pytest.approx(np.exp(-0.1 * f68)) and hi68 == pytest.approx(5.0 * np.exp(0.05 * f68))
    lo95, hi95 = both.interval(95)
    assert lo95 == pytest.approx(max(0.2 * np.exp(-0.05 * f95), 0.01))
    assert hi95 == pytest.approx(min(5.0 * np.exp(0.05 * f95), 100.0))
    beyond = fp(((50.0, 0.05, MODE_LEVELS[95] + 0.1),))
    assert beyond.interval(95) == alone.interval(95)


def test_a_competing_mode_is_warned_with_what_tells_it_apart() -> None:
    """The warning names the mode's cost, the parameters that differ and the speed where the two
    estimates part most (a run there tells them apart); where they part nowhere but at the run's
    own speed, it says the run cannot tell them apart and the intervals hold both."""
    from estimator.calibration import TRANSFER_MATTERS, CalibrationResult, CompetingMode
    from estimator.models.coach10 import Coach10Params

    def result(gap_60: float) -> CalibrationResult:
        mode = CompetingMode(
            "swap k_p-k_s", 0.8, {}, {"k_p": (2.4e6, 4.0e5)}, {60.0: gap_60, 158.0: 0.3, 220.0: 0.01}
        )
        return CalibrationResult(
            "coach10", Coach10Params(), (), 0.8, 0.98, 1.0, 0.2, 0.0, 1000, 100.0, 10, 1.0, True, "ok",
            run_speeds_kmh=(158.0,), modes=(mode,),
        )  # fmt: skip

    (w,) = result(2 * TRANSFER_MATTERS).warnings()
    assert "cost +0.80 over the best: k_p 2.4e+06 vs 4e+05" in w
    assert "A run at 60 km/h would tell them apart" in w
    (w,) = result(TRANSFER_MATTERS / 2).warnings()
    assert "This run cannot tell them apart; the intervals hold both." in w
    assert result(0.0).to_dict()["modes"][0]["differs"] == {"k_p": [2.4e6, 4.0e5]}


def test_multi_start_starts_from_the_swapped_suspensions() -> None:
    """Both suspensions' stiffness and damping exchanged, then the stiffnesses alone; the
    other parameters kept; every start inside the box."""
    from estimator.calibration import _starts

    names = ("m1", "k1", "c1", "k2", "c2")
    x = np.array([0.1, -1.5, 0.2, 1.9, -0.4])
    lo, hi = np.full(5, -1.8), np.full(5, 2.0)
    starts = dict(_starts("halfcoach3", names, x, lo, hi, np.ones(5), 0))
    assert list(starts) == ["swap k1-k2, c1-c2", "swap k1-k2"]
    np.testing.assert_allclose(starts["swap k1-k2, c1-c2"], [0.1, 1.9, -0.4, -1.5, 0.2])
    np.testing.assert_allclose(starts["swap k1-k2"], [0.1, 1.9, 0.2, -1.5, -0.4])
    assert _starts("halfcoach3", ("m1", "m2"), x[:2], lo[:2], hi[:2], np.ones(2), 0) == []
    for _, s in _starts("coach10", ("k_p", "k_s"), np.array([3.0, -3.0]), lo[:2], hi[:2], np.ones(2), 2):
        assert np.all((s > lo[:2]) & (s < hi[:2]))


def test_multi_start_stops_a_start_that_comes_back_or_is_clearly_worse() -> None:
    """A start is stopped when it comes within the local sd of an end already found (it would
    end there), or when even ``ABANDON_DECREASE`` times its recent decrease would leave it more
    than ``REFINE_MARGIN`` above the best (it would not be refined); a start still falling fast,
    or one that gets below the best, runs on."""
    from types import SimpleNamespace

    from estimator.calibration import ABANDON_DECREASE, REFINE_MARGIN, _Watch

    def step(w: _Watch, x: list[float], cost: float) -> bool:
        try:
            w(SimpleNamespace(x=np.array(x), cost=cost))
        except StopIteration:
            return True
        return False

    sd = np.array([0.1, 0.1])
    back = _Watch([("defaults", np.array([0.0, 0.0]))], sd, None)
    assert not step(back, [0.5, 0.0], 100.0) and step(back, [0.05, -0.08], 99.0)
    assert back.stopped == "back to defaults"
    best = [500.0]
    far = np.array([9.0, 9.0])
    worse = _Watch([("defaults", far)], sd, best)
    gap = REFINE_MARGIN + 3.0
    # falling fast: runs on, although far above the best
    assert not any(step(worse, [1.0, 1.0], c) for c in (5000.0, 2000.0, 1000.0))
    # then the decreases become small (0.2, 0.1): it would end above best + REFINE_MARGIN
    c = best[0] + gap + ABANDON_DECREASE * 0.2 + 0.3
    assert not step(worse, [1.0, 1.0], c)  # the drop from 1000 is still in the last two
    assert not step(worse, [1.0, 1.0], c - 0.2)
    assert step(worse, [1.0, 1.0], c - 0.3) and worse.stopped.startswith("worse by")
    below = _Watch([], sd, best)  # a start heading below the best is never abandoned
    assert not any(step(below, [1.0, 1.0], c) for c in (600.0, 499.9, 499.8, 499.79))


def test_fitting_the_bogie_spacing_re_expands_the_rear_bogie_inputs() -> None:
    """With l_b among the fitted parameters, the calibration's forward model takes the rear
    bogie's inputs from the new spacing: it matches the batch estimate made with that
    spacing, not the one it was prepared with."""
    from dataclasses import replace

    import numpy as np

    from estimator.batch import estimate_profile
    from estimator.calibration import _Problem
    from estimator.models.coach10 import Coach10Params
    from estimator.profile import EstimateConfig, Geometry

    rng = np.random.default_rng(5)
    n, fs = 60_000, 1000.0
    t = (np.arange(n) * (1e9 / fs)).astype(np.int64)
    v = np.full(n, 40.0)
    d = np.cumsum(v) / fs
    f = 55e3 + 3e3 * rng.standard_normal((4, n)).cumsum(axis=1) / 20.0
    cfg = EstimateConfig(model="coach10", line_hz=None)
    p0, p1 = Coach10Params(), replace(Coach10Params(), l_b=11.0)
    grid = estimate_profile(t, f, d, v, p0, Geometry(), cfg)
    prob = _Problem(t, f, d, v, Geometry(), cfg, grid, np.zeros(grid.chainage_m.size), p0, None, None)
    batch1 = estimate_profile(t, f, d, v, p1, Geometry(), cfg).estimate_mm
    ok = grid.valid & np.isfinite(batch1)
    e0, e1 = prob.estimate(p0, full=True), prob.estimate(p1, full=True)
    assert np.corrcoef(e1[ok], batch1[ok])[0, 1] > 0.999
    assert np.corrcoef(e0[ok], batch1[ok])[0, 1] < 0.99  # the spacing matters: not the old inputs


def test_static_load_is_the_mean_of_the_four_forces_where_all_are_there() -> None:
    import numpy as np

    from estimator.calibration import static_load_n

    f = np.array([[50.0, 52.0, np.nan, 51.0], [50.0, 50.0, 50.0, 49.0], [60.0, 58.0, 59.0, 59.0], [55.0] * 4])
    assert static_load_n(f) == pytest.approx((215.0 + 215.0 + 214.0) / 3)
    assert np.isnan(static_load_n(np.full((4, 3), np.nan)))


def test_calibration_weighs_the_vehicle_and_the_weight_pins_the_masses(
    run160: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """``calibrate`` measures the static weight on the instrumented bogie from the forces (the
    simulated coach's, within its gauges' ~1 % gain errors) and the weight pulls the fitted
    masses towards it: fitted without it, they miss it by more (on world A the data alone make
    coach10 lighter than the coach: its masses are effective ones).  Single start: the subject is
    the weight prior, not which optimum the multi-start keeps."""
    import numpy as np

    import estimator.calibration as cal
    from samples.vehicle import G_MPS2, CoachParams
    from trackforce.stages.calibrate import calibrate_run

    p = CoachParams()
    true_kg = 4 * p.static_wheel_load_n / G_MPS2  # the four wheels of one bogie
    res = calibrate_run(run160, "coach10", multi_start=False)
    assert res.weight_kg is not None
    measured, model = res.weight_kg
    assert measured == pytest.approx(true_kg, rel=0.02)
    assert model == pytest.approx(cal.bogie_mass_kg("coach10", res.params))
    with_weight = abs(np.log(model / measured))
    monkeypatch.setattr(cal, "WEIGHT_SD", None)
    free = calibrate_run(run160, "coach10", multi_start=False)
    assert free.weight_kg is None
    free_kg = cal.bogie_mass_kg("coach10", free.params)
    assert free_kg is not None
    without = abs(np.log(free_kg / measured))
    print(f"|log(fitted masses / measured weight)|: with {with_weight:.3f}, without {without:.3f}")
    assert without > with_weight + 0.01


def test_a_160_kmh_run_is_fitted_down_to_the_carbody_bounce_and_an_80_kmh_user_is_in_range() -> None:
    """The slowest target speed maps D1's 25 m, on a 160 km/h calibration run, to wavelengths
    that carry 0.75 Hz: below the carbody modes on their secondary (world A 1.08 / 1.31 Hz) and
    the 0.8-1.3 Hz where the 100 km/h error sat with the range starting at 90 km/h (its fit
    reached 44 m, 1.0 Hz: docs/accuracy-log.md "Calibration that transfers"); a user's runs at 80
    km/h are inside the range the parameters are fitted for."""
    from estimator.calibration import fit_band_m, target_speeds_kmh

    lo_m, hi_m = fit_band_m((3.0, 25.0), 160.0, TRANSFER_KMH)
    assert 160.0 / 3.6 / hi_m <= 0.75
    assert lo_m <= 3.0 * 160.0 / 200.0  # and up to D1's short edge at 200 km/h
    targets = target_speeds_kmh(160.0, TRANSFER_KMH)
    assert targets[0] == TRANSFER_KMH[0] <= 80.0 and 160.0 in targets and targets[-1] >= 200.0


def test_a_run_below_the_transfer_speeds_is_fitted_in_its_own_d1_too() -> None:
    """A calibration run slower than the range's low end is fitted at its own speed as well as
    at the range's ends: one block of the residual is D1 itself (3-25 m) on that run (the run's
    speed was clamped to the range before, so its own D1 was not among the fitted bands)."""
    import numpy as np

    from estimator.batch import estimate_profile
    from estimator.calibration import _Problem
    from estimator.models.coach10 import Coach10Params
    from estimator.profile import EstimateConfig, Geometry

    rng = np.random.default_rng(7)
    v_mps = 0.85 * TRANSFER_KMH[0] / 3.6  # below the range (a user's lower low-speed mask, below)
    n, fs = 90_000, 1000.0
    t = (np.arange(n) * (1e9 / fs)).astype(np.int64)
    v = np.full(n, v_mps)
    d = np.cumsum(v) / fs
    f = 55e3 + 3e3 * rng.standard_normal((4, n)).cumsum(axis=1) / 20.0
    cfg = EstimateConfig(model="coach10", line_hz=None, min_speed_mps=0.5 * v_mps)
    p0 = Coach10Params()
    grid = estimate_profile(t, f, d, v, p0, Geometry(), cfg)
    level = np.cumsum(rng.standard_normal(grid.chainage_m.size)) * 0.05
    prob = _Problem(
        t, f, d, v, Geometry(), cfg, grid, np.zeros(grid.chainage_m.size), p0, level, TRANSFER_KMH
    )  # fmt: skip
    assert prob.target_kmh[0] == pytest.approx(v_mps * 3.6, rel=0.01)
    assert prob.target_kmh[1:] == TRANSFER_KMH
    own = prob.targets[0][0].wavelengths_m
    assert own == pytest.approx((3.0, 25.0), rel=0.01)
    assert prob.residual(p0).size == 3 * int(prob.ok.sum())


def test_the_accuracy_campaign_adds_a_run_speed_with_its_own_seed() -> None:
    """``samples.accuracy --add-speed 80``: one more constant-speed run, as long as v100, on a
    seed no other run of any world or seed set uses."""
    from samples.accuracy import SEED_BASE, plan

    runs = plan("a", "dev", True, (80.0,))
    extra = runs[-1]
    assert (extra.run_id, extra.speed_kmh, extra.length_km) == ("a-v80", 80.0, 5.0)
    assert extra.accel_mps2 == 0.0 and not extra.stop and extra.direction == "increasing"
    assert [r.run_id for r in runs[:-1]] == [r.run_id for r in plan("a", "dev", True)]
    seeds = [r.seed for w in ("a", "b", "c") for s in SEED_BASE for r in plan(w, s, False, (80.0, 60.0))]
    assert len(seeds) == len(set(seeds))
