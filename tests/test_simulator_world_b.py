"""Tests of world B (samples/world_b.py), the second simulator family, as
world A is tested in test_simulator.py: its physics against independent
oracles (scipy's stiff ODE solver, closed forms), its determinism, its files
and its difference from world A."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import scipy.integrate
import scipy.signal
from typer.testing import CliRunner

from samples import world_b
from samples.simulate import SimConfig, synthesise_run
from samples.world_b import G_MPS2, CoachB, damper_force, linear_model, simulate_vertical

FAST = SimConfig(length_km=0.4, seed=3, world="b")


def test_static_contact_forces_carry_the_weight_and_follow_hertz() -> None:
    p = CoachB()
    lin = linear_model(p)
    static = 2 * p.k_hertz * (lin.v_contact @ lin.static_q)
    carried = (p.m_c + 2 * p.m_b + 4 * p.m_w + 4 * p.m_r) * G_MPS2  # the air in the surge pipes too
    assert static.sum() == pytest.approx(carried, rel=1e-9)
    # Hertz: Q = C delta^1.5 and the linearised stiffness is dQ/ddelta at the static load
    d0 = p.static_compression_m
    assert p.hertz_c * d0**1.5 == pytest.approx(p.static_wheel_load_n, rel=1e-12)
    assert p.k_hertz == pytest.approx(1.5 * p.hertz_c * d0**0.5, rel=1e-12)
    data = synthesise_run(replace(FAST, flat_track=True, noise=False, curves=False))
    total = sum(data.forces_true_n[k] for k in ("Q_fR", "Q_fL", "Q_rR", "Q_rL"))
    assert np.mean(total) == pytest.approx(static[0] + static[1], rel=2e-3)


def test_blowoff_damper_is_bilinear_and_continuous() -> None:
    p = CoachB()
    v = np.array([-0.2, -p.v_blowoff, 0.0, 0.5 * p.v_blowoff, p.v_blowoff, p.v_blowoff + 1e-9, 0.2])
    f = damper_force(p, v)
    assert f[3] == pytest.approx(p.c_p_low_speed * 0.5 * p.v_blowoff)
    assert f[5] == pytest.approx(f[4], abs=1e-3)
    assert f[6] - f[4] == pytest.approx(p.c_p_high_speed * (0.2 - p.v_blowoff))
    assert f[0] == pytest.approx(-f[6]) and f[2] == 0.0


def test_windowed_modal_simulation_agrees_with_lsim() -> None:
    """Exact FOH by modes, in windows with the state carried over, against scipy's lsim."""
    lin = linear_model(CoachB())
    fs = 1000.0
    n = 3000
    rng = np.random.default_rng(0)
    u = np.cumsum(rng.standard_normal((20, n)), axis=1) * np.r_[[1e-5] * 4, [10.0] * 16][:, None]
    sim = world_b._Modal(lin.a, lin.b, lin.c, lin.d, 1.0 / fs)
    state = sim.steady(u[:, 0])
    parts = []
    for s0 in range(0, n, 1100):  # windows that do not divide n
        y, state = sim.simulate(u[:, s0 : s0 + 1100], state)
        parts.append(y)
    y = np.hstack(parts)
    x0 = np.linalg.solve(lin.a, -lin.b @ u[:, 0])
    _, y_ref, _ = scipy.signal.lsim((lin.a, lin.b, lin.c, lin.d), u.T, np.arange(n) / fs, X0=x0, interp=True)
    assert np.max(np.abs(y - y_ref.T)) <= 1e-6 * np.max(np.abs(y_ref))


