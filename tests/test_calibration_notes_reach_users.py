"""What the calibration says about a run reaches every place a user looks: a run
estimated outside the speeds its VEHICLE.toml fitted D1 at, with parameters
``calibrate`` warned about, says so in ``metrics.json``, both HTML reports, the
replay's run document and the export's ``runs`` table, not only on the
estimate's stderr."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest
from typer.testing import CliRunner

from estimator.models import default_params
from schemas.limits import load_limits
from trackforce.cli import app
from trackforce.stages.compare import read_table
from trackforce.stages.view_content import build_replay
from trackforce.vehicle import load_calibration_warnings

WARNING = "k_p not identified by the calibration run(s) at 160 km/h and it matters at other speeds"


def _ok(*args: str) -> str:
    res = CliRunner().invoke(app, list(args))
    assert res.exit_code == 0, res.output
    return res.output


@pytest.fixture
def estimated(campaign: Path, tmp_path: Path) -> tuple[Path, Path]:
    """The campaign copied, both runs estimated with a VEHICLE.toml calibrated on the
    160 km/h run for 150-170 km/h, with a warning of calibrate's."""
    camp = tmp_path / "camp"
    shutil.copytree(campaign, camp)
    params = "\n".join(f"{k} = {v!r}" for k, v in default_params("halfcoach3").to_dict().items())
    vehicle = tmp_path / "VEHICLE.toml"
    vehicle.write_text(
        f'model = "halfcoach3"\n[params]\n{params}\n[calibration]\nruns = ["{camp / "runs" / "a160"}"]\n'
        f"speeds_kmh = [150.0, 170.0]\nwarnings = [{json.dumps(WARNING)}]\n"
    )
    assert load_calibration_warnings(vehicle) == [WARNING]
    for rid in ("a160", "b120"):
        _ok("estimate", str(camp / "runs" / rid), "--params", str(vehicle))
    _ok("report", str(camp))
    return camp, vehicle


def test_the_outside_share_and_calibrate_warnings_reach_report_replay_and_export(
    estimated: tuple[Path, Path], tmp_path: Path
) -> None:
    camp, _vehicle = estimated
    slow = camp / "runs" / "b120"
    m = json.loads((slow / "metrics.json").read_text())
    assert m["outside_calibration_share"] == pytest.approx(1.0)
    assert m["calibrated_kmh"] == [150.0, 170.0]
    outside = "estimate: 100.0% below 150 km/h of the assessed profile: outside the 150-170 km/h"
    assert m["calibration_notes"][0].startswith(outside) and len(m["calibration_notes"]) == 2
    assert m["calibration_notes"][1] == f"calibrate: {WARNING}"

    run_page = (slow / "report.html").read_text()
    assert f'<div class="warn">{outside}' in run_page and WARNING in run_page
    campaign_page = (camp / "report.html").read_text()
    assert f'<div class="warn">b120: {outside}' in campaign_page
    assert f"a160: calibrate: {WARNING}" in campaign_page  # the warning is about the parameters

    doc = build_replay(slow, load_limits()).document_md
    assert "## Calibration" in doc and outside in doc and WARNING in doc

    _ok("export", str(camp), "--out", str(tmp_path / "dataset"))
    runs = {r["run_id"]: r for r in read_table(tmp_path / "dataset", "runs").to_pylist()}
    assert runs["b120"]["outside_calibration_share"] == pytest.approx(1.0)
    assert (runs["b120"]["calibrated_kmh_min"], runs["b120"]["calibrated_kmh_max"]) == (150.0, 170.0)
    assert outside in runs["b120"]["calibration_notes"] and WARNING in runs["b120"]["calibration_notes"]
    assert runs["a160"]["calibration_run"] is True and runs["b120"]["calibration_run"] is False
    assert runs["a160"]["outside_calibration_share"] == pytest.approx(0.0, abs=0.05)
    # the share sentence only where the run left the calibrated speeds (no "0.0 %" box)
    a160 = json.loads((camp / "runs" / "a160" / "metrics.json").read_text())
    said = [n for n in a160["calibration_notes"] if n.startswith("estimate: ")]
    assert bool(said) == (a160["outside_calibration_share"] > 0), a160["calibration_notes"]


def test_a_run_estimated_with_the_defaults_has_no_calibration_notes(campaign: Path, tmp_path: Path) -> None:
    camp = tmp_path / "camp"
    shutil.copytree(campaign, camp)
    run = camp / "runs" / "b120"
    _ok("estimate", str(run), "--model", "halfcoach3")
    _ok("report", str(run), "--no-figures")
    m = json.loads((run / "metrics.json").read_text())
    assert m["calibration_notes"] == [] and m["outside_calibration_share"] is None
    assert "## Calibration" not in build_replay(run, load_limits()).document_md
