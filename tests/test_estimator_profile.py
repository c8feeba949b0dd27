"""The distance-domain chain: streaming = causal batch, masks, bad input via the CLI."""

from __future__ import annotations

import json
import shutil
from dataclasses import replace
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
from conftest import assert_cli_refuses, ingested_run  # noqa: E402
from typer.testing import CliRunner

from estimator.batch import estimate_profile
from estimator.metrics import aligned, compare
from estimator.models.coach10 import Coach10Params
from estimator.models.halfcoach3 import HalfCoach3Params
from estimator.models.halfcoach5 import HalfCoach5Params
from estimator.profile import EstimateConfig, Geometry, causal_delay_m
from estimator.streaming import StreamingEstimator
from samples.simulate import SimConfig, simulate_run
from trackforce.cli import app

runner = CliRunner()


@pytest.fixture(scope="module")
def sim_stop(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """1.5 km at 120 km/h with a standstill, ingested: CAMPAIGN/runs/s."""
    return ingested_run(tmp_path_factory, SimConfig(speed_kmh=120.0, length_km=1.5, seed=11, stop=True), "s")


def _synthetic(n: int = 40_000, fs: float = 1000.0, seed: int = 0):
    rng = np.random.default_rng(seed)
    t = (np.arange(n) * (1e9 / fs)).astype(np.int64)
    v = 30.0 + 5.0 * np.sin(np.arange(n) / fs / 7.0)
    d = np.cumsum(v) / fs
    f = 55e3 + 3e3 * rng.standard_normal((4, n)).cumsum(axis=1) / 30.0
    f[:, 12_000:12_030] = np.nan  # a dropout
    return t, f, d, v


def _cuts(n: int, chunking: str) -> np.ndarray:
    """Chunk boundaries: one chunk, fixed sizes, or random ones."""
    if chunking == "one":
        return np.zeros(0, np.int64)
    if chunking == "random":
        return np.sort(np.random.default_rng(5).choice(np.arange(1, n), 60, replace=False))
    return np.arange(int(chunking), n, int(chunking))


@pytest.mark.parametrize(
    "model, params",
    [
        ("halfcoach5", HalfCoach5Params()),
        ("halfcoach3", HalfCoach3Params()),
        ("coach10", Coach10Params()),
    ],
)
@pytest.mark.parametrize("direction", ["increasing", "decreasing"])
@pytest.mark.parametrize("chunking", ["one", "37", "1000", "random"])
def test_streaming_equals_causal_batch(model: str, params, direction: str, chunking: str) -> None:
    """The streaming estimator, fed in chunks, gives the causal batch estimate
    (``estimate_profile(causal=True)``: forward-only filters over the whole
    record, no carried state, computed independently of the streaming class)."""
    t, f, d, v = _synthetic()
    geo = Geometry(1000.0, direction, 9.5)
    cfg = EstimateConfig(model=model, line_hz=8.0, wheel_circumference_m=2.89, notches=True)
    for speed in (v, None):  # the speed channel, or the speed derived from distance
        batch = estimate_profile(t, f, d, speed, params, geo, cfg, causal=True)
        st = StreamingEstimator(params, geo, cfg, 1000.0)
        cuts = _cuts(t.size, chunking)
        chunks = [
            st.push(t[a:b], f[:, a:b], d[a:b], None if speed is None else speed[a:b])
            for a, b in zip(np.r_[0, cuts], np.r_[cuts, t.size], strict=True)
        ]
        chunks.append(st.finish())
        s = st.assemble(chunks)
        np.testing.assert_array_equal(s.chainage_m, batch.chainage_m)
        np.testing.assert_array_equal(s.valid, batch.valid)
        ok = batch.valid
        assert ok.mean() > 0.8 and not ok[batch.speed_mps < cfg.min_speed_mps].any()
        scale = np.nanmax(np.abs(batch.estimate_mm))
        assert scale > 0.1  # mm: a real profile, not a flat line
        assert np.max(np.abs(s.estimate_mm[ok] - batch.estimate_mm[ok])) <= 1e-9 * scale
        np.testing.assert_allclose(s.speed_mps, batch.speed_mps, rtol=1e-9, atol=1e-9)
        np.testing.assert_array_equal(s.time_ns, batch.time_ns)
        assert s.delay_m == pytest.approx(batch.delay_m, rel=1e-9)
        assert np.all(np.diff(s.chainage_m) > 0)


@pytest.mark.parametrize("direction", ["increasing", "decreasing"])
def test_streaming_delay_is_the_measured_alignment_with_zero_phase(direction: str) -> None:
    """delay_m is the shift that lines the streaming estimate up with the
    zero-phase batch estimate of the same run (not an assumed group delay)."""
    t, f, d, v = _synthetic(n=120_000, seed=3)
    geo = Geometry(1000.0, direction, 9.5)
    cfg = EstimateConfig(model="halfcoach5", line_hz=None, model_rate_hz=None)
    st = StreamingEstimator(HalfCoach5Params(), geo, cfg, 1000.0)
    chunks = [
        st.push(t[a : a + 700], f[:, a : a + 700], d[a : a + 700], v[a : a + 700])
        for a in range(0, t.size, 700)
    ]
    chunks.append(st.finish())
    stream = st.assemble(chunks)
    zero = estimate_profile(t, f, d, v, HalfCoach5Params(), geo, cfg)
    # both on the common chainage grid
    common = np.intersect1d(np.round(zero.chainage_m, 3), np.round(stream.chainage_m, 3))
    pick = lambda p: p.estimate_mm[np.isin(np.round(p.chainage_m, 3), common)]  # noqa: E731
    zero = replace(zero, chainage_m=common, estimate_mm=pick(zero))
    stream = replace(stream, chainage_m=common, estimate_mm=pick(stream))
    sign = 1.0 if direction == "increasing" else -1.0
    lag = compare(zero.estimate_mm, stream.estimate_mm, cfg.step_m, max_lag_m=cfg.band.wavelengths_m[1]).lag_m
    assert sign * lag == pytest.approx(stream.delay_m, abs=cfg.step_m)
    # shifted by its delay, the streaming estimate is closer to the zero-phase one than unshifted
    shifted = aligned(stream.chainage_m, stream.estimate_mm, sign * stream.delay_m)
    ok = np.isfinite(shifted) & np.isfinite(zero.estimate_mm)
    r_at = np.corrcoef(shifted[ok], zero.estimate_mm[ok])[0, 1]
    ok0 = np.isfinite(stream.estimate_mm) & np.isfinite(zero.estimate_mm)
    assert r_at > np.corrcoef(stream.estimate_mm[ok0], zero.estimate_mm[ok0])[0, 1]


def test_streaming_tracks_a_line_that_appears_late() -> None:
    """The ~8 Hz line is detected all along the stream, not from its first minute only."""
    n = 240_000
    t, f, d, v = _synthetic(n=n, seed=4)
    tt = np.arange(n) / 1000.0
    f = f + np.where(tt > 120.0, 4e3 * np.sin(2 * np.pi * 7.4 * tt), 0.0)[None, :]
    cfg = EstimateConfig(model="halfcoach5", line_hz="auto", notches=True)
    st = StreamingEstimator(HalfCoach5Params(), Geometry(), cfg, 1000.0)
    for a in range(0, n, 1000):
        st.push(t[a : a + 1000], f[:, a : a + 1000], d[a : a + 1000], v[a : a + 1000])
    assert st.line_hz == pytest.approx(7.4, abs=0.05)
    assert st.line_history and st.line_history[0][0] > 120.0


def test_constant_force_gives_flat_profile() -> None:
    t = np.arange(20_000) * 1_000_000
    f = np.full((4, t.size), 50e3)
    for causal in (False, True):
        p = estimate_profile(
            t,
            f,
            40.0 * t / 1e9,
            None,
            HalfCoach5Params(),
            Geometry(),
            EstimateConfig(model="halfcoach5"),
            causal=causal,
        )
        assert np.nanmax(np.abs(p.estimate_mm)) < 1e-6


def test_standstill_is_masked_and_in_metrics(sim_stop: Path, tmp_path: Path) -> None:
    assert runner.invoke(app, ["estimate", str(sim_stop)]).exit_code == 0
    res = runner.invoke(app, ["report", str(sim_stop), "--no-figures"])
    assert res.exit_code == 0, res.output
    m = json.loads((sim_stop / "metrics.json").read_text())
    t = pq.read_table(sim_stop / "profile.parquet")
    valid = t.column("valid").to_numpy(zero_copy_only=False)
    speed = t.column("speed_mps").to_numpy()
    assert not valid[speed < EstimateConfig().min_speed_mps].any()  # below the model's band: masked
    assert 0 < m["masked_share"] < 0.5 and m["masked_share"] == pytest.approx(1 - valid.mean())
    assert (
        m["model"] == "coach10" and m["r"] > 0.85
    )  # measured 0.866 with the mask at 45 km/h (batch, seed 11: 30 % of 1.5 km masked; 0.870 at 30 km/h)


def test_streaming_cli_reports_delay(sim_stop: Path) -> None:
    res = runner.invoke(
        app, ["estimate", str(sim_stop), "--streaming", "--lookahead", "0", "--chunk-s", "0.5"]
    )
    assert res.exit_code == 0, res.output
    assert runner.invoke(app, ["report", str(sim_stop), "--no-figures"]).exit_code == 0
    m = json.loads((sim_stop / "metrics.json").read_text())
    # the delay the CLI reports is the one measured by the batch causal path on the same run
    from trackforce.stages.common import load_inputs
    from trackforce.vehicle import load_vehicle

    _, x = load_inputs(sim_stop)
    name, params = load_vehicle(None, None)
    causal = estimate_profile(
        x.time_ns,
        x.forces_n,
        x.distance_m,
        x.speed_mps,
        params,
        x.geometry,
        EstimateConfig(model=name, wheel_circumference_m=x.circumference_m),
        causal=True,
    )
    assert m["streaming"] is True and m["delay_m"] == pytest.approx(causal.delay_m, abs=1e-9)
    assert abs(m["delay_m"] - causal_delay_m(EstimateConfig())) > 0.5  # measured, not the nominal group delay
    # causal (two-pass band-pass), short dropouts filled, restarted after the stop:
    # measured 0.868 (batch: 0.866; one pass, every dropout held and masked: 0.861)
    assert m["r"] > 0.85


def test_run_without_reference_still_estimates(sim_stop: Path, tmp_path: Path) -> None:
    run = tmp_path / "noref"
    shutil.copytree(sim_stop, run)
    (run / "reference.parquet").unlink()
    for f in ("profile.parquet", "metrics.json"):
        (run / f).unlink(missing_ok=True)
    assert runner.invoke(app, ["estimate", str(run)]).exit_code == 0
    assert runner.invoke(app, ["report", str(run)]).exit_code == 0
    m = json.loads((run / "metrics.json").read_text())
    assert m["has_reference"] is False and m["r"] is None and "no reference" in m["note"]
    assert_cli_refuses(["calibrate", str(run), "--out", str(tmp_path / "v.toml")], "reference")
    assert not (tmp_path / "v.toml").exists()


@pytest.mark.parametrize(
    "toml, words",
    [
        ('model = "halfcoach3"\n[params]\nm1 = -2300.0\n', ["m1", "not physical"]),
        ('model = "halfcoach5"\n[params]\nk_p = 0\n', ["k_p", "not physical"]),
        ("[params]\nm9 = 1.0\n", ["unknown parameter", "m9"]),
        # a channel map given for --params, an empty file: not the defaults, silently
        (
            '[source]\nformat = "csv"\n[channels]\nQ_fR = { column = "Q" }\n',
            ["no vehicle parameters", "channel map?"],
        ),
        ("", ["no vehicle parameters", "[params]"]),
    ],
)
def test_non_physical_params_refused(sim_stop: Path, tmp_path: Path, toml: str, words: list[str]) -> None:
    p = tmp_path / "v.toml"
    p.write_text(toml)
    assert_cli_refuses(["estimate", str(sim_stop), "--params", str(p)], str(p), *words)


def test_unknown_model_or_band_refused(sim_stop: Path) -> None:
    """--model and --band are closed choices: a usage error (exit 2) naming the
    value and the choices, no traceback, nothing written."""
    out = sim_stop / "profile.parquet"
    before = out.stat().st_mtime_ns if out.exists() else None
    for option, value, choice in (("--model", "magic", "halfcoach3"), ("--band", "D9", "d1")):
        res = runner.invoke(app, ["estimate", str(sim_stop), option, value])
        assert res.exit_code == 2, res.output
        assert "Traceback" not in res.output and value in res.output and choice in res.output, res.output
    assert (out.stat().st_mtime_ns if out.exists() else None) == before


def _ingest_edited(tmp_path: Path, edit, length_km: float = 0.3) -> Path:
    raw = tmp_path / "raw"
    simulate_run(raw, SimConfig(speed_kmh=120.0, length_km=length_km, seed=2))
    cmap = raw / "channels.toml"
    cmap.write_text(edit(cmap.read_text()))
    res = runner.invoke(
        app,
        [
            "ingest",
            str(raw / "recording.csv"),
            "--map",
            str(cmap),
            "--out",
            str(tmp_path / "c"),
            "--run-id",
            "x",
            "--quiet",
        ],
    )
    assert res.exit_code == 0, res.output
    return tmp_path / "c" / "runs" / "x"


def test_run_without_odometry_and_speed_refused(tmp_path: Path) -> None:
    def drop(text: str) -> str:
        return "\n".join(x for x in text.splitlines() if not x.startswith(("tacho =", "speed =")))

    run = _ingest_edited(tmp_path, drop)
    assert_cli_refuses(["estimate", str(run)], "no odometry", "tacho", "speed")
    assert not (run / "profile.parquet").exists()


def test_speed_only_odometry_warns(tmp_path: Path) -> None:
    run = _ingest_edited(
        tmp_path, lambda s: "\n".join(x for x in s.splitlines() if not x.startswith("tacho ="))
    )
    with pytest.warns(UserWarning, match="integrated from speed"):
        from trackforce.stages.estimate import estimate_run

        estimate_run(run)
    assert json.loads(json.dumps(pq.read_schema(run / "profile.parquet").metadata is not None))


def test_short_run_refused(tmp_path: Path) -> None:
    raw = tmp_path / "raw"
    simulate_run(raw, SimConfig(speed_kmh=120.0, length_km=0.06, seed=2))
    res = runner.invoke(
        app,
        [
            "ingest",
            str(raw / "recording.csv"),
            "--map",
            str(raw / "channels.toml"),
            "--out",
            str(tmp_path / "c"),
            "--run-id",
            "x",
            "--quiet",
        ],
    )
    assert res.exit_code == 0
    assert_cli_refuses(["estimate", str(tmp_path / "c" / "runs" / "x")], "too short", "D1")


def test_batch_direction_only_maps_chainage() -> None:
    t, f, d, v = _synthetic()
    cfg = EstimateConfig(model="halfcoach5")
    inc = estimate_profile(t, f, d, v, HalfCoach5Params(), Geometry(1000.0, "increasing", 9.5), cfg)
    dec = estimate_profile(t, f, d, v, HalfCoach5Params(), Geometry(1000.0, "decreasing", 9.5), cfg)
    assert np.all(np.diff(inc.chainage_m) > 0) and np.all(np.diff(dec.chainage_m) > 0)
    np.testing.assert_allclose(dec.chainage_m[::-1] - 1000.0, 1000.0 - inc.chainage_m)
    np.testing.assert_array_equal(dec.valid[::-1], inc.valid)
    np.testing.assert_allclose(dec.estimate_mm[::-1], inc.estimate_mm, rtol=0, atol=1e-12)


def test_odometer_channel_is_used(tmp_path: Path) -> None:
    """A DAQ with an odometer [m] instead of a tachometer: same estimate, no notch wavelength."""
    raw = tmp_path / "raw"
    simulate_run(raw, SimConfig(speed_kmh=120.0, length_km=0.5, seed=2))
    lines = (raw / "recording.csv").read_text().splitlines()
    head = lines[0].split(",")
    k = head.index("PULSES")
    out = [",".join([*head, "ODO"])]
    for row in lines[1:]:
        cells = row.split(",")
        out.append(",".join([*cells, f"{int(cells[k]) * np.pi * 0.92 / 100:.4f}"]))
    (raw / "recording.csv").write_text("\n".join(out) + "\n")
    cmap = raw / "channels.toml"
    text = "\n".join(
        'odometer = { column = "ODO", unit = "m" }' if x.startswith("tacho =") else x
        for x in cmap.read_text().splitlines()
    )
    cmap.write_text(text)
    res = runner.invoke(
        app,
        [
            "ingest",
            str(raw / "recording.csv"),
            "--map",
            str(cmap),
            "--out",
            str(tmp_path / "c"),
            "--run-id",
            "o",
            "--quiet",
        ],
    )
    assert res.exit_code == 0, res.output
    run = tmp_path / "c" / "runs" / "o"
    assert runner.invoke(app, ["estimate", str(run), "--model", "halfcoach5"]).exit_code == 0
    prov = json.loads(pq.read_schema(run / "profile.parquet").metadata[b"trackforce.provenance"])
    est = next(s for s in reversed(prov) if s["step"] == "estimate")["parameters"]
    assert est["odometry"] == "odometer" and est["wheel_circumference_m"] is None
    assert runner.invoke(app, ["report", str(run), "--no-figures"]).exit_code == 0
    assert json.loads((run / "metrics.json").read_text())["r"] > 0.83  # measured 0.850 (halfcoach5)
