"""A run the vehicle parameters were fitted on is marked "(calibration)" in the
metrics (``calibration_run``), the terminal table and both HTML reports, as
the paper's Table 4 marks its run 1: its figures are in-sample, the other
runs' say how the calibration transfers."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

from typer.testing import CliRunner

from estimator.models import default_params
from trackforce.cli import app


def test_the_calibration_run_is_marked_in_metrics_and_reports(campaign: Path, tmp_path: Path) -> None:
    camp = tmp_path / "camp"
    shutil.copytree(campaign, camp)
    cal, other = camp / "runs" / "a160", camp / "runs" / "b120"
    vehicle = tmp_path / "VEHICLE.toml"  # as `calibrate --out` writes it: [params] and [calibration] runs
    params = "\n".join(f"{k} = {v!r}" for k, v in default_params("halfcoach3").to_dict().items())
    vehicle.write_text(f'model = "halfcoach3"\n\n[params]\n{params}\n\n[calibration]\nruns = ["{cal}"]\n')
    for run in (cal, other):
        res = CliRunner().invoke(app, ["estimate", str(run), "--params", str(vehicle)])
        assert res.exit_code == 0, res.output
    res = CliRunner().invoke(app, ["report", str(camp)])
    assert res.exit_code == 0, res.output
    assert "a160 (calibration)" in res.output and "b120 (calibration)" not in res.output, res.output
    assert json.loads((cal / "metrics.json").read_text())["calibration_run"] is True
    assert json.loads((other / "metrics.json").read_text())["calibration_run"] is False
    for page in (camp / "report.html", cal / "report.html"):
        text = page.read_text()
        assert "<td class=l>a160 (calibration)</td>" in text and "figures are in-sample" in text, page
    text = (other / "report.html").read_text()
    assert "b120 (calibration)" not in text and "figures are in-sample" not in text
    # estimated with the model's defaults: no calibration run at all
    res = CliRunner().invoke(app, ["estimate", str(cal), "--model", "halfcoach3"])
    assert res.exit_code == 0, res.output
    res = CliRunner().invoke(app, ["report", str(cal)])
    assert res.exit_code == 0 and "a160 (calibration)" not in res.output, res.output
    assert json.loads((cal / "metrics.json").read_text())["calibration_run"] is False


def test_the_campaign_summary_marks_the_calibration_run() -> None:
    from trackforce.campaign.outcome import Outcome, Status, Step
    from trackforce.campaign.progress import CampaignResult, summary_table

    result = CampaignResult(["r160", "r80"], calibrates=True)
    for rid, cal in (("r160", True), ("r80", False)):
        for step in (Step.INGEST, Step.ESTIMATE):
            result.outcomes[(rid, step)] = Outcome(step, rid, Status.DONE)
        info = {"r": 0.99 if cal else 0.96, "rmse_mm": 0.1, "calibration_run": cal}
        result.outcomes[(rid, Step.REPORT)] = Outcome(Step.REPORT, rid, Status.DONE, info=info)
    rows = summary_table(result).splitlines()
    assert rows[2].startswith("r160 (calibration)  ") and rows[3].startswith("r80 "), rows
    assert "(calibration)" not in rows[3]
