"""Tests of the reference simulator in samples/ (fast: the whole file runs in
well under a minute)."""

from __future__ import annotations

import json
import tomllib
from dataclasses import replace
from pathlib import Path
from typing import Literal

import numpy as np
import pytest
import scipy.signal
from conftest import as_format
from hypothesis import given, settings
from hypothesis import strategies as st

from samples import profile
from samples.simulate import (
    FORMATS,
    SimConfig,
    rail_profile,
    simulate_run,
    synthesise_run,
)
from samples.vehicle import (
    G_MPS2,
    CoachParams,
    ModalFOH,
    roll_model,
    static_contact_forces,
    vertical_model,
)

FAST = SimConfig(length_km=0.3, seed=3)


# --- track -----------------------------------------------------------------


@pytest.mark.parametrize("spectrum", ["german-low", "german-high", "fra4", "fra6"])
def test_profile_psd_within_25_percent_of_target(spectrum: str) -> None:
    """Welch PSD of a long synthesised mean profile vs the target, averaged in
    1/3-octave wavelength bands between 3 and 70 m."""
    cfg = SimConfig(spectrum=spectrum, n_defects=0, length_km=60.0, seed=11)
    rail = rail_profile(cfg, 0.0, 60_000.0)
    dx = rail.x_m[1] - rail.x_m[0]
    for series, target in (
        (rail.mean_m, profile.vertical_psd),
        (rail.left_m - rail.right_m, profile.cross_level_psd),
    ):
        f, p_f = scipy.signal.welch(series, fs=1 / dx, nperseg=int(1024 / dx))
        omega = 2 * np.pi * f[1:]
        p_omega = p_f[1:] / (2 * np.pi)  # per cycle/m -> per rad/m, one-sided
        edges = 2 * np.pi / np.geomspace(70.0, 3.0, 15)
        for lo, hi in zip(edges[:-1], edges[1:], strict=True):
            sel = (omega >= lo) & (omega < hi)
            ratio = p_omega[sel].mean() / target(spectrum, omega[sel]).mean()
            assert 0.75 <= ratio <= 1.25, (spectrum, 2 * np.pi / lo, 2 * np.pi / hi, ratio)


def test_defects_in_truth_and_in_the_rails() -> None:
    cfg = SimConfig(length_km=3.0, seed=5)
    with_d = rail_profile(cfg, -50.0, 3050.0)
    without = rail_profile(replace(cfg, n_defects=0), -50.0, 3050.0)
    assert len(with_d.defects) == 3
    for d in with_d.defects:
        assert 3.0 <= d.depth_mm <= 12.0 and 2.0 <= d.length_m <= 15.0
        i = np.argmin(np.abs(with_d.x_m - d.x_centre_m))
        rail = with_d.right_m if d.rail == "right" else with_d.left_m
        base = without.right_m if d.rail == "right" else without.left_m
        assert (rail[i] - base[i]) * 1e3 == pytest.approx(-d.depth_mm, abs=0.05)


# --- vehicle ---------------------------------------------------------------


def test_static_bogie_load_equals_weight_share() -> None:
    p = CoachParams()
    static = static_contact_forces(p)
    share = (p.m_c / 2 + p.m_b + 2 * p.m_w) * G_MPS2
    assert static[0] + static[1] == pytest.approx(share, rel=1e-9)
    assert static[2] + static[3] == pytest.approx(share, rel=1e-9)
    assert 50e3 < static[0] / 2 < 60e3  # per wheel, a realistic coach
    data = synthesise_run(replace(FAST, flat_track=True, noise=False))
    total_kn = sum(data.forces_kn[k] for k in ("Q_fR", "Q_fL", "Q_rR", "Q_rL"))
    assert np.mean(total_kn) * 1e3 == pytest.approx(share, rel=1e-9)


def test_zero_profile_without_noise_gives_constant_forces() -> None:
    data = synthesise_run(replace(FAST, flat_track=True, noise=False, curves=False, accel_mps2=0.4))
    for name, q in data.forces_kn.items():
        assert not np.isnan(q).any(), name
        assert np.ptp(q) < 1e-9, name


