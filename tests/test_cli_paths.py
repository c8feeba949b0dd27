"""Output paths and reruns, as users get them wrong: exit 2, one line, nothing
left behind, no work lost before the check."""

from __future__ import annotations

from pathlib import Path

import pytest
from typer.testing import CliRunner

from trackforce.cli import app

runner = CliRunner()


def _one_line_2(args: list[str], *words: str) -> None:
    res = runner.invoke(app, args)
    assert res.exit_code == 2, res.output
    lines = [x for x in res.output.splitlines() if x.strip()]
    assert len(lines) == 1 and "Traceback" not in res.output, res.output
    for w in words:
        assert w in lines[0], lines[0]


@pytest.fixture(scope="module")
def estimated(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from conftest import ingested_run

    from samples.simulate import SimConfig

    run = ingested_run(tmp_path_factory, SimConfig(speed_kmh=160.0, length_km=0.6, seed=3), "p")
    assert runner.invoke(app, ["estimate", str(run), "--model", "halfcoach3"]).exit_code == 0
    return run


def test_view_save_into_a_missing_folder_or_onto_a_folder(estimated: Path, tmp_path: Path) -> None:
    _one_line_2(["view", str(estimated), "--save", str(tmp_path / "nodir" / "x.rrd")], "does not exist")
    (tmp_path / "d").mkdir()
    _one_line_2(["view", str(estimated), "--save", str(tmp_path / "d")], "is a folder")
    _one_line_2(["view", str(estimated), "--save", str(tmp_path / "x.txt")], ".rrd")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["d"]


def test_calibrate_checks_its_output_before_fitting(estimated: Path, tmp_path: Path) -> None:
    _one_line_2(["calibrate", str(estimated), "--out", str(tmp_path / "nodir" / "v.toml")], "does not exist")


def test_ingest_into_a_file_is_a_user_error(tmp_path: Path) -> None:
    from samples.simulate import SimConfig, simulate_run

    raw = tmp_path / "raw"
    simulate_run(raw, SimConfig(length_km=0.3, seed=2))
    blocker = tmp_path / "afile"
    blocker.write_text("not a folder")
    _one_line_2(
        ["ingest", str(raw / "recording.csv"), "--map", str(raw / "channels.toml"), "--out", str(blocker)],
        "afile",
    )


def test_simulate_does_not_overwrite_without_force(tmp_path: Path) -> None:
    out = tmp_path / "sim"
    assert runner.invoke(app, ["simulate", str(out), "--length-km", "0.3"]).exit_code == 0
    _one_line_2(
        ["simulate", str(out), "--length-km", "0.3", "--format", "tdms"], "already holds a run", "--force"
    )
    res = runner.invoke(app, ["simulate", str(out), "--length-km", "0.3", "--format", "tdms", "--force"])
    assert res.exit_code == 0, res.output
    assert sorted(p.name for p in out.iterdir()) == [
        "channels.toml",
        "recording.tdms",
        "reference.csv",
        "truth.json",
    ]


def test_params_file_without_model_names_the_model_by_its_keys(estimated: Path, tmp_path: Path) -> None:
    p = tmp_path / "v.toml"
    p.write_text("[params]\nm1 = 2300.0\n")  # halfcoach3's name: no ambiguity
    assert runner.invoke(app, ["estimate", str(estimated), "--params", str(p)]).exit_code == 0
    res = runner.invoke(app, ["report", str(estimated), "--no-figures"])
    assert "halfcoach3" in res.output and "v.toml" in res.output


def test_report_of_a_campaign_with_nothing_estimated(tmp_path: Path) -> None:
    (tmp_path / "camp" / "runs" / "a").mkdir(parents=True)
    _one_line_2(["report", str(tmp_path / "camp")], "no estimated run")
