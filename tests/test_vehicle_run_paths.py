"""VEHICLE.toml names its calibration runs so that they are found from any working
folder and after the campaign is moved: ``report`` marks the run the parameters were
fitted on "(calibration)" wherever it runs, and only that run."""

from __future__ import annotations

import json
import shutil
import tomllib
from pathlib import Path

import pytest
from typer.testing import CliRunner

from trackforce.cli import app
from trackforce.vehicle import calibrated_on, calibration_run_dirs


def _ok(*args: str) -> str:
    res = CliRunner().invoke(app, list(args))
    assert res.exit_code == 0, res.output
    return res.output


def _marked(run: Path) -> bool:
    _ok("report", str(run), "--no-figures")
    return bool(json.loads((run / "metrics.json").read_text())["calibration_run"])


def test_calibration_runs_are_found_from_another_folder_and_after_a_move(
    campaign: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    camp = tmp_path / "camp"
    shutil.copytree(campaign, camp)
    (camp / "calibration").mkdir()
    # calibrate run from the campaign folder with relative paths, as a user types them
    monkeypatch.chdir(camp)
    _ok("calibrate", "runs/a160", "--model", "halfcoach3", "--out", "calibration/VEHICLE.toml")
    vehicle = camp / "calibration" / "VEHICLE.toml"
    cal = tomllib.loads(vehicle.read_text())["calibration"]
    assert cal["runs"] == [str((camp / "runs" / "a160").resolve())]
    assert cal["runs_relative"] == ["../runs/a160"]
    assert len(cal["run_sources_sha256"]) == 1 and len(cal["run_sources_sha256"][0][0]) == 64
    assert isinstance(cal["warnings"], list)  # calibrate's own, for the report (test_calibration_notes_*)

    # estimate and report from another folder, with relative paths again
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    monkeypatch.chdir(elsewhere)
    for rid in ("a160", "b120"):
        _ok("estimate", f"../camp/runs/{rid}", "--params", "../camp/calibration/VEHICLE.toml")
    assert _marked(camp / "runs" / "a160") and not _marked(camp / "runs" / "b120")

    # the campaign moved (its old place gone) and copied: each copy finds its own runs
    moved = tmp_path / "archive" / "camp-2026"
    moved.parent.mkdir()
    camp.rename(moved)
    copy = tmp_path / "copy"
    shutil.copytree(moved, copy)
    for root in (moved, copy):
        v = root / "calibration" / "VEHICLE.toml"
        assert calibration_run_dirs(v) == [root / "runs" / "a160"]
        # the profiles estimated before the move keep their mark; estimated again here too
        assert _marked(root / "runs" / "a160") and not _marked(root / "runs" / "b120")
        for rid in ("a160", "b120"):
            _ok("estimate", str(root / "runs" / rid), "--params", str(v))
        assert _marked(root / "runs" / "a160") and not _marked(root / "runs" / "b120")

    # a run folder moved away from its VEHICLE.toml is still known by its recording
    alone = tmp_path / "alone" / "a160"
    shutil.copytree(copy / "runs" / "a160", alone)
    shutil.rmtree(copy / "runs" / "a160")
    assert calibration_run_dirs(copy / "calibration" / "VEHICLE.toml") == [None]
    assert calibrated_on(copy / "calibration" / "VEHICLE.toml", alone)
    assert not calibrated_on(copy / "calibration" / "VEHICLE.toml", copy / "runs" / "b120")


def test_a_relative_run_written_by_an_older_calibrate_is_found_beside_the_file(
    campaign: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    camp = tmp_path / "camp"
    shutil.copytree(campaign, camp)
    vehicle = camp / "VEHICLE.toml"  # written from the campaign folder, runs as typed
    vehicle.write_text('model = "halfcoach3"\n[params]\n[calibration]\nruns = ["runs/a160"]\n')
    monkeypatch.chdir(tmp_path)
    assert calibration_run_dirs(vehicle) == [camp / "runs" / "a160"]
    assert calibrated_on(vehicle, camp / "runs" / "a160")
    assert not calibrated_on(vehicle, camp / "runs" / "b120")
