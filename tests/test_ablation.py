"""World B's ablation switches (samples/world_b.py ABLATIONS, SimConfig.ablate) and the
ablation study's pieces (samples/ablation.py): the default is world B as it was, bit
for bit; each switch changes its feature; all of them off on a flat track leave
nothing to excite the coach."""

from __future__ import annotations

import hashlib
import json
from dataclasses import replace

import numpy as np
import pytest

from samples import ablation, world_b
from samples.simulate import SimConfig, synthesise_run
from samples.world_b import SWITCHES, CoachB, damper_force, linear_model
from schemas.errors import ConfigError

TINY = SimConfig(length_km=0.06, seed=7, world="b", speed_kmh=120.0)
CHANNELS = ("Q_fR", "Q_fL", "Q_rR", "Q_rL")
#: TINY's arrays and truth.json on main at b235045, before the switches existed
ARRAYS_SHA256_B235045 = "c4ea398c191805f49a16ba6cfa39ec0d388b4c70246f5fb88237d0f6aa5cacb7"
TRUTH_SHA256_B235045 = "1ecaf17a60bff31af6cf3ef9f9a5263fe2c2e0136359815b9df4431e854a2577"


def _arrays_sha256(d) -> str:
    h = hashlib.sha256()
    for k in CHANNELS:
        h.update(np.ascontiguousarray(d.forces_kn[k]).tobytes())
        h.update(np.ascontiguousarray(d.forces_true_n[k]).tobytes())
    for a in (d.v_kmh, d.pulses, d.ref_left_mm):
        h.update(np.ascontiguousarray(a).tobytes())
    return h.hexdigest()


@pytest.fixture(scope="module")
def tiny():
    return synthesise_run(TINY)


def test_no_switch_is_world_b_as_it_was_bit_for_bit(tiny) -> None:
    """The same seed gives the same bytes (forces measured and true, speed, tacho,
    reference, truth.json) as before the switches: hashes taken on b235045 on this
    project's machine."""
    assert TINY.ablate == ()
    assert _arrays_sha256(tiny) == ARRAYS_SHA256_B235045
    truth = json.dumps(tiny.truth, indent=1) + "\n"
    assert hashlib.sha256(truth.encode()).hexdigest() == TRUTH_SHA256_B235045
    assert "ablate" not in tiny.truth["config"] and "ablated" not in tiny.truth["vehicle"]


@pytest.mark.slow  # a simulation per switch (~1.5 s each on an idle core)
@pytest.mark.parametrize("name", sorted(SWITCHES))
def test_each_switch_changes_its_part_and_says_so(tiny, name: str) -> None:
    d = synthesise_run(replace(TINY, ablate=(name,)))
    force = max(float(np.nanmax(np.abs(d.forces_kn[k] - tiny.forces_kn[k]))) for k in CHANNELS)
    if name == "daq":  # the tacho wheel's error goes too: another odometer length
        assert force > 1e-3
    else:
        ref = float(np.max(np.abs(d.ref_left_mm - tiny.ref_left_mm)))
        speed = float(np.max(np.abs(d.v_kmh - tiny.v_kmh)))
        # what the switch touches moves (forces [kN], reference [mm], speed [km/h]), the rest not
        touched = {"reference": 1, "radar": 2}.get(name, 0)
        moved = (force, ref, speed)
        assert moved[touched] > 1e-3
        assert all(m == 0.0 for i, m in enumerate(moved) if i != touched)
    assert d.truth["config"]["ablate"] == (name,)
    assert d.truth["vehicle"]["ablated"] == {name: SWITCHES[name]}
    # the other random streams are untouched: the speed plan is the same
    assert d.truth["speed"]["per_second"]["v_kmh"] == tiny.truth["speed"]["per_second"]["v_kmh"]


def test_ideal_daq_records_the_true_forces(tiny) -> None:
    d = synthesise_run(replace(TINY, ablate=("daq",)))
    for k in CHANNELS:
        np.testing.assert_array_equal(d.forces_kn[k], d.forces_true_n[k] / 1e3)
    assert not d.truth["sensor_errors"]["enabled"]
    assert tiny.truth["sensor_errors"]["enabled"]


