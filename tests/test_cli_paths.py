"""Output paths and reruns, as users get them wrong: exit 2, one line, nothing
left behind, no work lost before the check."""

from __future__ import annotations

from pathlib import Path

import pytest
from conftest import assert_cli_refuses  # noqa: E402
from typer.testing import CliRunner

from trackforce.cli import app

runner = CliRunner()


@pytest.fixture(scope="module")
def estimated(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from conftest import ingested_run

    from samples.simulate import SimConfig

    run = ingested_run(tmp_path_factory, SimConfig(speed_kmh=160.0, length_km=0.6, seed=3), "p")
    assert runner.invoke(app, ["estimate", str(run), "--model", "halfcoach3"]).exit_code == 0
    return run


def test_view_save_into_a_missing_folder_or_onto_a_folder(estimated: Path, tmp_path: Path) -> None:
    assert_cli_refuses(
        ["view", str(estimated), "--save", str(tmp_path / "nodir" / "x.rrd")], "does not exist"
    )
    (tmp_path / "d").mkdir()
    assert_cli_refuses(["view", str(estimated), "--save", str(tmp_path / "d")], "is a folder")
    assert_cli_refuses(["view", str(estimated), "--save", str(tmp_path / "x.txt")], ".rrd")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["d"]


def test_calibrate_checks_its_output_before_fitting(estimated: Path, tmp_path: Path) -> None:
    assert_cli_refuses(
        ["calibrate", str(estimated), "--out", str(tmp_path / "nodir" / "v.toml")], "does not exist"
    )


def test_ingest_into_a_file_is_a_user_error(tmp_path: Path) -> None:
    from samples.simulate import SimConfig, simulate_run

    raw = tmp_path / "raw"
    simulate_run(raw, SimConfig(length_km=0.3, seed=2))
    blocker = tmp_path / "afile"
    blocker.write_text("not a folder")
    assert_cli_refuses(
        ["ingest", str(raw / "recording.csv"), "--map", str(raw / "channels.toml"), "--out", str(blocker)],
        "afile",
        "--out is a file: give the campaign folder",  # not "afile/runs: Not a directory"
    )


def test_simulate_does_not_overwrite_without_force(tmp_path: Path) -> None:
    out = tmp_path / "sim"
    assert runner.invoke(app, ["simulate", str(out), "--length-km", "0.3"]).exit_code == 0
    assert_cli_refuses(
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
    assert_cli_refuses(["report", str(tmp_path / "camp")], "no estimated run")


def test_several_raw_files_with_one_name_are_refused_before_any_is_written(tmp_path: Path) -> None:
    from samples.simulate import SimConfig, simulate_run

    a, b = tmp_path / "a", tmp_path / "b"
    for d, seed in ((a, 1), (b, 2)):
        simulate_run(d, SimConfig(length_km=0.3, seed=seed))
    camp = tmp_path / "camp"
    args = [
        "ingest",
        str(a / "recording.csv"),
        str(b / "recording.csv"),
        "--map",
        str(a / "channels.toml"),
        "--out",
        str(camp),
    ]
    assert_cli_refuses(args, "run 'recording'", "--run-id")
    assert not camp.exists()


def test_full_disk_on_an_output_exits_3_not_bad_input(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A full disk while writing is the system refusing, not the user's bad
    input: exit 3 (docs/design.md), one line naming the file and the cause."""
    import errno
    import os

    from trackforce.cli import EXIT_REFUSED

    out = tmp_path / "sim"

    def full(*args: object, **kwargs: object) -> None:
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(out / "recording.csv"))

    monkeypatch.setattr("trackforce.stages.simulate.simulate_run", full)
    res = runner.invoke(app, ["simulate", str(out), "--length-km", "0.2"])
    assert EXIT_REFUSED == 3
    assert res.exit_code == 3, res.output
    lines = [x for x in res.output.splitlines() if x.strip()]
    assert len(lines) == 1 and "recording.csv" in lines[0] and "disk is full" in lines[0], res.output
    assert "input is not at fault" in lines[0]
