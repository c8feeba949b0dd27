"""Tests of world C (samples/world_c.py), the held-out simulator family, as
worlds A and B are tested: its physics against closed forms and independent
oracles (a numerical wavenumber integral, momentum balance), its DAQ errors
as stated in truth.json, its determinism and its files."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import scipy.integrate
import scipy.linalg
import scipy.signal
from typer.testing import CliRunner

from samples import world_c
from samples.simulate import SimConfig, simulate_run, synthesise_run
from samples.vehicle import ModalFOH
from samples.world_c import (
    G_MPS2,
    CoachC,
    bogie_track,
    rail_receptance,
    static_contact_forces,
    vertical_model,
    weld_geometry,
)

FAST = SimConfig(length_km=0.4, seed=3, world="c")
CHANNELS = ("Q_fR", "Q_fL", "Q_rR", "Q_rL")


def test_world_c_takes_its_own_rate_spectrum_and_wheel() -> None:
    assert (FAST.sample_rate_hz, FAST.spectrum, FAST.wheel_diameter_nominal_m) == (
        500.0,
        "welded-mainline",
        0.86,
    )
    assert (SimConfig().sample_rate_hz, SimConfig().spectrum) == (1000.0, "german-low")
    assert SimConfig(world="c", sample_rate_hz=800.0).sample_rate_hz == 800.0  # given values stay


def test_static_contact_forces_carry_the_weight_and_follow_hertz() -> None:
    p = CoachC()
    static = static_contact_forces(p)
    carried = (p.m_c + 2 * p.m_b + 4 * p.m_w + 8 * p.m_p_damper + 4 * p.m_s_damper) * G_MPS2
    assert static.sum() == pytest.approx(carried, rel=1e-9)
    np.testing.assert_allclose(static, carried / 4, rtol=1e-9)  # the car is symmetric
    # Hertz of two steel bodies (equivalent sphere): Q = 4/3 E* sqrt(R_e) delta^1.5, k = dQ/ddelta
    e_star = 210e9 / (2 * (1 - 0.3**2))
    c = 4 / 3 * e_star * (0.43 * 0.30) ** 0.25
    d0 = (p.static_wheel_load_n / c) ** (2 / 3)
    assert p.hertz_c == pytest.approx(c, rel=1e-12)
    assert p.k_hertz == pytest.approx(1.5 * c * d0**0.5, rel=1e-12)
    data = synthesise_run(replace(FAST, flat_track=True, noise=False, curves=False))
    total = sum(data.forces_true_n[k] for k in CHANNELS)
    assert np.mean(total) == pytest.approx(static[0] + static[1], rel=1e-6)


def test_rail_receptance_is_the_beam_on_its_foundation() -> None:
    """The closed form against a numerical wavenumber integral of the same beam,
    w(x) = 1/pi int_0^inf cos(xi x) / (EI xi^4 + kappa) dxi (trapezoid on a
    fine grid to 300 rad/m, the tail added), and its static limit against
    Winkler's beta / (2 k)."""
    p = CoachC()
    xi = np.linspace(0.0, 300.0, 1_500_001)
    for f_hz in (20.0, 90.0, 300.0):
        point, cross = rail_receptance(p, np.array([f_hz]), 2.4)
        w = 2 * np.pi * f_hz
        s = p.sleeper_spacing
        kp = (p.k_pad + 1j * w * p.c_pad) / s
        kb = (p.k_ballast + 1j * w * p.c_ballast) / s
        kappa = kp * (kb - p.m_sleeper_half / s * w**2) / (kp + kb - p.m_sleeper_half / s * w**2)
        kappa -= p.rail_mass * w**2
        for x, closed in ((0.0, point[0]), (2.4, cross[0])):
            num = np.trapezoid(np.cos(xi * x) / (p.rail_ei * xi**4 + kappa), xi) / np.pi
            if x == 0.0:
                num += 1 / (3 * np.pi * p.rail_ei * xi[-1] ** 3)
            assert abs(num - closed) < 1e-6 * abs(point[0]), (f_hz, x, num, closed)
    k = p.k_pad * p.k_ballast / (p.k_pad + p.k_ballast) / p.sleeper_spacing
    beta = (k / (4 * p.rail_ei)) ** 0.25
    assert rail_receptance(p, np.array([0.0]))[0][0].real == pytest.approx(beta / (2 * k), rel=1e-9)


def test_track_modes_realise_the_receptances_passively() -> None:
    p = CoachC()
    sym, anti = bogie_track(p)
    f = np.geomspace(0.5, 1000.0, 300)
    point, cross = rail_receptance(p, f, 2 * p.wheelbase_semi)
    for modes, target in ((sym, (point + cross) / 4), (anti, (point - cross) / 4)):
        assert np.all(modes.m > 0) and np.all(modes.k > 0) and np.all(modes.c > 0)
        err = np.abs(modes.receptance(f) / target - 1.0)
        assert err.max() < 0.03, (err.max(), f[err.argmax()])
        assert err[f < 300].max() < 0.015


