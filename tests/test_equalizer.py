"""The equalizer (estimator/correction.py): a planted gain/phase distortion of a
simulated estimate chain is recovered, its held-out checks, the VEHICLE.toml
[equalizer] round trip and its bad inputs, estimate with and without it, batch
and streaming (its causal part, equal to the causal batch)."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
from conftest import ingested_run  # noqa: E402
from typer.testing import CliRunner

from estimator.bands import bandpass
from estimator.batch import estimate_prepared, estimate_profile
from estimator.calibration import TRANSFER_KMH, CalibrationRun, _problems, fit_equalizer_runs
from estimator.correction import (
    CAUSAL_KERNEL_S,
    DEFAULT_SETTINGS,
    CausalEqualizer,
    Equalizer,
    EqualizerFit,
    EqualizerSettings,
    basis_outputs,
    curvature,
    ridge_solve,
    roughness,
)
from estimator.metrics import compare
from estimator.models.coach10 import Coach10Params
from estimator.profile import EstimateConfig, Geometry
from estimator.streaming import StreamingEstimator
from samples.simulate import SimConfig
from schemas.errors import ConfigError, ParameterError
from schemas.tables import META_PROVENANCE, read_json_meta
from trackforce.cli import app
from trackforce.stages.calibrate import calibration_runs
from trackforce.vehicle import equalizer_toml, load_equalizer, load_vehicle

runner = CliRunner()
SETTINGS = EqualizerSettings(6, 0.7, 20.0, prior_sd=10.0)
#: the planted distortion: a gain and a phase per band (the bands of SETTINGS)
PLANTED = Equalizer(SETTINGS.edges_hz, (1.0, 1.3, 1.0, 0.8, 1.0, 1.5), (0.0, 30.0, 0.0, -20.0, 0.0, 10.0))


@pytest.fixture(scope="module")
def run160(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return ingested_run(tmp_path_factory, SimConfig(speed_kmh=160.0, length_km=3.0, seed=23), "eq")


@pytest.fixture(scope="module")
def planted(run160: Path) -> tuple[Coach10Params, CalibrationRun]:
    """The run with its reference replaced by the model's own estimate through PLANTED:
    what a model error that is exactly LTI in Hz looks like to the calibration."""
    start, (run,) = calibration_runs(run160)
    assert isinstance(start, Coach10Params)
    prob = _problems([run], start, TRANSFER_KMH)[0]
    y = prob._outputs(start, prob.inputs(start))
    level = prob._grid_level(start, PLANTED.apply(y, prob.fs), prob.dist, prob.d_grid)
    assert (
        np.all(np.diff(prob.d_grid) > 0) and prob.d_grid.size == run.grid_profile.chainage_m.size
    )  # the grid, in its own order
    ref = bandpass(run.config.band, run.config.step_m).apply(level, zero_phase=True)
    return start, replace(run, reference_level_mm=level, reference_mm=ref)


def test_planted_gain_and_phase_are_recovered_and_predict_held_out_folds(
    planted: tuple[Coach10Params, CalibrationRun],
) -> None:
    start, run = planted
    fit = fit_equalizer_runs([run], start, 0.0, SETTINGS)
    eq = fit.equalizer
    assert eq.edges_hz == PLANTED.edges_hz
    np.testing.assert_allclose(eq.gain, PLANTED.gain, atol=0.01)
    np.testing.assert_allclose(eq.phase_deg, PLANTED.phase_deg, atol=1.0)
    # the 3 km run is shorter than 1.5 fit windows: held out by folds, each predicted by the others
    assert fit.holdout == "folds" and fit.folds == 4
    assert fit.r_holdout_before < 0.985 and fit.r_holdout_after > 0.999
    assert fit.r_fit_after > 0.999


def test_two_runs_fit_one_equalizer(planted: tuple[Coach10Params, CalibrationRun]) -> None:
    start, run = planted
    fit = fit_equalizer_runs([run, run], start, 0.0, SETTINGS)
    np.testing.assert_allclose(fit.equalizer.gain, PLANTED.gain, atol=0.01)
    assert fit.holdout == "folds" and fit.r_holdout_after > 0.999


def test_held_out_points_are_the_calibrations_windows_when_it_used_windows(
    planted: tuple[Coach10Params, CalibrationRun],
) -> None:
    start, run = planted
    fit = fit_equalizer_runs([run], start, 0.0, SETTINGS, max_fit_m=1200.0)
    assert fit.holdout == "windows" and fit.folds == 0
    # fitted on the four 300 m windows only, it still predicts the rest of the run
    np.testing.assert_allclose(fit.equalizer.gain, PLANTED.gain, atol=0.02)
    assert fit.r_holdout_before < 0.985 and fit.r_holdout_after > 0.999


def test_the_ridge_shrinks_toward_one_where_the_reference_has_no_content(
    planted: tuple[Coach10Params, CalibrationRun],
) -> None:
    start, run = planted
    # a band far above anything the grid can hold at 160 km/h (0.25 m bins: 88 Hz) has no column
    far = EqualizerSettings(2, 150.0, 240.0, prior_sd=10.0)
    fit = fit_equalizer_runs([run], start, 0.0, far)
    np.testing.assert_allclose(fit.equalizer.gain, 1.0, atol=1e-6)
    # a tight prior pulls every band toward G = 1
    tight = fit_equalizer_runs([run], start, 0.0, replace(SETTINGS, prior_sd=1e-3))
    assert np.all(np.abs(np.array(tight.equalizer.gain) - 1.0) < 0.02)


def test_fitted_on_the_target_speeds_bands_the_planted_chain_is_recovered_too(
    planted: tuple[Coach10Params, CalibrationRun],
) -> None:
    start, run = planted
    fit = fit_equalizer_runs([run], start, 0.0, replace(SETTINGS, objective="speeds"))
    assert fit.settings.objective == "speeds"
    np.testing.assert_allclose(fit.equalizer.gain, PLANTED.gain, atol=0.02)
    np.testing.assert_allclose(fit.equalizer.phase_deg, PLANTED.phase_deg, atol=2.0)
    assert fit.r_holdout_after > 0.999


def test_roughness_sd_among_several_is_the_one_whose_folds_predict_best(
    planted: tuple[Coach10Params, CalibrationRun],
) -> None:
    start, run = planted
    cands = (1e-3, 0.1, float("inf"))
    fit = fit_equalizer_runs([run], start, 0.0, replace(SETTINGS, smooth_sd=cands))
    assert [c for c, _ in fit.smooth_cv] == list(cands)
    best = min(fit.smooth_cv, key=lambda x: x[1])[0]
    # the planted G is rough across the bands: a tight roughness prior predicts the folds worst
    assert fit.smooth_cv[0][1] > max(e for _, e in fit.smooth_cv[1:])
    assert fit.smooth_sd == (None if best == float("inf") else best)
    one = fit_equalizer_runs([run], start, 0.0, replace(SETTINGS, smooth_sd=(1e-3,)))
    assert one.smooth_sd == 1e-3 and one.smooth_cv == ()
    # the tight one flattens the planted bumps (second differences near 0), the chosen one does not
    flat = np.asarray(one.equalizer.gain)
    assert np.max(np.abs(np.diff(flat, 2))) < 0.5 * np.max(np.abs(np.diff(PLANTED.gain, 2)))
    np.testing.assert_allclose(fit.equalizer.gain, PLANTED.gain, atol=0.02)


def test_roughness_and_curvature_priors_leave_what_they_should_alone() -> None:
    e = tuple(float(x) for x in np.geomspace(0.5, 25.0, 17))
    f = np.sqrt(np.array(e[:-1]) * np.array(e[1:]))

    def coef(values: np.ndarray) -> np.ndarray:
        return np.ravel(np.column_stack([values, 0.5 * values]))

    # linear in Hz: no curvature; linear along the bands (log f): no roughness
    assert abs(coef(0.02 * f) @ curvature(e, 2.5, 1.0) @ coef(0.02 * f)) < 1e-10
    k = np.arange(f.size, dtype=np.float64)
    assert abs(coef(0.01 * k) @ roughness(f.size) @ coef(0.01 * k)) < 1e-12
    # a bump as wide in Hz as the scale, high up, costs little; a ripple of the same height
    # as narrow in Hz as the lowest bands costs orders of magnitude more
    bump = 0.4 * np.exp(-0.5 * ((f - 12.0) / 2.5) ** 2)
    ripple = 0.4 * np.where(np.arange(f.size) % 2 == 0, 1.0, -1.0) * (f < 2.0)
    cost = lambda v: float(coef(v) @ curvature(e, 2.5, 1.0) @ coef(v))  # noqa: E731
    assert cost(bump) < 1.0 < 100 * cost(bump) < cost(ripple)
    # the same precision, twice the scale: a curve bending on a given scale costs 2^3 as much
    assert cost(bump) * 8 == pytest.approx(float(coef(bump) @ curvature(e, 5.0, 1.0) @ coef(bump)))


def test_curvature_prior_reads_a_wide_high_bump_and_flattens_a_narrow_low_ripple(
    run160: Path,
) -> None:
    start, (run,) = calibration_runs(run160)
    assert isinstance(start, Coach10Params)
    st = EqualizerSettings(16, 0.5, 25.0, prior_sd=1.0)
    f = np.sqrt(np.array(st.edges_hz[:-1]) * np.array(st.edges_hz[1:]))
    # a ripple of +/-0.15 below 2 Hz (bands 0.2-0.4 Hz apart) and a bump of +0.4 at 10-15 Hz
    gain = 1.0 + 0.4 * np.exp(-0.5 * ((f - 12.5) / 2.0) ** 2)
    gain += 0.15 * np.where(np.arange(f.size) % 2 == 0, 1.0, -1.0) * (f < 2.0)
    planted = Equalizer(st.edges_hz, tuple(gain), (0.0,) * f.size)
    prob = _problems([run], start, TRANSFER_KMH)[0]
    y = prob._outputs(start, prob.inputs(start))
    level = prob._grid_level(start, planted.apply(y, prob.fs), prob.dist, prob.d_grid)
    ref = bandpass(run.config.band, run.config.step_m).apply(level, zero_phase=True)
    run = replace(run, reference_level_mm=level, reference_mm=ref)
    free = fit_equalizer_runs([run], start, 0.0, st).equalizer
    curved = fit_equalizer_runs([run], start, 0.0, replace(st, smooth_m=18.0)).equalizer
    low, high = f < 2.0, (f > 10.0) & (f < 15.0)
    ripple = lambda g: float(np.max(np.abs(np.diff(np.asarray(g)[low], 1))))  # noqa: E731
    # without the prior both are read; with it the bump stays (within 0.1) and the ripple,
    # which a vehicle's geometry would make at one speed and move at another, is cut to a third
    np.testing.assert_allclose(free.gain, gain, atol=0.03)
    np.testing.assert_allclose(np.asarray(curved.gain)[high], gain[high], atol=0.1)
    assert ripple(curved.gain) < 0.35 * ripple(gain) < ripple(free.gain)


def test_split_bands_are_no_wider_than_speed_over_the_models_bogie_spacing(
    planted: tuple[Coach10Params, CalibrationRun],
) -> None:
    start, run = planted
    fit = fit_equalizer_runs([run], start, 0.0, replace(DEFAULT_SETTINGS, split="geometry"))
    e = np.asarray(fit.equalizer.edges_hz)
    width = _problems([run], start, TRANSFER_KMH)[0].speed_kmh / 3.6 / (2 * start.l_b)
    # each default band kept whole where it is narrower than v / (2 l_b) (coach10's bogie
    # spacing), else cut in as few equal parts as keep each within it
    for a, b in zip(DEFAULT_SETTINGS.edges_hz[:-1], DEFAULT_SETTINGS.edges_hz[1:], strict=True):
        inner = e[(e >= a - 1e-9) & (e <= b + 1e-9)]
        assert inner[0] == pytest.approx(a) and inner[-1] == pytest.approx(b)
        assert inner.size - 1 == max(int(np.ceil((b - a) / width)), 1)
        np.testing.assert_allclose(np.diff(inner), (b - a) / (inner.size - 1))
    assert np.all(np.diff(e)[e[1:] > 4.0] <= width + 1e-9) and fit.settings.split == "geometry"
    # a fixed length equal to the model's own gives the same fit
    same = fit_equalizer_runs([run], start, 0.0, replace(DEFAULT_SETTINGS, split=2 * start.l_b))
    assert same.equalizer == fit.equalizer


def test_bad_equalizer_settings_are_refused() -> None:
    for kw, match in (
        ({"smooth_m": 0.0}, "smooth_m"),
        ({"smooth_m": float("nan")}, "smooth_m"),
        ({"objective": "d1"}, "objective"),
        ({"smooth_sd": (0.1, -1.0)}, "smooth_sd"),
        ({"smooth_sd": (float("nan"),)}, "smooth_sd"),
        ({"split": -1.0}, "split"),
        ({"split": "bogies"}, "split"),
    ):
        with pytest.raises(ParameterError, match=match):
            EqualizerSettings(6, 0.5, 25.0, 1.0, **kw)  # type: ignore[arg-type]


def test_batch_estimate_with_the_fitted_equalizer_is_the_planted_chain(
    run160: Path, planted: tuple[Coach10Params, CalibrationRun]
) -> None:
    start, run = planted
    fit = fit_equalizer_runs([run], start, 0.0, SETTINGS)
    assert run.prepared is not None
    geometry = Geometry()
    without = estimate_prepared(run.prepared, start, geometry, run.config)
    with_eq = estimate_prepared(run.prepared, start, geometry, replace(run.config, equalizer=fit.equalizer))
    assert any("equalizer applied" in n for n in with_eq.notes)
    ok = with_eq.valid & without.valid

    def r(est: np.ndarray) -> float:
        return compare(np.where(ok, run.reference_mm, np.nan), est, 0.25, max_lag_m=10.0).r

    assert r(without.estimate_mm) < 0.985 and r(with_eq.estimate_mm) > 0.999


def test_equalizer_response_and_bases_agree() -> None:
    fs = 250.0
    t = np.arange(40_000) / fs
    rng = np.random.default_rng(3)
    y = np.cumsum(rng.normal(size=(2, t.size)), axis=1) * 1e-4
    direct = PLANTED.apply(y, fs)
    via_bases = y + sum(
        c * b for c, b in zip(PLANTED.coefficients, basis_outputs(PLANTED.edges_hz, fs, y), strict=True)
    )
    np.testing.assert_allclose(direct, via_bases, atol=1e-12 * np.abs(y).max())
    # the impulse response does not depend on the record's length (odd FFT lengths included)
    ref = PLANTED.apply(np.eye(1, 20001, 10000)[0], fs)[10000:10600]
    for n in (2500, 2501, 3333, 12345):
        np.testing.assert_allclose(
            PLANTED.apply(np.eye(1, n, n // 2)[0], fs)[n // 2 : n // 2 + 600], ref, atol=2e-5
        )
    # G = 1 below the lowest edge and above the highest: a 0.3 Hz and a 40 Hz sine pass unchanged
    for f in (0.3, 40.0):
        s = np.sin(2 * np.pi * f * t)
        np.testing.assert_allclose(PLANTED.apply(s, fs)[2000:-2000], s[2000:-2000], atol=1e-4)
    # at a band's centre a sine gets the band's gain and phase
    fc = float(PLANTED.centres_hz[1])
    s = np.sin(2 * np.pi * fc * t)
    want = 1.3 * np.sin(2 * np.pi * fc * t + np.radians(30.0))
    np.testing.assert_allclose(PLANTED.apply(s, fs)[4000:-4000], want[4000:-4000], atol=2e-3)


def test_ridge_solve_recovers_coefficients_and_shrinks_with_the_prior() -> None:
    rng = np.random.default_rng(1)
    x = rng.normal(size=(4000, 3))
    y = x @ np.array([0.3, -0.1, 0.0]) + 0.05 * rng.normal(size=4000)
    wide = ridge_solve(x, y, 10.0)
    np.testing.assert_allclose(wide.coefficients, [0.3, -0.1, 0.0], atol=0.01)
    narrow = ridge_solve(x, y, 0.01, n_effective=40)
    assert np.all(np.abs(narrow.coefficients) < np.abs(wide.coefficients) + 1e-9)
    assert abs(narrow.coefficients[0]) < 0.2 and narrow.sd[0] > wide.sd[0]


def _fit(eq: Equalizer) -> EqualizerFit:
    return EqualizerFit(eq, SETTINGS, (0.01,) * (2 * eq.n_bands), 0.9, 0.95, 0.89, 0.94, "folds", 4, 300.0)


def test_equalizer_toml_round_trips(tmp_path: Path) -> None:
    odd = Equalizer(
        SETTINGS.edges_hz, (1.0 / 3.0, 1.2345678901234567, 1.0, 0.8, 1.0, 1.5), (-179.9, 1e-9, 0, 0, 0, 33.3)
    )
    path = tmp_path / "VEHICLE.toml"
    path.write_text(
        'model = "coach10"\n\n[params]\nm_w = 1200.0\n\n' + "\n".join(equalizer_toml(_fit(odd))) + "\n"
    )
    back = load_equalizer(path)
    assert back is not None
    assert back == odd  # exactly: every float is written as its repr
    f = np.geomspace(0.1, 50.0, 200)
    np.testing.assert_array_equal(back.response(f), odd.response(f))
    name, params = load_vehicle(path)  # the vehicle itself still reads
    assert name == "coach10" and params.to_dict()["m_w"] == 1200.0
    assert load_equalizer(None) is None
    plain = tmp_path / "plain.toml"
    plain.write_text('model = "coach10"\n[params]\nm_w = 1200.0\n')
    assert load_equalizer(plain) is None


@pytest.mark.parametrize(
    ("table", "exc", "words"),
    [
        ("version = 2\nedges_hz = [1.0, 2.0]\ngain = [1.0]\nphase_deg = [0.0]", ConfigError, "version 2"),
        ("version = 1\nedges_hz = [1.0, 2.0]\ngain = [1.0]", ConfigError, "lacks phase_deg"),
        (
            "version = 1\nedges_hz = [1.0, 2.0, 4.0]\ngain = [1.0]\nphase_deg = [0.0]",
            ParameterError,
            "2 band(s)",
        ),
        ("version = 1\nedges_hz = [2.0, 1.0]\ngain = [1.0]\nphase_deg = [0.0]", ParameterError, "increasing"),
        ("version = 1\nedges_hz = [1.0, 2.0]\ngain = [-1.0]\nphase_deg = [0.0]", ParameterError, ">= 0"),
        (
            'version = 1\nedges_hz = [1.0, 2.0]\ngain = ["x"]\nphase_deg = [0.0]',
            ConfigError,
            "lists of numbers",
        ),
    ],
)
def test_bad_equalizer_tables_are_refused_naming_the_file(
    tmp_path: Path, table: str, exc: type[Exception], words: str
) -> None:
    path = tmp_path / "VEHICLE.toml"
    path.write_text('model = "coach10"\n[params]\nm_w = 1200.0\n[equalizer]\n' + table + "\n")
    with pytest.raises(exc, match=words.replace("(", r"\(").replace(")", r"\)")) as info:
        load_equalizer(path)
    assert str(path) in str(info.value)


@pytest.mark.parametrize("chunking", [37, 1000, 7777])
def test_streaming_with_the_equalizer_equals_the_causal_batch(chunking: int) -> None:
    """The streaming estimator applies the equalizer's causal part chunk by chunk (its
    input history carried) as ``estimate_profile(causal=True)`` does on the whole record."""
    fs = 1000.0
    n = 60_000
    t = np.arange(n, dtype=np.int64) * 1_000_000
    rng = np.random.default_rng(11)
    f = 55e3 + 3e3 * rng.standard_normal((4, n)).cumsum(axis=1) / 30.0
    d = 40.0 * t / 1e9
    config = EstimateConfig(equalizer=PLANTED, line_hz=None)
    params, geo = Coach10Params(), Geometry()
    causal = estimate_profile(t, f, d, None, params, geo, config, causal=True)
    plain = estimate_profile(t, f, d, None, params, geo, replace(config, equalizer=None), causal=True)
    st = StreamingEstimator(params, geo, config, fs)
    chunks = [
        st.push(t[i : i + chunking], f[:, i : i + chunking], d[i : i + chunking], None)
        for i in range(0, n, chunking)
    ]
    chunks.append(st.finish())
    s = st.assemble(chunks)
    ok = causal.valid
    assert ok.mean() > 0.7 and np.array_equal(s.valid, causal.valid)
    scale = np.nanmax(np.abs(causal.estimate_mm))
    assert np.max(np.abs(s.estimate_mm[ok] - causal.estimate_mm[ok])) <= 1e-9 * scale
    assert np.max(np.abs(causal.estimate_mm[ok] - plain.estimate_mm[ok])) > 0.05 * scale  # it is applied
    assert any("equalizer applied causally" in x for x in s.notes + causal.notes)


def test_causal_kernel_is_the_zero_phase_response_from_time_zero() -> None:
    fs = 250.0
    h = PLANTED.causal_kernel(fs)
    assert h.size == int(CAUSAL_KERNEL_S * fs) + 1
    x = np.zeros(4001)
    x[2000] = 1.0
    np.testing.assert_allclose(PLANTED.apply(x, fs)[2000 : 2000 + h.size], h, atol=1e-5)
    y = np.random.default_rng(2).normal(size=(2, 3000))
    eqf = CausalEqualizer(PLANTED, fs, 2)
    parts = [eqf.push(y[:, a:b]) for a, b in ((0, 1), (1, 700), (700, 700), (700, 3000))]
    whole = CausalEqualizer(PLANTED, fs, 2).push(y)
    np.testing.assert_allclose(np.hstack(parts), whole, atol=1e-12)
    np.testing.assert_allclose(whole[0], np.convolve(y[0], h)[:3000], atol=1e-12)
    assert EstimateConfig().equalizer is None  # seed mode: the model alone
    assert EstimateConfig(equalizer=PLANTED).to_dict()["equalizer"]["gain"] == list(PLANTED.gain)


def _estimate_step(run_dir: Path) -> dict:
    prov = read_json_meta(pq.read_schema(run_dir / "profile.parquet"), META_PROVENANCE)
    return next(s for s in reversed(prov) if s["step"] == "estimate")["parameters"]


def test_calibrate_with_equalizer_then_estimate_with_and_without_it(run160: Path, tmp_path: Path) -> None:
    out = tmp_path / "VEHICLE.toml"
    res = runner.invoke(
        app, ["calibrate", str(run160), "--model", "halfcoach3", "--equalizer", "--out", str(out)]
    )
    assert res.exit_code == 0, res.output
    assert f"equalizer ({DEFAULT_SETTINGS.label()})" in res.output and "held out (folds)" in res.output
    eq = load_equalizer(out)
    assert (
        eq is not None and eq.edges_hz == DEFAULT_SETTINGS.edges_hz
    )  # halfcoach3: no bogie spacing, no split
    step = {}
    est = {}
    for flags in ([], ["--no-equalizer"], ["--streaming", "--lookahead", "0"]):
        r = runner.invoke(app, ["estimate", str(run160), "--params", str(out), *flags])
        assert r.exit_code == 0, r.output
        key = flags[0] if flags else "on"
        step[key] = _estimate_step(run160)
        est[key] = (
            pq.read_table(run160 / "profile.parquet").column("estimate_mm").to_numpy(zero_copy_only=False)
        )
    assert step["on"]["equalizer"]["gain"] == list(eq.gain)
    assert any("equalizer applied" in n for n in step["on"]["notes"])
    assert step["--no-equalizer"]["equalizer"] is None
    assert any("turned off" in n for n in step["--no-equalizer"]["notes"])
    assert step["--streaming"]["equalizer"]["gain"] == list(eq.gain)  # its causal part
    assert any("equalizer applied causally" in n for n in step["--streaming"]["notes"])
    assert est["on"].shape == est["--no-equalizer"].shape
    ok = np.isfinite(est["on"]) & np.isfinite(est["--no-equalizer"])
    assert np.abs(est["on"][ok] - est["--no-equalizer"][ok]).max() > 1e-3  # it changed the estimate
    assert json.loads(json.dumps(step["on"]["equalizer"]))["version"] == 1
