"""The demo: every stage on the bundled sample campaign."""

from __future__ import annotations

import tomllib
from collections.abc import Callable
from pathlib import Path
from typing import Any

from ingest.run_folder import ingest_run
from schemas.errors import InputFileError
from trackforce.pipeline import estimate_run, report_run, view_run


def sample_campaign() -> Path:
    from samples import campaign_dir

    return campaign_dir()


def run_demo(out: Path, echo: Callable[[str], None] = print, campaign: Path | None = None) -> list[tuple[str, dict[str, Any]]]:
    """Ingest, estimate, report and replay every run of the sample campaign into ``out``."""
    src = campaign or sample_campaign()
    listing = src / "campaign.toml"
    if not listing.exists():
        raise InputFileError("no campaign.toml", file=src)
    runs = tomllib.loads(listing.read_text()).get("runs", [])
    results = []
    for entry in runs:
        run_id = entry["id"]
        raw = src / entry["raw"]
        cmap = src / entry["map"]
        ref = src / entry["reference"] if entry.get("reference") else None
        res = ingest_run(raw, cmap, out, reference_path=ref, run_id=run_id, force=True)
        echo(res.message)
        echo(f"estimated -> {estimate_run(res.run_dir)}")
        metrics = report_run(res.run_dir)
        echo(f"report -> {res.run_dir / 'metrics.json'}, figures in {res.run_dir / 'figures'}")
        echo(view_run(res.run_dir, save=res.run_dir / "replay.rrd"))
        results.append((run_id, metrics))
    return results