def test_free_vehicle_modes_match_the_parameters() -> None:
    """The flexible modes of the free vehicle (no track) sit at their stated
    frequencies (the soft suspensions hardly shift them), two rigid-body modes
    (bounce, pitch) at zero, and the car's bounce on its track at the series
    stiffness of its suspensions."""
    p = CoachC()
    free = vertical_model(p, track=False)
    f_free = np.sqrt(np.maximum(scipy.linalg.eigh(free.k, free.m, eigvals_only=True), 0.0)) / (2 * np.pi)
    assert np.count_nonzero(f_free < 0.01) == 2 + 2  # car + train of bodies: bounce, pitch; ns/np branches
    for target, tol in ((p.f_bend_hz, 0.04), (p.f_frame_hz, 0.03), (p.f_wheelset_hz, 0.02)):
        assert np.min(np.abs(f_free / target - 1)) < tol, (target, f_free)
    full = vertical_model(p)
    f_full = np.sqrt(scipy.linalg.eigh(full.k, full.m, eigvals_only=True)) / (2 * np.pi)
    k_bogie = 1 / (1 / (2 * p.k_a) + 1 / (4 * p.k_p))
    f_bounce = np.sqrt(2 * k_bogie / p.m_c) / (2 * np.pi)
    assert f_full[0] == pytest.approx(f_bounce, rel=0.05)


def test_contact_forces_balance_the_vehicles_momentum() -> None:
    """Sum of the dynamic contact forces = sum of mass x acceleration of every
    body that carries weight (the bending and track modes carry no net momentum
    on the vehicle), sample by sample, for a random rail input."""
    p = CoachC()
    model = vertical_model(p)
    a, b, c, d = model.state_space()
    n = model.m.shape[0]
    weighted = [i for i, nm in enumerate(model.dof_names) if world_c._weighted(nm)]
    mass = np.diag(model.m)[weighted]
    c_acc = a[n + np.array(weighted)]
    d_acc = b[n + np.array(weighted)]
    sys = ModalFOH.from_state_space(a, b, np.vstack([c, c_acc]), np.vstack([d, d_acc]), 1 / 2000.0)
    rng = np.random.default_rng(5)
    u = 1e-3 * scipy.signal.lfilter([1.0], [1.0, -0.99], rng.standard_normal((4, 4000)), axis=1)
    y = sys.simulate(u)
    q_dyn = y[:4].sum(axis=0)
    momentum = mass @ y[4:]
    assert np.max(np.abs(q_dyn - momentum)) < 1e-6 * np.max(np.abs(q_dyn))
    assert np.std(q_dyn) > 1e3  # N: the check has something to balance


def test_welds_every_25_m_on_each_rail() -> None:
    """Geometry only within 2.5 m of a weld site, the sites 25 m apart (+/- 3 cm),
    sub-millimetre, the two rails' welds staggered."""
    x = np.arange(0.0, 2000.0, 0.05)
    left, right, info = weld_geometry(x, np.random.default_rng(1))
    assert info["left"]["n_welds"] == pytest.approx(2000 / 25, abs=1.5)
    for z, rail in ((left, "left"), (right, "right")):
        sites = info[rail]["first_weld_x_m"] + 25.0 * np.arange(-1, 82)
        near = np.min(np.abs(x[:, None] - sites[None, :]), axis=1)
        assert np.all(z[near > 2.5 + 0.03 + 0.05] == 0.0)
        assert np.count_nonzero(z[near < 0.3]) == np.count_nonzero(near < 0.3)  # every weld has a dip
        assert 0.0 < np.max(np.abs(z)) * 1e3 < 0.35 + 0.4
    assert abs(info["left"]["first_weld_x_m"] - info["right"]["first_weld_x_m"]) > 0.0


@pytest.fixture(scope="module")
def measured():
    """A noisy world C run on flat straight track (only the DAQ's own errors)."""
    return synthesise_run(replace(FAST, flat_track=True, curves=False, length_km=1.5))


def test_world_c_daq_records_at_500_hz_quantised(measured) -> None:
    e = measured.truth["sensor_errors"]
    assert np.allclose(np.diff(measured.t_s), 1 / 500.0)
    assert e["rate_hz"] == 500.0 and e["jitter_us"] > 0
    q = measured.forces_kn["Q_fL"]
    steps = np.diff(np.unique(q[np.isfinite(q)]))
    assert steps.min() == pytest.approx(e["quantum_kn"], rel=1e-6) == 600 / 2**16


def test_world_c_strain_gauges_ripple_once_per_revolution_and_hum(measured) -> None:
    """Flat track, no dynamics input: what is left in the measured force is the
    DAQ's: a sensitivity ripple at the wheel's revolution (the true, worn
    diameter) and 4x it, and the 50 Hz mains line."""
    e = measured.truth["sensor_errors"]
    d_true = measured.truth["odometry"]["wheel_diameter_true_m"]
    assert d_true == pytest.approx(0.86 * (1 + e["wheel_diameter_error"])) and e["wheel_diameter_error"] < 0
    v = measured.truth["speed"]["mean_kmh"] / 3.6
    f_rev = v / (np.pi * d_true)
    q = measured.forces_kn["Q_fR"]
    q = np.where(np.isfinite(q), q, np.nanmean(q))
    f, pxx = scipy.signal.welch(q - q.mean(), fs=500.0, nperseg=4096)
    floor = np.median(pxx[(f > 5) & (f < 240)])

    def peak(lo: float, hi: float) -> tuple[float, float]:
        sel = (f > lo) & (f < hi)
        i = np.argmax(pxx[sel])
        return float(f[sel][i]), float(pxx[sel][i])

    for harmonic in (1, 4):
        fp, level = peak(0.85 * harmonic * f_rev, 1.15 * harmonic * f_rev)
        assert abs(fp / (harmonic * f_rev) - 1) < 0.04 and level > 20 * floor, (harmonic, fp, f_rev)
    fp, level = peak(45, 55)
    assert abs(fp - 50.0) < 0.3 and level > 50 * floor


