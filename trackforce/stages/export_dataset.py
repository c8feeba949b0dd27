"""The asset-management dataset on disk: one campaign's tables written into
a Hive-partitioned Parquet folder (``DATASET/<table>/line=L/track=T/date=D/
<campaign>.parquet`` and ``DATASET/dataset.json``), atomically.

The new dataset is built beside the old one (files of other campaigns
hard-linked, not copied), then swapped in with one rename
(:func:`schemas.atomic.atomic_dir`); two writers of one dataset take turns
(:func:`schemas.atomic.locked`).  What goes into the tables is
:mod:`trackforce.stages.export_tables`; the command is
:mod:`trackforce.stages.export`.
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pyarrow as pa
import pyarrow.parquet as pq

from schemas import atomic
from schemas.dataset import DATASET_VERSION, PARTITION_KEYS, TABLES
from schemas.errors import ConfigError, InputFileError

__all__ = [
    "DATASET_FILE",
    "RunExport",
    "check_campaign_id",
    "hive_value",
    "write_dataset",
]

DATASET_FILE = "dataset.json"

DATASET_FORMAT = "trackforce.dataset"

UNKNOWN = "unknown"  # partition value of a missing line / track / date


@dataclass(frozen=True)
class RunExport:
    """One run's four tables (``run_id`` first), and its partition."""

    run_id: str
    line: str
    track: str
    date: str
    tables: dict[str, pa.Table]

    @property
    def partition(self) -> tuple[str, str, str]:
        return (self.line, self.track, self.date)


_UNSAFE = re.compile(r"[\x00-\x1f\x7f/\\=%:*?\"<>|]")


def hive_value(value: str) -> str:
    """A partition value as a folder name: ``%XX`` for the characters a path
    or a Hive key cannot hold (``/ \\ = %`` and control characters, and the
    few Windows refuses); spaces and letters are kept as they are."""
    if value == "":
        return UNKNOWN
    out = _UNSAFE.sub(lambda m: "".join(f"%{b:02X}" for b in m.group().encode()), value)
    if out in (".", ".."):
        return out.replace(".", "%2E")
    return "%2E" + out[1:] if out.startswith(".") else out


def _campaign_file(campaign_id: str) -> str:
    return f"{campaign_id}.parquet"


def check_campaign_id(campaign_id: str) -> str:
    if not re.fullmatch(r"[A-Za-z0-9][A-Za-z0-9._-]{0,127}", campaign_id):
        raise ConfigError(
            f"campaign id {campaign_id!r} must be letters, digits, '.', '_' or '-' "
            "(starting with a letter or digit); give one with --campaign-id"
        )
    return campaign_id


def _read_manifest(out: Path, *, any_version: bool = False) -> dict[str, Any]:
    """The dataset's manifest; a dataset of another version is refused unless ``any_version``."""
    path = out / DATASET_FILE
    try:
        doc = json.loads(path.read_text())
    except FileNotFoundError:
        raise ConfigError(
            f"exists and is not a trackforce dataset (no {DATASET_FILE}): refusing to replace it", file=out
        ) from None
    except ValueError as exc:
        raise InputFileError(f"not valid JSON: {exc}", file=path) from None
    if doc.get("format") != DATASET_FORMAT:
        raise ConfigError(f"format {doc.get('format')!r} is not {DATASET_FORMAT!r}", file=path)
    if str(doc.get("dataset_version")) != DATASET_VERSION and not any_version:
        raise ConfigError(
            f"dataset version {doc.get('dataset_version')!r}: this trackforce writes version "
            f"{DATASET_VERSION}; export into a new folder",
            file=path,
        )
    return dict(doc)


def _link_tree(src: Path, dst: Path, skip_name: str) -> None:
    """Hard-link every file of ``src`` into ``dst`` (copy where links fail), except files named ``skip_name``."""
    for dirpath, _dirs, files in os.walk(src):
        rel = Path(dirpath).relative_to(src)
        for name in files:
            if name == skip_name or name == DATASET_FILE or name.startswith("."):
                continue
            (dst / rel).mkdir(parents=True, exist_ok=True)
            try:
                os.link(Path(dirpath) / name, dst / rel / name)
            except OSError:
                shutil.copy2(Path(dirpath) / name, dst / rel / name)


def write_dataset(
    out: Path,
    campaign_id: str,
    exports: list[RunExport],
    campaign_meta: dict[str, Any],
    *,
    fresh: bool = False,
) -> list[Path]:
    """Write (or replace) one campaign's files in the dataset at ``out``, atomically.
    ``fresh``: the dataset holds this campaign only, whatever was there (a
    trackforce dataset of any version: the demo rebuilding its own output)."""
    out = Path(os.path.abspath(out))
    if not out.parent.is_dir():
        raise ConfigError(f"folder {out.parent} does not exist", file=out)
    name = _campaign_file(check_campaign_id(campaign_id))
    written: list[Path] = []
    with atomic.locked(out):
        atomic.clean_stale(out.parent)
        manifest: dict[str, Any] = {
            "format": DATASET_FORMAT,
            "dataset_version": DATASET_VERSION,
            "tables": list(TABLES),
            "partitioning": list(PARTITION_KEYS),
            "layout": "<table>/line=<line>/track=<track>/date=<date>/<campaign>.parquet",
            "campaigns": {},
        }
        if out.exists():
            if not out.is_dir():
                raise ConfigError("exists and is not a folder", file=out)
            old = _read_manifest(out, any_version=fresh)
            manifest["campaigns"] = {} if fresh else old.get("campaigns", {})
        with atomic.atomic_dir(out, replace=True) as tmp:
            if out.exists() and not fresh:
                _link_tree(out, tmp, name)
            for table in TABLES:
                (tmp / table).mkdir(exist_ok=True)
                by_part: dict[tuple[str, str, str], list[pa.Table]] = {}
                for e in exports:
                    by_part.setdefault(e.partition, []).append(e.tables[table])
                for (line, track, date), parts in sorted(by_part.items()):
                    folder = (
                        tmp
                        / table
                        / f"line={hive_value(line)}"
                        / f"track={hive_value(track)}"
                        / f"date={hive_value(date)}"
                    )
                    folder.mkdir(parents=True, exist_ok=True)
                    data = pa.concat_tables(parts)
                    meta = dict(data.schema.metadata or {}) | {b"trackforce.campaign": campaign_id.encode()}
                    pq.write_table(data.replace_schema_metadata(meta), folder / name, compression="zstd")
                    written.append(out / (folder / name).relative_to(tmp))
            manifest["campaigns"][campaign_id] = campaign_meta
            (tmp / DATASET_FILE).write_text(json.dumps(manifest, indent=2, sort_keys=True))
            _remove_empty_dirs(tmp)
    return written


def _remove_empty_dirs(root: Path) -> None:
    for dirpath, dirs, files in os.walk(root, topdown=False):
        p = Path(dirpath)
        if p != root and p.parent != root and not dirs and not files:
            with contextlib.suppress(OSError):
                p.rmdir()
