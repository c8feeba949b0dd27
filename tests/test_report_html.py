"""`trackforce report`: the self-contained HTML report per run and per campaign,
its figures (PNG beside it, the same bytes embedded), what it says, and a real
browser opening it offline with every image loaded."""

from __future__ import annotations

import base64
import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import ingested_run
from typer.testing import CliRunner

from samples.simulate import SimConfig
from schemas.limits import default_limits_path
from trackforce.cli import app

runner = CliRunner()
RUN_FIGURES = ["profile.png", "scatter.png", "spectra_welch.png", "r_vs_speed.png", "sections.png"]
CAMPAIGN_FIGURES = ["spectra_welch.png", "r_vs_speed.png", "sections.png"]


@pytest.fixture(scope="module")
def reported(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A campaign of two estimated 1.5 km runs (160 and 100 km/h, same track), reported."""
    camp = tmp_path_factory.mktemp("camp") / "camp"
    (camp / "runs").mkdir(parents=True)
    for rid, kmh, seed in (("r160", 160.0, 5), ("r100", 100.0, 6)):
        run = ingested_run(
            tmp_path_factory, SimConfig(speed_kmh=kmh, length_km=1.5, seed=seed, track_seed=8), rid
        )
        run.rename(camp / "runs" / rid)
        res = runner.invoke(app, ["estimate", str(camp / "runs" / rid), "--model", "halfcoach3"])
        assert res.exit_code == 0, res.output
    res = runner.invoke(app, ["report", str(camp)])
    assert res.exit_code == 0, res.output
    assert f"wrote {camp / 'report.html'}" in res.output
    return camp


def _html(path: Path) -> str:
    return path.read_text(encoding="utf-8")


def _images(html: str) -> list[tuple[str, bytes]]:
    return [
        (alt, base64.b64decode(b64))
        for alt, b64 in re.findall(r'<img alt="([^"]*)" src="data:image/png;base64,([^"]+)">', html)
    ]


def test_every_run_and_the_campaign_have_a_report_and_pngs(reported: Path) -> None:
    for run in ("r100", "r160"):
        folder = reported / "runs" / run
        assert (folder / "report.html").is_file()
        assert sorted(p.name for p in (folder / "figures").glob("*.png")) == sorted(RUN_FIGURES)
    assert sorted(p.name for p in (reported / "figures").glob("*.png")) == sorted(CAMPAIGN_FIGURES)
    for p in list(reported.rglob("*.png")):
        assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and p.stat().st_size > 5000


def test_the_html_is_self_contained_and_embeds_exactly_the_pngs(reported: Path) -> None:
    for html_path, folder, names in (
        (reported / "report.html", reported / "figures", CAMPAIGN_FIGURES),
        (reported / "runs" / "r160" / "report.html", reported / "runs" / "r160" / "figures", RUN_FIGURES),
    ):
        html = _html(html_path)
        assert "<script" not in html and "<link" not in html
        assert not re.search(r"(src|href)=\"(?!data:)", html)  # nothing to fetch
        embedded = {png for _, png in _images(html)}
        assert embedded == {(folder / n).read_bytes() for n in names}


def test_table4_quotes_metrics_json_and_the_paper_layout(reported: Path) -> None:
    html = _html(reported / "report.html")
    assert "Table 4" in html
    for run in ("r100", "r160"):
        m = json.loads((reported / "runs" / run / "metrics.json").read_text())
        found = re.search(rf"<tr><td class=l>{run}</td>(.*?)</tr>", html)
        assert found is not None, f"no Table 4 row for {run}"
        row = found.group(1)
        cells = re.findall(r"<td>(.*?)</td>", row)
        assert cells[2] == f"{m['mean_abs_residual_mm']:.3f}"
        assert cells[3] == f"{m['rmse_mm']:.3f}"
        assert cells[4] == f"{m['r']:.3f}" and cells[5] == f"{m['r2']:.3f}"
        assert re.fullmatch(r"\d+ ± \d+ km/h", cells[0]) and re.fullmatch(r"\d+\.\d km, \d+ s", cells[1])
        assert abs(int(cells[0].split()[0]) - m["speed_kmh_mean"]) <= 1


def test_worst_defects_are_the_estimators_and_sections_are_listed(reported: Path) -> None:
    from estimator.defects import detect_defects
    from schemas.limits import load_limits
    from trackforce.stages.common import load_profile

    run = reported / "runs" / "r160"
    p = load_profile(run)
    d = detect_defects(
        p.chainage_m,
        np.where(p.valid, p.estimate_mm, np.nan),
        p.valid,
        p.speed_mps,
        load_limits(),
        line_speed_kmh=160.0,
    )
    worst = d.worst(1)[0]
    html = _html(run / "report.html")
    section = html.split("Worst isolated defects")[1]
    first = re.search(
        r"<tr class=\"sev-\w+ st-(?:confirmed|unconfirmed)\"><td class=l>r160</td><td>([\d.]+)</td><td>([\d.]+)</td>",
        section,
    )
    assert first is not None, "no r160 row in the worst-defects table"
    assert float(first.group(1)) == pytest.approx(d.chainage_m[worst], abs=0.05)
    assert float(first.group(2)) == pytest.approx(d.amplitude_mm[worst], abs=0.005)
    assert "Sections (200 m)" in html and html.count("<td class=l>r160</td>") > 5


def test_what_a_run_did_not_assess_and_its_flagged_defects_are_in_its_report(reported: Path) -> None:
    from schemas.limits import load_limits
    from trackforce.stages.common import load_profile
    from trackforce.stages.export_tables import assess

    run = reported / "runs" / "r160"
    a = assess(load_profile(run), load_limits(), band="D1", line_speed_kmh=160.0)
    html = _html(run / "report.html")
    assert len(a.unassessed) > 0  # the filters' edges at least
    table = html.split("<h2>Not assessed</h2>")[1].split("<h2>")[0]
    rows = re.findall(
        r"<tr><td class=l>r160</td><td>([\d.]+)</td><td>([\d.]+)</td><td>[\d.]+</td><td>([\w ]+)</td>", table
    )
    assert [(float(f), float(t), r) for f, t, r in rows] == [
        (round(float(f), 2), round(float(t), 2), r.replace("_", " "))
        for f, t, r in zip(
            a.unassessed.chainage_start_m, a.unassessed.chainage_end_m, a.unassessed.reason, strict=True
        )
    ]
    counts = {st: len(a.defects.only(st)) for st in ("confirmed", "unconfirmed", "masked")}
    assert (
        f"{len(a.defects)} ({counts['confirmed']} confirmed, {counts['unconfirmed']} unconfirmed, "
        f"{counts['masked']} masked candidates)"
    ) in html
    if counts["masked"]:
        cands = html.split("Candidate defects in masked stretches")[1].split("<h2>")[0]
        assert cands.count("<td>masked") == min(counts["masked"], 10)
    not_graded = sum(s == "not_graded" for s in a.sections.status)
    assert html.count(">not graded") == not_graded
    campaign = _html(reported / "report.html")
    per_run = campaign.split("<h2>What each run assessed</h2>")[1].split("<h2>")[0]
    assert per_run.count("<td class=l>r160</td>") == 1 and per_run.count("<td class=l>r100</td>") == 1


def test_provenance_names_versions_model_parameters_and_the_limit_table(reported: Path) -> None:
    html = _html(reported / "runs" / "r100" / "report.html")
    prov = html.split("<h2>Provenance</h2>")[1]
    from schemas.version import TRACKFORCE_VERSION

    assert TRACKFORCE_VERSION in prov and "halfcoach3" in prov
    assert "none: the model&#x27;s defaults" in prov
    assert "&quot;step&quot;: &quot;ingest&quot;" in prov and "&quot;step&quot;: &quot;estimate&quot;" in prov
    assert "EXAMPLE limit table" in html and "not EN 13848-5" in html
    banner = html.split('<div class="warn">')[1].split("</div>")[0]
    # the example table's name says it; the banner does not repeat it
    assert banner.count("EN 13848-5") == 1, banner


def test_a_users_limit_table_removes_the_example_warning(reported: Path, tmp_path: Path) -> None:
    mine = tmp_path / "im.toml"
    text = default_limits_path().read_text().replace("example = true", "example = false")
    mine.write_text(text.replace('source = "trackforce example values', 'source = "IM test table'))
    run = reported / "runs" / "r160"
    res = runner.invoke(app, ["report", str(run), "--limits", str(mine)])
    assert res.exit_code == 0, res.output
    html = _html(run / "report.html")
    assert "EXAMPLE limit table" not in html and "IM test table" in html
    runner.invoke(app, ["report", str(run)])  # back to the example table for the other tests


def test_no_figures_writes_no_html(reported: Path, tmp_path: Path) -> None:
    run = reported / "runs" / "r100"
    (run / "report.html").unlink()
    assert runner.invoke(app, ["report", str(run), "--no-figures"]).exit_code == 0
    assert not (run / "report.html").exists()
    assert runner.invoke(app, ["report", str(run)]).exit_code == 0


# --------------------------------------------------------------------------- a real browser

CHROMIUM = Path("/usr/bin/chromium")
JS_DIR = Path(os.environ.get("TRACKFORCE_BROWSERJS_DIR", Path(sys.prefix) / "browserjs"))
CHECK = Path(__file__).with_name("report_browser_check.mjs")


@pytest.mark.skipif(
    not CHROMIUM.exists(), reason="Debian chromium not installed (make test installs it as root)"
)
@pytest.mark.skipif(shutil.which("node") is None, reason="node not installed")
@pytest.mark.skipif(
    not (JS_DIR / "node_modules" / "playwright-core").exists(),
    reason=f"npm playwright-core not installed in {JS_DIR} (make test installs it)",
)
def test_headless_chromium_opens_the_reports_offline_with_every_image_loaded(
    reported: Path, tmp_path: Path
) -> None:
    pages = [
        (reported / "report.html", len(CAMPAIGN_FIGURES)),
        (reported / "runs" / "r160" / "report.html", len(RUN_FIGURES)),
    ]
    cfg = {
        "pages": [
            {"url": p.resolve().as_uri(), "out": str(tmp_path / f"page{i}.png")}
            for i, (p, _) in enumerate(pages)
        ],
        "width": 1280,
        "height": 900,
    }
    res = subprocess.run(
        ["node", str(CHECK), json.dumps(cfg)],
        capture_output=True,
        text=True,
        timeout=180,
        env={**os.environ, "TRACKFORCE_BROWSERJS_DIR": str(JS_DIR)},
    )
    assert res.returncode == 0, res.stderr
    results = json.loads(res.stdout.strip().splitlines()[-1])
    for (path, n), r in zip(pages, results, strict=True):
        assert r["title"].startswith("trackforce report")
        assert r["foreign"] == [], r["foreign"]
        assert len(r["images"]) == n, (path, r["images"])
        for img in r["images"]:
            assert img["complete"] and img["data"] and img["width"] > 300 and img["height"] > 200, img
    assert (tmp_path / "page0.png").stat().st_size > 50_000  # the screenshot shows a page, not a blank


def test_a_run_without_reference_reports_the_estimate_alone(reported: Path, tmp_path: Path) -> None:
    run = tmp_path / "camp" / "runs" / "noref"
    shutil.copytree(reported / "runs" / "r100", run)
    for name in ("reference.parquet", "metrics.json", "report.html"):
        (run / name).unlink()
    shutil.rmtree(run / "figures")
    assert runner.invoke(app, ["estimate", str(run), "--model", "halfcoach3"]).exit_code == 0
    res = runner.invoke(app, ["report", str(run)])
    assert res.exit_code == 0, res.output
    assert sorted(p.name for p in (run / "figures").glob("*.png")) == ["profile.png", "sections.png"]
    html = _html(run / "report.html")
    assert "no optical reference" in html and len(_images(html)) == 2


def test_the_campaign_spectra_are_the_runs_own_figures_side_by_side(reported: Path, tmp_path: Path) -> None:
    """Each run's spectra panel is drawn once, in its own report; the campaign's figure
    is those PNGs tiled (and a run whose PNG is missing or older than its metrics is
    drawn again, in memory, not in the run's folder)."""
    import numpy as np
    from PIL import Image

    from trackforce.stages.report import report_campaign

    tiles = [Image.open(reported / "runs" / r / "figures" / "spectra_welch.png") for r in ("r100", "r160")]
    mosaic = Image.open(reported / "figures" / "spectra_welch.png").convert("RGB")
    assert mosaic.size == (sum(t.width for t in tiles), max(t.height for t in tiles))
    assert np.array_equal(
        np.asarray(mosaic)[: tiles[0].height, : tiles[0].width], np.asarray(tiles[0].convert("RGB"))
    )
    camp = tmp_path / "camp"
    shutil.copytree(reported, camp)
    (camp / "runs" / "r100" / "figures" / "spectra_welch.png").unlink()
    os.utime(camp / "runs" / "r160" / "metrics.json")  # newer than its PNG: redrawn
    report_campaign(camp)
    again = Image.open(camp / "figures" / "spectra_welch.png").convert("RGB")
    assert again.size == mosaic.size
    assert (np.asarray(again) != 255).any(axis=2).mean() > 0.05  # drawn panels, not blank tiles
    assert not (camp / "runs" / "r100" / "figures" / "spectra_welch.png").exists()


def test_the_campaign_report_reads_the_runs_summaries_and_equals_one_computed_again(
    reported: Path, tmp_path: Path
) -> None:
    """Each run's report leaves report_summary.json; the campaign report takes the runs
    from it (nothing computed again) and is the same document as one that recomputes
    every run (summaries deleted); a summary that no longer describes its run (metrics
    rewritten, another limit table) is not used."""
    from schemas.limits import load_limits
    from trackforce.stages.report import campaign_summaries, report_campaign
    from trackforce.stages.report_summary import SUMMARY_FILE

    limits = load_limits()
    assert all((reported / "runs" / r / SUMMARY_FILE).is_file() for r in ("r100", "r160"))
    summaries, computed = campaign_summaries(reported, limits)
    assert computed == 0 and [s.run_id for s in summaries] == ["r100", "r160"]
    camp = tmp_path / "camp"
    shutil.copytree(reported, camp)  # the copy keeps the files' times: the summaries still hold
    assert campaign_summaries(camp, limits)[1] == 0
    for r in ("r100", "r160"):
        (camp / "runs" / r / SUMMARY_FILE).unlink()
    assert campaign_summaries(camp, limits)[1] == 2
    report_campaign(camp)
    assert _html(camp / "report.html") == _html(reported / "report.html")
    # stale: the metrics rewritten (same content, a new file), or another limit table
    shutil.rmtree(camp)
    shutil.copytree(reported, camp)
    m = camp / "runs" / "r160" / "metrics.json"
    text = m.read_text()
    m.unlink()
    m.write_text(text)
    assert campaign_summaries(camp, limits)[1] == 1
    # not a summary this version reads (fields missing): computed again, not an error
    doc = json.loads((camp / "runs" / "r100" / SUMMARY_FILE).read_text())
    for d in doc["worst_defects"]:
        del d["run_id"]
    del doc["sections"]["start_m"]
    (camp / "runs" / "r100" / SUMMARY_FILE).write_text(json.dumps(doc))
    assert campaign_summaries(camp, limits)[1] == 2
    other = tmp_path / "limits.toml"
    other.write_text(Path(default_limits_path()).read_text().replace('source = "', 'source = "a copy of ', 1))
    assert campaign_summaries(camp, load_limits(other))[1] == 2