@pytest.mark.parametrize("model", [vertical_model, roll_model])
def test_modal_foh_agrees_with_lsim(model) -> None:
    a, b, c, d = model(CoachParams()).state_space()
    h = 1e-3
    n = 3000
    rng = np.random.default_rng(0)
    u = np.cumsum(rng.standard_normal((4, n)), axis=1) * 1e-5
    y = ModalFOH.from_state_space(a, b, c, d, h).simulate(u)
    x0 = np.linalg.solve(a, -b @ u[:, 0])
    _, y_ref, _ = scipy.signal.lsim((a, b, c, d), u.T, np.arange(n) * h, X0=x0, interp=True)
    assert np.max(np.abs(y - y_ref.T)) <= 1e-7 * np.max(np.abs(y_ref))


def test_left_right_sums_cancel_cross_level_and_curve_transfer() -> None:
    base = replace(FAST, noise=False, n_defects=0, length_km=1.5, speed_kmh=200.0, seed=1)
    with_lr = synthesise_run(replace(base, cross_level=True, curves=True))
    without = synthesise_run(replace(base, cross_level=False, curves=False))
    assert with_lr.truth["curves"], "the test needs a curve on the run"
    for w in ("f", "r"):
        s1 = with_lr.forces_true_n[f"Q_{w}R"] + with_lr.forces_true_n[f"Q_{w}L"]
        s0 = without.forces_true_n[f"Q_{w}R"] + without.forces_true_n[f"Q_{w}L"]
        np.testing.assert_allclose(s1, s0, rtol=0, atol=1e-6)
        diff = with_lr.forces_true_n[f"Q_{w}L"] - with_lr.forces_true_n[f"Q_{w}R"]
        assert np.std(diff) > 500.0  # the transfer is there, and large
        d0 = without.forces_true_n[f"Q_{w}L"] - without.forces_true_n[f"Q_{w}R"]
        assert np.max(np.abs(d0)) < 1e-6


# --- motion and DAQ ----------------------------------------------------------


def test_speed_profiles() -> None:
    cruise = synthesise_run(replace(FAST, length_km=2.0, noise=False))
    sp = cruise.truth["speed"]
    assert 150.0 <= sp["min_kmh"] and sp["max_kmh"] <= 170.0
    brake = synthesise_run(
        replace(FAST, length_km=4.0, noise=False, accel_mps2=0.4, stop=True, speed_kmh=120.0)
    )
    v = np.asarray(brake.truth["speed"]["per_second"]["v_kmh"])
    assert np.sum(v == 0.0) >= 15  # a standstill of ~20 s
    assert brake.truth["speed"]["max_abs_accel_mps2"] <= 0.4 + 1e-6
    assert np.all(np.diff(brake.pulses) >= 0)


def test_tacho_carries_the_wheel_diameter_error_and_reference_shares_it() -> None:
    data = synthesise_run(replace(FAST, length_km=1.0))
    odo = data.truth["odometry"]
    assert odo["wheel_diameter_true_m"] == pytest.approx(odo["wheel_diameter_nominal_m"] * 1.003)
    odo_m = data.pulses[-1] / odo["pulses_per_rev"] * np.pi * odo["wheel_diameter_nominal_m"]
    assert odo_m == pytest.approx(odo["true_end_m"] / 1.003, abs=0.05)
    ref_len = (data.ref_km[-1] - data.ref_km[0]) * 1000
    assert ref_len == pytest.approx(odo_m, abs=0.26)
    assert np.allclose(np.diff(data.ref_km) * 1000, 0.25)
    assert data.gnss_t_s.size == pytest.approx(data.t_s[-1] * 10, abs=2)
    assert np.isnan(data.forces_kn["Q_fR"]).any() == bool(data.truth["sensor_errors"]["dropouts_s"])


def test_decreasing_direction_runs_chainage_down() -> None:
    data = synthesise_run(replace(FAST, direction="decreasing", start_chainage_m=50_000.0))
    assert data.ref_km[0] == pytest.approx(50.0)
    assert np.all(np.diff(data.ref_km) < 0)


# --- files -------------------------------------------------------------------


