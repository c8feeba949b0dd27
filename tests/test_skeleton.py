"""The walking skeleton's path, end to end: CSV -> Parquet -> estimate ->
metrics -> Rerun, and its bad inputs."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pyarrow.csv as pacsv
import pyarrow.parquet as pq
import pytest
import scipy.signal as sig
from typer.testing import CliRunner

from estimator.linear import highpass_state_space
from estimator.metrics import compare
from estimator.models.halfcoach3 import HalfCoach3Params, design, literal_state_space
from trackforce.cli import app

runner = CliRunner()


def test_filter_agrees_with_literal_lsim_then_highpass() -> None:
    """The stable-by-construction filter vs lsim of METHOD.md's literal (drifting)
    state space in series with the same 0.1 Hz high-pass: <= 1e-6 relative."""
    p = HalfCoach3Params()
    fs = 1000.0
    A, B, C, D = literal_state_space(p)
    Ah, Bh, Ch, Dh = highpass_state_space(0.1)
    As = np.block([[A, np.zeros((6, 2))], [Bh @ C, Ah]])
    Bs = np.vstack([B, np.zeros((2, 1))])
    Cs = np.hstack([Dh @ C, Ch])
    rng = np.random.default_rng(3)
    t = np.arange(int(10 * fs)) / fs
    # from rest: static weight ramped in, a 3 Hz line, coloured noise
    force = 230e3 * np.clip(t / 0.5, 0, 1) + 5e3 * np.sin(2 * np.pi * 3 * t)
    force += sig.lfilter([1.0], [1.0, -0.9], 2e3 * rng.standard_normal(t.size))
    force -= force[0]
    _, oracle, _ = sig.lsim((As, Bs, Cs, np.zeros((1, 1))), force, t)
    ours = design(p, fs).apply(force, start="rest")
    rel = np.max(np.abs(ours - oracle)) / np.max(np.abs(oracle))
    assert rel < 1e-6, rel


def test_filter_is_stable_on_static_weight() -> None:
    """A constant 230 kN for 10 minutes: the literal integrator would drift by
    kilometres; the combined filter settles to a constant."""
    f = design(HalfCoach3Params(), 200.0)
    y = f.apply(np.full(200 * 600, 230e3), start="rest")
    assert np.all(np.isfinite(y))
    assert abs(y[-1] - y[-2000]) < 1e-9


def test_metrics_by_hand() -> None:
    ref = np.array([1.0, -2.0, 3.0, -1.0, 0.5, 2.0, -3.0, 1.5, -0.5, 0.0, 1.0, -1.0])
    est = np.array([0.5, -1.5, 2.0, -1.5, 0.5, 1.0, -2.0, 2.5, 0.5, 0.0, 1.0, -1.5])
    c = compare(ref, est, step_m=0.25, max_lag_m=0.0)
    d = ref - est
    # by hand: RMSE = sqrt(mean(d^2)); residual = |ref| - |est|
    assert c.rmse_mm == pytest.approx(np.sqrt(np.sum(d * d) / 12))
    assert c.rmse_mm == pytest.approx(np.sqrt(6.0 / 12))
    assert c.mean_abs_residual_mm == pytest.approx(6.0 / 12)
    assert c.r == pytest.approx(np.corrcoef(ref, est)[0, 1])
    assert c.r2 == pytest.approx(c.r**2)
    assert c.lag_m == 0.0


def test_metrics_find_the_lag() -> None:
    x = np.random.default_rng(1).standard_normal(2000)
    est = np.concatenate([np.zeros(8), x[:-8]])  # the estimate lags 8 samples = 2 m
    c = compare(x, est, step_m=0.25, max_lag_m=10.0)
    assert c.lag_m == pytest.approx(2.0)
    assert c.r == pytest.approx(1.0)


def _ingest(sim: Path, campaign: Path, run_id: str = "r1") -> Path:
    result = runner.invoke(
        app,
        [
            "ingest",
            str(sim / "recording.csv"),
            "--map",
            str(sim / "channels.toml"),
            "--out",
            str(campaign),
            "--run-id",
            run_id,
        ],
    )
    assert result.exit_code == 0, result.output
    return campaign / "runs" / run_id


def test_ingest_round_trip_is_exact(sim_csv: Path, tmp_path: Path) -> None:
    run = _ingest(sim_csv, tmp_path / "camp")
    raw = pacsv.read_csv(sim_csv / "recording.csv")
    rec = pq.read_table(run / "recording.parquet")
    assert rec.num_rows == raw.num_rows
    for canon, col in (("Q_fR", "QFR"), ("Q_fL", "QFL"), ("Q_rR", "QRR"), ("Q_rL", "QRL")):
        np.testing.assert_array_equal(rec.column(canon).to_numpy(), raw.column(col).to_numpy() * 1e3)
        assert rec.schema.field(canon).metadata[b"unit"] == b"N"
    np.testing.assert_array_equal(rec.column("speed").to_numpy(), raw.column("V").to_numpy() * (1 / 3.6))
    np.testing.assert_array_equal(rec.column("tacho").to_numpy(), raw.column("PULSES").to_numpy())
    np.testing.assert_array_equal(
        rec.column("time_ns").to_numpy(), np.rint(raw.column("Time").to_numpy() * 1e9).astype(np.int64)
    )
    # the unmapped channel is kept untouched, GNSS has its own table at its own rate
    assert "TEMP" in rec.column_names
    gnss = pq.read_table(run / "gnss.parquet")
    gt = raw.column("GPS_Time").to_numpy()
    assert gnss.num_rows == int(np.isfinite(gt).sum())
    np.testing.assert_array_equal(
        gnss.column("lat").to_numpy(), raw.column("LAT").to_numpy()[np.isfinite(gt)]
    )
    meta = json.loads((run / "run.json").read_text())
    assert meta["sources"][0]["sha256"]
    assert b"trackforce.provenance" in rec.schema.metadata
    # idempotent: the same source again is a no-op that says so
    again = runner.invoke(
        app,
        [
            "ingest",
            str(sim_csv / "recording.csv"),
            "--map",
            str(sim_csv / "channels.toml"),
            "--out",
            str(tmp_path / "camp"),
            "--run-id",
            "r1",
        ],
    )
    assert again.exit_code == 0 and "already ingested" in again.output


def test_estimate_report_view(sim_csv: Path, tmp_path: Path) -> None:
    run = _ingest(sim_csv, tmp_path / "camp")
    for args in (
        ["estimate", str(run), "--model", "halfcoach3"],
        ["report", str(run)],
        ["view", str(run), "--save", str(tmp_path / "r.rrd")],
    ):
        result = runner.invoke(app, args)
        assert result.exit_code == 0, result.output
    metrics = json.loads((run / "metrics.json").read_text())
    for key in (
        "band",
        "r",
        "r2",
        "rmse_mm",
        "mean_abs_residual_mm",
        "lag_m",
        "speed_kmh_mean",
        "length_m",
        "model",
        "params",
    ):
        assert key in metrics
    assert metrics["band"] == "D1" and metrics["model"] == "halfcoach3"
    assert 0.3 < metrics["r"] <= 1.0  # seed-mode 3-DOF on a richer simulator: correlated, not perfect
    assert abs(metrics["lag_m"]) <= 10.0
    assert (run / "figures" / "profile.png").stat().st_size > 10_000

    from rerun.chunk import RrdReader

    profile = pq.read_table(run / "profile.parquet")
    rows: dict[str, int] = {}
    for chunk in RrdReader(tmp_path / "r.rrd").stream():
        if not chunk.is_static:
            assert "chainage_mm" in chunk.timeline_names
            rows[chunk.entity_path] = rows.get(chunk.entity_path, 0) + chunk.num_rows
    for entity in ("/profile/measured", "/profile/estimated", "/residual"):
        assert rows[entity] == profile.num_rows


def _bad_case(
    tmp_path: Path, sim: Path, *, csv_text: str | None = None, map_edit: tuple[str, str] | None = None
) -> tuple[int, str, Path]:
    work = tmp_path / "in"
    work.mkdir()
    raw = work / "recording.csv"
    raw.write_text(csv_text if csv_text is not None else (sim / "recording.csv").read_text())
    text = (sim / "channels.toml").read_text()
    if map_edit:
        assert map_edit[0] in text
        text = text.replace(map_edit[0], map_edit[1])
    (work / "channels.toml").write_text(text)
    (work / "reference.csv").write_text((sim / "reference.csv").read_text())
    campaign = tmp_path / "camp"
    result = runner.invoke(
        app,
        ["ingest", str(raw), "--map", str(work / "channels.toml"), "--out", str(campaign), "--run-id", "bad"],
    )
    return result.exit_code, result.output, campaign


def _head(sim: Path, n: int) -> list[str]:
    with (sim / "recording.csv").open() as f:
        return [next(f) for _ in range(n)]


@pytest.mark.parametrize(
    "case, expect",
    [
        ("missing_column", ["QFR_X", "Q_fR", "not found"]),
        ("unknown_unit", ["channels.toml", "Q_fR", "unknown unit 'kNm'"]),
        ("non_monotonic", ["recording.csv", "non-monotonic timestamp at sample 50"]),
        ("empty", ["recording.csv", "empty"]),
    ],
)
def test_bad_input_exits_2_with_one_line_and_no_output(
    case: str, expect: list[str], sim_csv: Path, tmp_path: Path
) -> None:
    kwargs: dict = {}
    if case == "missing_column":
        kwargs["map_edit"] = ('column = "QFR"', 'column = "QFR_X"')
    elif case == "unknown_unit":
        kwargs["map_edit"] = (
            'Q_fR = { column = "QFR", unit = "kN" }',
            'Q_fR = { column = "QFR", unit = "kNm" }',
        )
    elif case == "non_monotonic":
        lines = _head(sim_csv, 200)
        lines[51], lines[50] = lines[50], lines[51]  # data rows 49 and 50 swapped
        kwargs["csv_text"] = "".join(lines)
    elif case == "empty":
        kwargs["csv_text"] = ""
    code, output, campaign = _bad_case(tmp_path, sim_csv, **kwargs)
    assert code == 2, output
    lines = [line for line in output.splitlines() if line.strip()]
    assert len(lines) == 1, output
    assert "Traceback" not in output
    for word in expect:
        assert word in lines[0], lines[0]
    assert not campaign.exists()


def test_help_lists_every_design_command() -> None:
    result = runner.invoke(app, ["--help"])
    assert result.exit_code == 0
    for command in ("simulate", "ingest", "estimate", "calibrate", "report", "view", "export", "run", "demo"):
        assert command in result.output


@pytest.mark.parametrize(
    "command, words",
    [
        ("simulate", ["mean train speed [km/h]", "run length [km]"]),
        ("estimate", ["chunk length for --streaming [s]"]),
        ("ingest", ["[source] format and time", "[reference]"]),
    ],
)
def test_help_keeps_units_and_map_tables_in_brackets(command: str, words: list[str]) -> None:
    """Help text is plain (no Rich markup), so "[km/h]" and "[source]" are
    shown, not taken for style tags and dropped."""
    result = runner.invoke(app, [command, "--help"], terminal_width=200)
    assert result.exit_code == 0, result.output
    text = " ".join(result.output.split())
    for w in words:
        assert w in text, (w, text)