def test_world_c_loses_frames_and_single_channels(measured) -> None:
    e = measured.truth["sensor_errors"]
    nan = np.vstack([np.isnan(measured.forces_kn[k]) for k in CHANNELS])
    per_sample = nan.sum(axis=0)
    assert any(e["channel_losses_s"].values())
    assert np.any(per_sample == 1)  # one wheel's telemetry lost, the others recorded
    t = measured.t_s
    for t0, t1 in e["frame_losses_s"]:
        sel = (t >= t0) & (t < t1)
        assert np.all(per_sample[sel] == 4)


def test_world_c_speed_comes_from_gnss_held_and_late(measured) -> None:
    v, t = measured.v_kmh, measured.t_s
    changes = t[1:][np.diff(v) != 0]
    assert changes.size > 0
    np.testing.assert_allclose(changes * 10 % 1, 0.0, atol=1e-6)  # only at the 10 Hz fixes
    per_s = measured.truth["speed"]["per_second"]
    assert np.std(v - np.interp(t, per_s["t_s"], per_s["v_kmh"])) < 0.6  # km/h: noise + hold + latency
    # the latency, on a ramp without noise: each fix reports the speed 0.2 s before it
    daq = world_c.DaqC(True, gnss_speed_latency_s=0.2, gnss_speed_noise_mps=0.0)
    tt = np.arange(0.0, 3.0, 1 / 500.0)
    held = world_c.gnss_speed_kmh(tt, 10.0 + tt, daq, 10.0, np.random.default_rng(0)) / 3.6
    fix = np.floor(tt * 10 + 1e-9) / 10
    np.testing.assert_allclose(held, np.maximum(10.0 + fix - 0.2, 10.0), atol=1e-9)


def test_world_c_deterministic_by_seed() -> None:
    one = synthesise_run(FAST)
    two = synthesise_run(FAST)
    other = synthesise_run(replace(FAST, seed=4))
    for k in CHANNELS:
        np.testing.assert_array_equal(one.forces_kn[k], two.forces_kn[k])
    assert not np.array_equal(one.forces_true_n["Q_fR"], other.forces_true_n["Q_fR"])
    assert one.truth == two.truth


def test_world_c_is_neither_a_nor_b() -> None:
    """Same seed and track: other wheelset geometry, other forces, a lighter car."""
    c = synthesise_run(replace(FAST, noise=False))
    for world in ("a", "b"):
        other = synthesise_run(SimConfig(length_km=0.4, seed=3, world=world, noise=False))  # type: ignore[arg-type]
        assert (
            other.truth["vehicle"]["wheelset_x_m_rel_leading_bogie"]
            != c.truth["vehicle"]["wheelset_x_m_rel_leading_bogie"]
        )
        assert np.mean(c.forces_true_n["Q_fR"]) < 0.95 * np.mean(other.forces_true_n["Q_fR"])
    assert c.truth["vehicle"]["world"] == "c" and c.truth["profile"]["spectrum"] == "welded-mainline"
    assert c.truth["profile"]["support_variation"]["welds"]["spacing_m"] == 25.0


def test_world_c_files_ingest_and_name_their_vehicle(tmp_path: Path) -> None:
    from ingest.run_folder import ingest_run
    from trackforce.cli import app

    raw = tmp_path / "raw"
    res = CliRunner().invoke(app, ["simulate", str(raw), "--length-km", "0.3", "--world", "c", "--seed", "2"])
    assert res.exit_code == 0, res.output
    truth = json.loads((raw / "truth.json").read_text())
    assert truth["vehicle"]["world"] == "c" and truth["config"]["sample_rate_hz"] == 500.0
    ingest_run(raw / "recording.csv", raw / "channels.toml", tmp_path / "camp", run_id="c")
    run = json.loads((tmp_path / "camp" / "runs" / "c" / "run.json").read_text())
    assert run["run"]["vehicle"].startswith("world C light EMU trailer car")
    rec = run["tables"]["recording"]
    assert rec["rows"] == pytest.approx(rec["end_ns"] / 1e9 * 500 + 1)
    for world, name in (("a", "Manchester benchmark coach"), ("b", "world B heavy intercity coach")):
        out = simulate_run(tmp_path / world, SimConfig(length_km=0.1, world=world))  # type: ignore[arg-type]
        assert f'vehicle = "{name} (synthetic' in out.channel_map.read_text()