def _read_back(fmt: str, path: Path) -> dict[str, np.ndarray]:
    """Force QFR [kN], PULSES and LAT read back with the format's own library."""
    if fmt in ("csv", "csv-eu"):
        import pyarrow.csv as pacsv

        t = pacsv.read_csv(
            path,
            parse_options=pacsv.ParseOptions(delimiter=";" if fmt == "csv-eu" else ","),
            convert_options=pacsv.ConvertOptions(decimal_point="," if fmt == "csv-eu" else "."),
        )
        lat = t.column("LAT").to_numpy(zero_copy_only=False)
        return {
            "QFR": t.column("QFR").to_numpy(zero_copy_only=False),
            "PULSES": t.column("PULSES").to_numpy(),
            "LAT": lat[~np.isnan(lat)],
        }
    if fmt == "tdms":
        from nptdms import TdmsFile

        f = TdmsFile.read(path)
        return {
            "QFR": f["IWS"]["QFR"][:],
            "PULSES": f["IWS"]["PULSES"][:],
            "LAT": f["GPS"]["LAT"][:],
        }
    if fmt == "mdf4":
        from asammdf import MDF

        with MDF(path) as m:
            return {
                "QFR": m.get("QFR").samples,
                "PULSES": m.get("PULSES").samples,
                "LAT": m.get("LAT").samples,
            }
    from mcap.reader import make_reader

    out: dict[str, list] = {"QFR": [], "PULSES": [], "LAT": []}
    with open(path, "rb") as fh:
        for _, channel, message in make_reader(fh).iter_messages(log_time_order=True):
            msg = json.loads(message.data)
            if channel.topic == "/iws":
                out["QFR"].append(np.nan if msg["QFR"] is None else msg["QFR"])
                out["PULSES"].append(msg["PULSES"])
            else:
                out["LAT"].append(msg["latitude"])
    return {k: np.asarray(v, dtype=float) for k, v in out.items()}


@pytest.mark.parametrize("fmt", FORMATS)
def test_each_format_is_written_and_readable(tmp_path: Path, fmt: str) -> None:
    cfg = replace(FAST, length_km=0.4, format=as_format(fmt), seed=4)
    res = simulate_run(tmp_path / fmt, cfg)
    data = synthesise_run(cfg)
    assert res.recording.is_file() and res.n_samples == data.t_s.size
    assert sorted(p.name for p in res.out_dir.iterdir()) == sorted(p.name for p in res.files)
    back = _read_back(fmt, res.recording)
    assert back["QFR"].size == data.t_s.size
    np.testing.assert_allclose(back["QFR"], data.forces_kn["Q_fR"], atol=1e-3, equal_nan=True)
    np.testing.assert_array_equal(back["PULSES"], data.pulses)
    np.testing.assert_allclose(back["LAT"], data.lat_deg, atol=1e-7)
    cmap = tomllib.loads(res.channel_map.read_text())
    assert set(cmap) == {"source", "channels", "run", "reference"}
    assert cmap["channels"]["tacho"]["wheel_diameter_m"] == cfg.wheel_diameter_nominal_m
    assert cmap["run"]["iws_offset_m"] == cfg.iws_offset_m
    truth = json.loads(res.truth.read_text())
    assert truth["config"]["seed"] == cfg.seed and "Manchester" in truth["vehicle"]["source"]["vehicle"]
    ref = np.loadtxt(res.reference, delimiter=",", skiprows=1)
    assert ref.shape[1] == 3 and np.all(np.abs(ref[:, 1:]) < 50)


@pytest.mark.parametrize("fmt", FORMATS)
def test_every_format_ingests_with_the_map_it_wrote(tmp_path: Path, fmt: str) -> None:
    """Contract with ingest/: the map parses and the raw file reads through
    the project's own reader, giving back the simulated values."""
    cm = pytest.importorskip("ingest.channel_map")
    rf = pytest.importorskip("ingest.run_folder")
    cfg = replace(FAST, length_km=0.2, format=as_format(fmt))
    res = simulate_run(tmp_path, cfg)
    parsed = cm.load_channel_map(res.channel_map)
    assert set(parsed.channels) >= {"Q_fR", "Q_fL", "Q_rR", "Q_rL", "speed", "tacho", "lat", "lon"}
    rec = rf.read_recording_source(res.recording, parsed)
    data = synthesise_run(cfg)
    main = next(t for t in rec.tables.values() if "Q_fR" in t.channels)
    gnss = next(t for t in rec.tables.values() if "lat" in t.channels)
    assert len(main) == data.t_s.size and len(gnss) == data.gnss_t_s.size
    for name in ("Q_fR", "Q_fL", "Q_rR", "Q_rL"):
        np.testing.assert_allclose(
            main.channels[name].values, data.forces_kn[name] * 1e3, atol=2.0, equal_nan=True
        )  # N; float32 and 1 N rounding in the files
    np.testing.assert_allclose(main.channels["speed"].values, data.v_kmh / 3.6, atol=0.01)
    np.testing.assert_allclose(gnss.channels["lat"].values, data.lat_deg, atol=1e-7)
    np.testing.assert_array_equal(main.time_ns, np.round(data.t_s * 1e9).astype(np.int64))


