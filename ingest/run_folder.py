"""Ingest one run into ``CAMPAIGN/runs/<run_id>/``, atomically.

Everything is read and validated first; then the run folder is written under
a temporary name beside its final place and renamed.  A failure leaves no
trace; re-ingesting the same source (same sha256) is a no-op unless forced.
"""

from __future__ import annotations

import json
import os
import re
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ingest.assemble import assemble
from ingest.channel_map import ChannelMap, load_channel_map
from ingest.parquet_io import table_to_arrow, write_parquet
from ingest.provenance import step
from ingest.readers import reader_for
from ingest.recording import MAIN_TABLE, Recording, SourceInfo
from ingest.reference import Reference, read_reference
from schemas.errors import ConfigError, InputFileError
from schemas.tables import SCHEMA_VERSION
from schemas.version import TRACKFORCE_VERSION

RUN_JSON = "run.json"
MCAP_NAME = "recording.mcap"


@dataclass(frozen=True)
class IngestResult:
    run_dir: Path
    run_id: str
    skipped: bool  # True: the same source was already ingested
    recording: Recording | None
    message: str


def read_recording_source(raw_path: Path, cmap: ChannelMap) -> Recording:
    if not raw_path.is_file():
        raise InputFileError("not found", file=raw_path)
    reader = reader_for(raw_path, cmap.format)
    raw = reader.read(raw_path, cmap)
    return assemble(raw, cmap)


def _run_id_from(raw_path: Path) -> str:
    return re.sub(r"[^0-9A-Za-z_.-]+", "_", raw_path.stem) or "run"


def _existing_sha(run_dir: Path) -> str | None:
    try:
        meta = json.loads((run_dir / RUN_JSON).read_text())
        return meta["sources"][0]["sha256"]
    except (OSError, KeyError, IndexError, ValueError):
        return None


def ingest_run(
    raw_path: Path,
    map_path: Path,
    campaign: Path,
    *,
    reference_path: Path | None = None,
    run_id: str | None = None,
    force: bool = False,
) -> IngestResult:
    """Read ``raw_path`` with the channel map at ``map_path`` and write the run folder.

    Examples
    --------
    >>> ingest_run(Path("rec.csv"), Path("channels.toml"), Path("campaign"))  # doctest: +SKIP
    """
    cmap = load_channel_map(map_path)
    run_id = run_id or _run_id_from(raw_path)
    if not re.fullmatch(r"[0-9A-Za-z_.-]+", run_id) or run_id.startswith("."):
        raise ConfigError(f"run id {run_id!r} may only hold letters, digits, '_', '-', '.'")
    run_dir = campaign / "runs" / run_id
    if run_dir.exists() and not force and raw_path.is_file():
        sha = SourceInfo.of(raw_path).sha256
        if _existing_sha(run_dir) == sha:
            return IngestResult(run_dir, run_id, True, None, f"{raw_path.name} already ingested as {run_id} (same sha256); --force redoes it")
        raise ConfigError(f"run '{run_id}' already exists from another source; use --force or another --run-id", file=run_dir)

    recording = read_recording_source(raw_path, cmap)
    reference: Reference | None = None
    if reference_path is None and cmap.reference is not None and cmap.reference.file:
        reference_path = (map_path.parent / cmap.reference.file)
    if reference_path is not None:
        if cmap.reference is None:
            raise ConfigError("a reference file was given but the channel map has no [reference] table", file=map_path)
        if not reference_path.is_file():
            raise InputFileError("reference file not found", file=reference_path)
        reference = read_reference(reference_path, cmap.reference)

    write_run_folder(run_dir, run_id, recording, reference, raw_path, reference_path, force=force)
    return IngestResult(run_dir, run_id, False, recording, f"ingested {raw_path.name} -> {run_dir}")


def _run_meta(run_id: str, recording: Recording, reference: Reference | None, reference_path: Path | None) -> dict[str, Any]:
    main = recording.main
    tables = {}
    for name, t in recording.tables.items():
        tables[name] = {
            "file": f"{name}.parquet",
            "rows": len(t),
            "time_source": t.time_source,
            "start_ns": int(t.time_ns[0]),
            "end_ns": int(t.time_ns[-1]),
            "channels": {s.name: {"unit": s.unit, "source_column": s.source_column, "source_unit": s.source_unit, "canonical": s.canonical} for s in t.channels.values()},
            "nan_counts": t.nan_counts(),
        }
    return {
        "run_id": run_id,
        "schema_version": SCHEMA_VERSION,
        "trackforce_version": TRACKFORCE_VERSION,
        "run": recording.run.to_dict(),
        "sources": [s.to_dict() for s in recording.sources],
        "reference": None
        if reference is None
        else {
            "file": "reference.parquet",
            "source": SourceInfo.of(reference_path).to_dict() if reference_path else None,
            "rows": int(reference.chainage_m.size),
            "chainage_m": [float(reference.chainage_m.min()), float(reference.chainage_m.max())],
        },
        "time_span_s": (int(main.time_ns[-1]) - int(main.time_ns[0])) / 1e9,
        "tables": tables,
        "source_attributes": recording.source_attributes,
        "warnings": recording.warnings,
    }


def write_run_folder(
    run_dir: Path,
    run_id: str,
    recording: Recording,
    reference: Reference | None,
    raw_path: Path,
    reference_path: Path | None,
    *,
    force: bool,
) -> None:
    runs = run_dir.parent
    created = [p for p in (runs.parent, runs) if not p.exists()]
    runs.mkdir(parents=True, exist_ok=True)
    tmp = runs / f".{run_id}.tmp-{os.getpid()}"
    try:
        if tmp.exists():
            shutil.rmtree(tmp)
        tmp.mkdir()
        run_meta = recording.run.to_dict() | {"run_id": run_id}
        prov = [step("ingest", source=recording.sources[0].to_dict(), channel_map=str(raw_path.name))]
        for name, t in recording.tables.items():
            arrow = table_to_arrow(t, run=run_meta, provenance=prov, channel_map=recording.channel_map_text)
            write_parquet(arrow, tmp / (f"{MAIN_TABLE}.parquet" if name == MAIN_TABLE else f"{name}.parquet"))
        if reference is not None:
            write_parquet(reference.to_arrow(run_meta, prov), tmp / "reference.parquet")
        extra = extra_writers(tmp, recording, run_meta, prov) or {}
        (tmp / RUN_JSON).write_text(json.dumps(_run_meta(run_id, recording, reference, reference_path) | extra, indent=2))
        if run_dir.exists():
            if not force:
                raise ConfigError(f"run '{run_id}' already exists", file=run_dir)
            trash = runs / f".{run_id}.old-{os.getpid()}"
            os.replace(run_dir, trash)
            os.replace(tmp, run_dir)
            shutil.rmtree(trash, ignore_errors=True)
        else:
            os.replace(tmp, run_dir)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        for p in reversed(created):
            try:
                p.rmdir()
            except OSError:
                pass
        raise


def extra_writers(folder: Path, recording: Recording, run_meta: dict[str, Any], prov: list[dict[str, Any]]) -> dict[str, Any]:
    """Further per-run outputs beside the Parquet tables: ``recording.mcap``."""
    from ingest.mcap_writer import write_mcap_file

    counts = write_mcap_file(folder / MCAP_NAME, recording, run_meta, prov)
    return {"mcap": {"file": MCAP_NAME, "messages": counts}}