def test_waveform_relaxation_agrees_with_a_stiff_ode_solver() -> None:
    """The non-linear model (Hertz contact with loss of contact, blow-off
    dampers, varying sleeper support) integrated by scipy's Radau from the
    same equations of motion, over a 6 mm dip that makes the dampers blow off."""
    p = CoachB()
    lin = linear_model(p)
    fs = 4000.0
    n = int(0.4 * fs)
    t = np.arange(n) / fs
    v = 44.0
    x = v * t[None, :] + p.wheelset_positions_m()[:, None]
    dip = -0.006 * 0.5 * (1 - np.cos(2 * np.pi * np.clip((x - 3.0) / 3.0, 0, 1)))
    kb = 1.0 + 0.3 * np.sin(2 * np.pi * x / 7.0)
    kp = 1.0 + p.pad_modulation * np.cos(2 * np.pi * x / world_b.SLEEPER_SPACING_M)
    res = simulate_vertical(p, dip, kb, kp, fs, tol_n=0.5, max_iter=80)
    assert res.blowoff_share > 0.01  # the test exercises the non-linear damper

    # the same physics as an ODE in the total state, solved by Radau
    nd = lin.static_q.size
    minv_f = lin.b[nd:]  # M^-1 F (per input)
    a_lin = lin.a
    q_s = 2 * p.k_hertz * (lin.v_contact @ lin.static_q)
    d_stat = (q_s / 2 / p.hertz_c) ** (2 / 3)
    pad0, bal0 = lin.v_pad @ lin.static_q, lin.v_ballast @ lin.static_q
    c_lin = 0.5 * (p.c_p_low_speed + p.c_p_high_speed)

    stacked = np.vstack([dip, kb, kp])  # (12, n), linear between samples as the relaxation assumes

    def inputs(tt: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        i = min(tt * fs, n - 1.000001)
        k = int(i)
        row = stacked[:, k] + (i - k) * (stacked[:, k + 1] - stacked[:, k])
        return row[:4], row[4:8], row[8:]

    def rhs(tt: float, s: np.ndarray) -> np.ndarray:
        u, kbt, kpt = inputs(tt)
        q, qd = s[:nd], s[nd:]
        comp = lin.v_contact @ q + u
        q_nl = 2 * p.hertz_c * np.maximum(d_stat + comp, 0.0) ** 1.5
        vrel = lin.v_primary @ qd
        corr = np.concatenate(
            [
                q_nl - (q_s + 2 * p.k_hertz * comp),
                2 * (damper_force(p, vrel) - c_lin * vrel),
                2 * p.k_pad * (kpt - 1.0) * (pad0 + lin.v_pad @ q),
                2 * p.k_ballast * (kbt - 1.0) * (bal0 + lin.v_ballast @ q),
            ]
        )
        return a_lin @ s + np.concatenate([np.zeros(nd), minv_f @ np.concatenate([u, corr])])

    # start from rest on the initial support (the relaxation starts there too)
    s0 = np.zeros(2 * nd)
    for _ in range(200):  # static equilibrium with the initial support, by fixed point
        acc = rhs(0.0, s0)[nd:]
        s0[:nd] += np.linalg.solve(lin.a[nd:, :nd], -acc)
        if np.max(np.abs(acc)) < 1e-9:
            break
    sol = scipy.integrate.solve_ivp(
        rhs, (0.0, t[-1]), s0, method="Radau", t_eval=t, rtol=1e-6, atol=1e-10, jac=a_lin
    )  # the linear part's Jacobian: Newton converges on it, the error control is Radau's own
    assert sol.success
    comp = lin.v_contact @ sol.y[:nd] + dip
    q_ode = 2 * p.hertz_c * np.maximum(d_stat[:, None] + comp, 0.0) ** 1.5
    dyn = q_ode - q_ode[:, :1]
    err = res.q_sum_n - q_ode
    assert np.max(np.abs(err)) < 0.02 * np.max(np.abs(dyn)), np.max(np.abs(err)) / np.max(np.abs(dyn))


def test_non_linear_parts_matter() -> None:
    """World B is not a linear model in disguise: the relaxed forces differ from
    the linearised model's (first iterate) by more than the DAQ's white noise."""
    p = CoachB()
    fs = 1000.0
    n = 8000
    rng = np.random.default_rng(2)
    x = 44.0 * np.arange(n)[None, :] / fs + p.wheelset_positions_m()[:, None]
    u = 1e-3 * np.sin(2 * np.pi * x / 9.0) + 2e-4 * rng.standard_normal((1, n)).cumsum(axis=1) / 30
    kb = 1.0 + 0.25 * np.sin(2 * np.pi * x / 3.1)
    kp = np.ones_like(x)
    nonlin = simulate_vertical(p, u, kb, kp, fs)
    linear = simulate_vertical(p, u, np.ones_like(kb), kp, fs, max_iter=1)
    assert nonlin.iterations > 3
    assert np.std(nonlin.q_sum_n - linear.q_sum_n) > 2 * 450.0  # N, vs 0.45 kN noise per channel


def test_world_b_shares_the_track_not_the_physics() -> None:
    """Same config and seed: the same rails (the reference agrees), other forces."""
    cfg = replace(FAST, n_defects=1)
    a = synthesise_run(replace(cfg, world="a"))
    b = synthesise_run(cfg)
    assert b.truth["vehicle"]["world"] == "b" and a.truth["vehicle"]["world"] == "a"
    assert b.truth["generator"]["world"] == "b"
    # the optical reference shares the tacho, whose wheel diameter differs: compare on true position
    assert len(b.truth["defects"]) == len(a.truth["defects"])
    assert b.truth["defects"][0]["depth_mm"] == a.truth["defects"][0]["depth_mm"]
    qa, qb = a.forces_true_n["Q_fR"], b.forces_true_n["Q_fR"]
    m = min(qa.size, qb.size)
    assert np.corrcoef(qa[:m], qb[:m])[0, 1] < 0.95
    assert np.mean(qb) > np.mean(qa) * 1.1  # a heavier coach


def test_world_b_deterministic_and_relaxation_converged() -> None:
    one = synthesise_run(FAST)
    two = synthesise_run(FAST)
    for k in one.forces_kn:
        np.testing.assert_array_equal(one.forces_kn[k], two.forces_kn[k])
    relax = one.truth["vehicle"]["relaxation"]
    assert relax["final_change_n"] < 10.0 and relax["iterations_max"] < 40


def test_world_b_wheels_are_out_of_round(monkeypatch) -> None:
    """Flat track, no DAQ errors: the forces carry the wheel's once-per-revolution
    line (a geometric input, at the true wheel's circumference); with round
    wheels (the same run otherwise) it is gone."""
    cfg = replace(FAST, flat_track=True, noise=False, curves=False, length_km=1.0)
    v = 160 / 3.6
    d_true = 0.92 * (
        1 + world_b.draw_daq(True, 1.0, 1.0, np.random.default_rng(0), ("Q",)).wheel_diameter_error
    )
    f1 = v / (np.pi * d_true)

    def wheelset_sum(data) -> np.ndarray:
        return data.forces_true_n["Q_fR"] + data.forces_true_n["Q_fL"]

    out_of_round = wheelset_sum(synthesise_run(cfg))
    orig = world_b.wheel_out_of_round
    monkeypatch.setattr(
        world_b,
        "wheel_out_of_round",
        lambda rng: [dict(w, amp_mm=[0.0, 0.0, 0.0]) for w in orig(rng)],
    )
    diff = out_of_round - wheelset_sum(synthesise_run(cfg))
    assert np.std(diff) > 50.0  # N: the wheels' radius deviation drives the contact force
    f, pxx = scipy.signal.welch(diff - diff.mean(), fs=1000.0, nperseg=8192)
    peak = f[np.argmax(pxx)]
    # the difference is a line at a harmonic (1-3) of the revolution (speed wobbles +/-5 km/h)
    assert min(abs(peak / (h * f1) - 1.0) for h in (1, 2, 3)) < 5.5 / 160, (peak, f1)


def test_world_b_daq_has_its_own_errors() -> None:
    data = synthesise_run(replace(FAST, length_km=1.0))
    e = data.truth["sensor_errors"]
    assert e["line_traction_hz"] == 16.7 and 7.2 <= e["line_wander_hz"] <= 7.8
    q = data.forces_kn["Q_fR"]
    finite = q[np.isfinite(q)]
    steps = np.diff(np.unique(finite))
    assert steps.min() == pytest.approx(e["quantum_kn"], rel=1e-6)  # quantised
    assert np.isnan(q).any() == bool(e["dropouts_s"])


def test_simulate_cli_selects_world_b(tmp_path: Path) -> None:
    import json

    from trackforce.cli import app

    out = tmp_path / "b"
    res = CliRunner().invoke(app, ["simulate", str(out), "--length-km", "0.3", "--world", "b"])
    assert res.exit_code == 0, res.output
    truth = json.loads((out / "truth.json").read_text())
    assert truth["vehicle"]["world"] == "b"
    bad = CliRunner().invoke(app, ["simulate", str(tmp_path / "z"), "--length-km", "0.3", "--world", "z"])
    assert bad.exit_code == 2 and "world" in bad.output