def test_deterministic_by_seed(tmp_path: Path) -> None:
    a = simulate_run(tmp_path / "a", FAST)
    b = simulate_run(tmp_path / "b", FAST)
    c = simulate_run(tmp_path / "c", replace(FAST, seed=FAST.seed + 1))
    for name in ("recording.csv", "reference.csv", "truth.json", "channels.toml"):
        assert (a.out_dir / name).read_bytes() == (b.out_dir / name).read_bytes(), name
    assert (a.out_dir / "recording.csv").read_bytes() != (c.out_dir / "recording.csv").read_bytes()


@pytest.mark.parametrize("fmt", ["tdms", "mdf4", "mcap"])
def test_binary_formats_are_byte_deterministic(tmp_path: Path, fmt: str) -> None:
    cfg = replace(FAST, length_km=0.1, format=as_format(fmt))
    a = simulate_run(tmp_path / "a", cfg)
    b = simulate_run(tmp_path / "b", cfg)
    assert a.recording.read_bytes() == b.recording.read_bytes()


BAD = [
    ({"speed_kmh": -10.0}, r"speed_kmh = -10.0 is outside \[5, 400\]"),
    ({"speed_kmh": float("nan")}, r"speed_kmh = nan is not a finite number"),
    ({"length_km": 0.0}, r"length_km = 0.0 is outside \[0.05, 500\]"),
    ({"spectrum": "swiss"}, r"spectrum = 'swiss' is not one of german-low"),
    ({"format": "xlsx"}, r"format = 'xlsx' is not one of csv, csv-eu, tdms, mdf4, mcap"),
    ({"accel_mps2": -0.4}, r"accel_mps2 = -0.4 is outside \[0, 1.5\]"),
    ({"sample_rate_hz": 0.0}, r"sample_rate_hz = 0.0 is outside \[100, 20000\]"),
    ({"seed": -1}, r"seed = -1 must be an integer >= 0"),
    ({"direction": "up"}, r"direction = 'up' must be"),
    ({"n_defects": -2}, r"n_defects = -2 must be None or an integer"),
]