def test_every_feature_off_on_a_flat_track_leaves_the_static_load_only() -> None:
    """Round wheels, uniform support, no DAQ, flat and straight: nothing excites the
    coach; the out-of-round wheels alone back on do."""
    flat = replace(TINY, flat_track=True, curves=False, ablate=ablation.variant_ablate("all"))
    d = synthesise_run(flat)
    q = d.forces_true_n["Q_fR"]
    assert np.ptp(q) < 1e-6 * np.mean(q)
    d = synthesise_run(replace(flat, ablate=ablation.variant_ablate("all+oor")))
    assert np.ptp(d.forces_true_n["Q_fR"]) > 1e3  # N: the wheels' radius harmonics


def test_linear_dampers_and_rigid_carbody_and_plain_air_springs() -> None:
    p = CoachB()
    lin_p = replace(p, c_p_high_speed=p.c_p_low_speed)  # the "dampers" switch
    v = np.linspace(-0.3, 0.3, 13)
    np.testing.assert_allclose(damper_force(lin_p, v), p.c_p_low_speed * v, rtol=1e-12, atol=1e-9)
    full = linear_model(p)
    rigid = linear_model(p, frozenset({"bending"}))
    i = full.dof.index("qcb")
    n = len(full.dof)
    k_full, k_rigid = -full.a[n:, :n] * full.m_diag[:, None], -rigid.a[n:, :n] * rigid.m_diag[:, None]
    assert np.count_nonzero(np.abs(k_full[i]) > 1.0) > 1  # coupled to the bogies through the seats
    assert (
        np.count_nonzero(np.abs(k_rigid[i]) > 1.0) == 1 and np.count_nonzero(np.abs(k_rigid[:, i]) > 1.0) == 1
    )
    # the plain air spring: the Zener's complex stiffness at RESERVOIR_EQUIVALENT_HZ
    w = 2 * np.pi * world_b.RESERVOIR_EQUIVALENT_HZ
    zener = p.k_a + 1j * w * p.c_s + p.k_r * 1j * w * p.c_r / (p.k_r + 1j * w * p.c_r)
    plain = linear_model(p, frozenset({"reservoir"}))
    zb1 = full.dof.index("zb1")
    k_zb = -plain.a[n + zb1, zb1] * plain.m_diag[zb1] - 2 * (2 * p.k_p)  # the air spring, less the primaries
    c_zb = (
        -plain.a[n + zb1, n + zb1] * plain.m_diag[zb1] - 2 * (2 * p.c_p_low_speed + 2 * p.c_p_high_speed) / 2
    )
    assert k_zb == pytest.approx(2 * zener.real, rel=1e-9)
    assert c_zb == pytest.approx(2 * zener.imag / w, rel=1e-9)


def test_bad_switches_are_config_errors() -> None:
    with pytest.raises(ConfigError, match="unknown world B ablation.*'springs'"):
        replace(TINY, ablate=("springs",)).validate()
    with pytest.raises(ConfigError, match="world B's"):
        replace(TINY, world="a", ablate=("oor",)).validate()
    with pytest.raises(SystemExit, match="variant 'dampers'"):
        ablation.variant_ablate("dampers")


def test_variant_runs_keep_the_campaign_seeds() -> None:
    from samples.accuracy import plan
    from samples.speed_sweep import sweep_runs

    runs = ablation.variant_runs("-hertz", "dev")
    assert [r.run_id for r in runs] == ["b-cal160", "b-v100", "b-v200", "b-s60"]
    assert all(r.ablate == ("hertz",) for r in runs)
    camp = {r.run_id: r for r in plan("b", "dev", True)} | {
        r.run_id: r for r in sweep_runs("b", "dev", True, (60.0,))
    }
    assert all(replace(r, ablate=()) == camp[r.run_id] for r in runs)


def test_gain_reads_an_under_read_per_band() -> None:
    """An estimate at half the reference below 2 Hz and equal above reads 2 and 1."""
    x = np.arange(0, 6000, 0.25)
    v = np.full(x.size, 25.0)  # m/s: 10 m is 2.5 Hz, 20 m 1.25 Hz, 5 m 5 Hz
    long_, short = np.sin(2 * np.pi * x / 20.0), np.sin(2 * np.pi * x / 5.0)
    g = ablation.gain_by_band(x, 0.5 * long_ + short, long_ + short, v, np.ones(x.size, bool))
    assert g[2] == pytest.approx(2.0, rel=1e-3) and g[3] == pytest.approx(1.0, rel=1e-3)
    assert g[5] is None  # 10-15 Hz at 25 m/s is 1.7-2.5 m: shorter than the wavelengths read
