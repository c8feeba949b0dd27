"""The campaign report says which of the campaign's runs it does not cover and
why (an ingest that failed, a run not estimated yet), at its top: a reader of
report.html alone knows the campaign is not whole."""

from __future__ import annotations

import shutil
from pathlib import Path

from typer.testing import CliRunner

from samples.simulate import SimConfig, simulate_run
from trackforce.campaign.outcome import Status, Step
from trackforce.cli import app
from trackforce.stages.run import run_campaign


def _top(html_text: str) -> str:
    """The report up to its Table 4 (title, summary table, boxes)."""
    return html_text[: html_text.index("<h2>Error analysis")]


def test_report_of_a_campaign_names_the_runs_not_estimated_yet(campaign: Path, tmp_path: Path) -> None:
    camp = tmp_path / "camp"
    shutil.copytree(campaign, camp)
    shutil.copytree(camp / "runs" / "b120", camp / "runs" / "c080")
    (camp / "runs" / "c080" / "profile.parquet").unlink()  # ingested, not estimated
    res = CliRunner().invoke(app, ["report", str(camp)])
    assert res.exit_code == 0, res.output
    top = _top((camp / "report.html").read_text())
    assert '<div class="warn">Not in this report: 1 run(s) of the campaign that did not complete: ' in top
    assert "c080: not estimated yet" in top


def test_campaign_report_of_a_run_names_a_run_whose_ingest_failed_and_why(tmp_path: Path) -> None:
    root = tmp_path / "camp"
    simulate_run(root / "good", SimConfig(speed_kmh=160.0, length_km=0.4, seed=71, track_seed=5))
    simulate_run(root / "bad", SimConfig(speed_kmh=160.0, length_km=0.4, seed=72, track_seed=5))
    raw = root / "bad" / "recording.csv"
    raw.write_text(raw.read_text()[:40000] + "\n1.0,2.0\n")  # truncated, a short row
    (root / "campaign.toml").write_text(
        '[defaults]\nmodel = "halfcoach3"\n\n'
        + "".join(
            f'[[run]]\nid = "{r}"\nraw = "{r}/recording.csv"\nmap = "{r}/channels.toml"\n\n'
            for r in ("good", "bad")
        )
    )
    result = run_campaign(root, scheduler="processes", workers=1)
    assert result.exit_code == 2
    report = result.outcomes[("bad", Step.REPORT)]
    assert report.status == Status.BLOCKED and report.why_not().startswith("ingest failed: "), report
    top = _top((root / "report.html").read_text())
    assert "1 run(s) of the campaign that did not complete: bad: ingest failed: " in top, top
    assert "fields, the header has" in top  # the ingest's own reason