@pytest.mark.parametrize(("change", "message"), BAD)
def test_bad_parameters_raise(tmp_path: Path, change: dict, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        simulate_run(tmp_path / "x", replace(FAST, **change))
    assert not (tmp_path / "x").exists()  # nothing written


def test_bad_parameters_are_trackforce_errors() -> None:
    errors = pytest.importorskip("schemas.errors")
    with pytest.raises(errors.ConfigError):
        SimConfig(speed_kmh=-1.0).validate()


def test_track_seed_gives_the_same_track_at_any_speed() -> None:
    a = synthesise_run(replace(FAST, speed_kmh=100.0, seed=1, track_seed=9, noise=False))
    b = synthesise_run(replace(FAST, speed_kmh=200.0, seed=2, track_seed=9, noise=False))
    n = min(a.ref_km.size, b.ref_km.size)
    np.testing.assert_allclose(a.ref_left_mm[:n], b.ref_left_mm[:n], atol=1e-9)
    assert a.truth["defects"] == b.truth["defects"] and a.truth["curves"] == b.truth["curves"]


def test_shipped_campaign_is_complete() -> None:
    from samples import campaign_dir

    root = campaign_dir()
    doc = tomllib.loads((root / "campaign.toml").read_text())
    runs = doc["run"]
    assert len(runs) == 3 and doc["calibration"]["runs"] == ["run160"]
    speeds = set()
    for run in runs:
        for key in ("raw", "map", "reference"):
            assert (root / run[key]).is_file(), run[key]
        truth = json.loads((root / run["id"] / "truth.json").read_text())
        speeds.add(truth["config"]["speed_kmh"])
    assert speeds == {100.0, 160.0, 200.0}
    assert sum(p.stat().st_size for p in root.rglob("*") if p.is_file()) < 8e6


def test_a_failed_write_leaves_nothing_behind(tmp_path: Path, monkeypatch) -> None:
    from samples import writers

    def broken(path: Path, data) -> None:
        path.write_text("half a file")
        raise OSError("disk full")

    monkeypatch.setattr(writers, "write_reference", broken)
    with pytest.raises(OSError, match="disk full"):
        simulate_run(tmp_path / "new", FAST)
    assert not (tmp_path / "new").exists()
    (tmp_path / "old").mkdir()
    with pytest.raises(OSError):
        simulate_run(tmp_path / "old", FAST)
    assert list((tmp_path / "old").iterdir()) == []


# derandomized: CI must not depend on which 8 examples a fresh machine draws
@settings(max_examples=8, deadline=None, derandomize=True)
@given(
    speed_kmh=st.floats(40.0, 250.0),
    accel=st.sampled_from([0.0, 0.15, 0.5]),
    stop=st.booleans(),
    length_km=st.floats(0.15, 0.4),
    seed=st.integers(0, 10_000),
)
def test_run_invariants(speed_kmh: float, accel: float, stop: bool, length_km: float, seed: int) -> None:
    cfg = SimConfig(speed_kmh=speed_kmh, accel_mps2=accel, stop=stop, length_km=length_km, seed=seed)
    data = synthesise_run(cfg)
    odo = data.truth["odometry"]
    assert np.all(np.diff(data.pulses) >= 0) and np.all(np.diff(data.t_s) > 0)
    assert np.all(data.v_kmh >= 0)
    assert odo["true_end_m"] == pytest.approx(length_km * 1000, abs=0.5)
    dropped = np.isnan(data.forces_kn["Q_fR"])
    for q in data.forces_kn.values():
        np.testing.assert_array_equal(np.isnan(q), dropped)
        assert np.all((q[~dropped] > 0) & (q[~dropped] < 150))  # kN, still on the rail
    share_kn = CoachParams().bogie_share_kg * G_MPS2 / 1e3
    total = sum(q[~dropped] for q in data.forces_kn.values())
    # a short, slow run (0.25 km at 40 km/h) is dominated by long-wave
    # bounce: its mean load sits up to ~2.5 % off the static share
    assert np.mean(total) == pytest.approx(share_kn, rel=0.03)


@pytest.mark.parametrize("direction", ["increasing", "decreasing"])
def test_reference_and_recording_agree_on_chainage(direction: Literal["increasing", "decreasing"]) -> None:
    """The rail under the instrumented bogie, placed at the recording's chainage
    (start +/- odometer from pulses +/- iws_offset_m), lines up with the
    reference: best D1 cross-correlation at zero lag."""
    cfg = replace(FAST, length_km=2.0, noise=False, direction=direction, iws_offset_m=9.5)
    data = synthesise_run(cfg)
    tr = data.truth
    rail = rail_profile(cfg, tr["profile"]["x_lo_m"], tr["profile"]["x_hi_m"])
    xb = data.x_tg_m + cfg.iws_offset_m
    a = CoachParams().wheelbase_semi
    under = 0.5 * (np.interp(xb + a, rail.x_m, rail.mean_m) + np.interp(xb - a, rail.x_m, rail.mean_m))
    odo = tr["odometry"]
    sign = 1.0 if direction == "increasing" else -1.0
    odometer = data.pulses / odo["pulses_per_rev"] * np.pi * odo["wheel_diameter_nominal_m"]
    chainage = cfg.start_chainage_m + sign * (odometer + cfg.iws_offset_m)
    grid = cfg.start_chainage_m + sign * np.arange(60.0, 1900.0, 0.25)
    order = np.argsort(chainage, kind="stable")
    est = np.interp(grid, chainage[order], under[order] * 1e3)
    ref_order = np.argsort(data.ref_km)
    ref = np.interp(
        grid,
        data.ref_km[ref_order] * 1000,
        0.5 * (data.ref_left_mm + data.ref_right_mm)[ref_order],
    )
    sos = scipy.signal.butter(2, [1 / 25, 1 / 3], "bandpass", fs=4.0, output="sos")
    e, r = scipy.signal.sosfiltfilt(sos, est), scipy.signal.sosfiltfilt(sos, ref)
    lags = np.arange(-8, 9)
    cc = [np.corrcoef(np.roll(e, k)[40:-40], r[40:-40])[0, 1] for k in lags]
    assert lags[int(np.argmax(cc))] == 0
    assert max(cc) > 0.9  # < 1: the wheelbase filters the bogie's view of the rail


def test_shipped_campaign_is_up_to_date(tmp_path: Path) -> None:
    """The shipped files are what make_campaign writes today (regenerate with
    `python -m samples.make_campaign` after changing the simulator)."""
    from samples import campaign_dir
    from samples.make_campaign import make_campaign

    fresh = make_campaign(tmp_path / "campaign")
    shipped = campaign_dir()
    names = sorted(p.relative_to(fresh).as_posix() for p in fresh.rglob("*") if p.is_file())
    assert names == sorted(p.relative_to(shipped).as_posix() for p in shipped.rglob("*") if p.is_file())
    for name in names:
        assert (fresh / name).read_bytes() == (shipped / name).read_bytes(), name


def test_contact_position_error_is_opt_in_and_mostly_cancels_in_the_sum() -> None:
    base = replace(FAST, length_km=0.5)
    off = synthesise_run(base)
    on = synthesise_run(replace(base, contact_position_error=True))
    assert off.truth["sensor_errors"]["contact_position"]["lateral_rms_mm"] == 0.0
    np.testing.assert_array_equal(on.pulses, off.pulses)
    np.testing.assert_array_equal(on.ref_left_mm, off.ref_left_mm)
    d = {k: np.nan_to_num(on.forces_kn[k] - off.forces_kn[k]) for k in on.forces_kn}
    assert np.std(d["Q_fL"]) > 0.01  # kN: the error is there
    s = on.truth["sensor_errors"]["forces"]
    ratio = abs(s["Q_fL"]["position_sensitivity_per_mm"] - s["Q_fR"]["position_sensitivity_per_mm"]) / (
        s["Q_fL"]["position_sensitivity_per_mm"] + s["Q_fR"]["position_sensitivity_per_mm"]
    )
    assert np.std(d["Q_fL"] + d["Q_fR"]) <= (ratio + 0.1) * np.std(d["Q_fL"] - d["Q_fR"])


def test_defect_growth_and_new_defects_keep_the_rest_of_the_track() -> None:
    """A year later on the same track_seed: one defect deeper, one new; nothing else moves."""
    from samples.simulate import rail_profile

    base = SimConfig(length_km=1.2, track_seed=5, seed=1)
    later = SimConfig(
        length_km=1.2, track_seed=5, seed=2, grow_defects=((0, 2.0),), add_defects=((800.0, 6.0, 8.0),)
    )
    a, b = rail_profile(base, 0.0, 1200.0), rail_profile(later, 0.0, 1200.0)
    (d0,) = a.defects
    assert [(d.x_start_m, d.depth_mm) for d in b.defects] == [(d0.x_start_m, d0.depth_mm + 2.0), (800.0, 6.0)]
    far = (np.abs(a.x_m - d0.x_centre_m) > 10) & (np.abs(a.x_m - 804.0) > 10)
    assert np.array_equal(a.left_m[far], b.left_m[far]) and np.array_equal(a.right_m[far], b.right_m[far])
    dip = (a.left_m - b.left_m)[np.argmin(np.abs(a.x_m - 804.0))]
    assert dip == pytest.approx(6e-3, rel=1e-6)
    for bad in (
        dict(grow_defects=((3, 1.0),)),
        dict(add_defects=((1195.0, 6.0, 8.0),)),
        dict(add_defects=((100.0, 12.0, 3.0),)),
    ):
        with pytest.raises(ValueError):
            cfg = SimConfig(length_km=1.2, track_seed=5, **bad)
            cfg.validate()
            rail_profile(cfg, 0.0, 1200.0)
