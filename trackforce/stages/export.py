"""``trackforce export CAMPAIGN --out DATASET``: the asset-management dataset.

Reads every estimated run of a campaign (``CAMPAIGN/runs/<id>/profile.parquet``
and ``run.json``), computes its fixed sections and isolated defects
(:mod:`estimator.sections`, :mod:`estimator.defects`) against a limit table
(:mod:`schemas.limits`), and writes a Hive-partitioned Parquet dataset::

    DATASET/dataset.json                          what is in it, by campaign
    DATASET/<table>/line=L/track=T/date=D/<campaign>.parquet
        <table> = profiles | sections | defects | runs   (schemas.dataset)

- A masked or missing value is a NULL, never NaN.
- Chainage always increases along the grid, whichever way the vehicle ran:
  a section or a defect is the same piece of track from either direction.
- Atomic: the new dataset is built beside the old one (files of other
  campaigns hard-linked, not copied), then swapped in with one rename
  (:func:`schemas.atomic.atomic_dir`).  A reader, or a kill -9 at any
  instant, sees the previous dataset or the new one, never a mixture.
- Re-exporting a campaign replaces its files (every ``<campaign>.parquet``)
  and touches no other campaign's.  A campaign is known by its id: the
  campaign folder's name unless ``campaign_id`` is given.
- Two exports into one dataset at the same time take turns (a lock file
  beside the dataset).

This module is the command; one run's tables are
:mod:`trackforce.stages.export_tables`, the dataset folder
:mod:`trackforce.stages.export_dataset`.
"""

from __future__ import annotations

import datetime as _dt
import os
from dataclasses import dataclass, field
from pathlib import Path

from schemas.dataset import TABLES
from schemas.errors import InputFileError
from schemas.limits import load_limits
from schemas.version import TRACKFORCE_VERSION
from trackforce.stages.common import Echo, run_locked
from trackforce.stages.export_dataset import check_campaign_id, write_dataset
from trackforce.stages.export_tables import export_run
from trackforce.stages.report import estimated_runs

__all__ = ["ExportSummary", "campaign_runs", "export", "export_campaign"]


@dataclass(frozen=True)
class ExportSummary:
    dataset: Path
    campaign_id: str
    runs: list[str]
    skipped: list[str]
    rows: dict[str, int]
    files: list[Path] = field(default_factory=list)
    limits_example: bool = True

    def lines(self) -> list[str]:
        out = [
            f"exported campaign {self.campaign_id!r}: {len(self.runs)} run(s) -> {self.dataset}",
            "  " + ", ".join(f"{t} {n} rows" for t, n in self.rows.items()),
        ]
        if self.limits_example:
            out.append("  severities and classes use trackforce's EXAMPLE limit table (pass --limits FILE)")
        out += [f"  not exported (not estimated yet): {s}" for s in self.skipped]
        return out


# --------------------------------------------------------------------------- one run


# --------------------------------------------------------------------------- the dataset


# --------------------------------------------------------------------------- the command


def campaign_runs(campaign: Path) -> tuple[list[Path], list[Path]]:
    """(estimated run folders, run folders not estimated yet) of a campaign, by name."""
    if not (campaign / "runs").is_dir():
        raise InputFileError(
            "not a campaign folder (no runs/; make one with `trackforce ingest`)", file=campaign
        )
    return estimated_runs([campaign])


def export(
    campaign: Path, out: Path, limits_path: Path | None, campaign_id: str | None, echo: Echo
) -> ExportSummary:
    """The command: export, then say what was written (and that example limits were used)."""
    summary = export_campaign(campaign, out, limits_path=limits_path, campaign_id=campaign_id, echo=echo)
    for line in summary.lines():
        echo(line)
    return summary


def export_campaign(
    campaign: Path,
    out: Path,
    *,
    limits_path: Path | None = None,
    campaign_id: str | None = None,
    fresh: bool = False,
    echo: Echo | None = None,
) -> ExportSummary:
    """Export every estimated run of ``campaign`` into the dataset ``out``
    (``fresh``: replacing whatever dataset was there, of any version).  Each
    run is read under its lock (:func:`trackforce.stages.common.run_locked`;
    ``echo`` told if it has to wait): not while an ``ingest --force`` replaces it."""
    campaign = Path(campaign)
    cid = check_campaign_id(campaign_id or Path(os.path.abspath(campaign)).name)
    limits = load_limits(limits_path)
    done, skipped = campaign_runs(campaign)
    if not done:
        raise InputFileError("no estimated run to export (run `trackforce estimate` first)", file=campaign)
    at = _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds")
    exports = []
    for r in done:
        with run_locked(r, echo):
            exports.append(export_run(r, limits, cid, at))
    ids = [e.run_id for e in exports]
    if len(set(ids)) != len(ids):
        raise InputFileError(f"run ids repeat: {sorted(ids)}", file=campaign)
    campaign_meta = {
        "source": os.path.abspath(campaign),
        "exported_at": at,
        "trackforce_version": TRACKFORCE_VERSION,
        "runs": ids,
        "partitions": sorted({"/".join(e.partition) for e in exports}),
        "limits": limits.to_dict(),
    }
    files = write_dataset(out, cid, exports, campaign_meta, fresh=fresh)
    rows = {t: sum(e.tables[t].num_rows for e in exports) for t in TABLES}
    return ExportSummary(Path(out), cid, ids, [str(s) for s in skipped], rows, files, limits.example)
