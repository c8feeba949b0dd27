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
"""

from __future__ import annotations

import contextlib
import datetime as _dt
import fcntl
import json
import os
import re
import shutil
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from estimator.defects import detect_defects
from estimator.metrics import compare
from estimator.sections import compute_sections
from ingest.run_reader import gnss_fixes
from schemas import atomic
from schemas.dataset import DATASET_VERSION, PARTITION_KEYS, TABLES, table_schema
from schemas.errors import ConfigError, InputFileError
from schemas.limits import TrackLimits, load_limits
from schemas.version import TRACKFORCE_VERSION
from trackforce.stages.common import PROFILE_FILE, Echo, load_profile
from trackforce.stages.report import estimated_runs

DATASET_FILE = "dataset.json"
DATASET_FORMAT = "trackforce.dataset"
UNKNOWN = "unknown"  # partition value of a missing line / track / date

__all__ = [
    "DATASET_FILE",
    "ExportSummary",
    "RunExport",
    "campaign_runs",
    "export_campaign",
    "export_run",
    "hive_value",
    "write_dataset",
]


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


def _arr(values: Any, type_: pa.DataType) -> pa.Array:
    """An Arrow array with NaN (and None) as NULL."""
    if isinstance(values, np.ndarray) and values.dtype.kind == "f":
        return pa.array(values, type_, mask=~np.isfinite(values))
    return pa.array(values, type_)


def _with_run_id(body: pa.Table, table: str, run_id: str) -> pa.Table:
    schema = table_schema(table)
    cols = {"run_id": pa.array([run_id] * body.num_rows, pa.string())}
    cols |= {name: body.column(name) for name in body.column_names}
    return pa.Table.from_arrays([cols[f.name] for f in schema], schema=schema)


def _gnss_at(run_dir: Path, time_ns: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """lat/lon [deg] at the profile's times (NaN where there is no fix around);
    the fixes are on the force clock, wherever the GNSS lives (ingest.run_reader.gnss_fixes)."""
    nan = np.full(time_ns.shape, np.nan)
    fixes = gnss_fixes(run_dir, _run_meta(run_dir))
    if fixes is None:
        return nan, nan.copy()
    t = fixes[0].astype(np.float64)
    out = []
    for v in fixes[1:]:
        ok = np.isfinite(v)
        if ok.sum() < 2:
            return nan, nan.copy()
        out.append(np.interp(time_ns.astype(np.float64), t[ok], v[ok], left=np.nan, right=np.nan))
    return out[0], out[1]


def _run_meta(run_dir: Path) -> dict[str, Any]:
    try:
        return json.loads((run_dir / "run.json").read_text())
    except FileNotFoundError:
        raise InputFileError("no run.json: not a run folder", file=run_dir) from None
    except ValueError as exc:
        raise InputFileError(f"run.json is not valid JSON: {exc}", file=run_dir / "run.json") from None


def _metrics(run_dir: Path, ref: np.ndarray, est: np.ndarray, step_m: float) -> dict[str, Any]:
    """metrics.json where the run was reported, else the same comparison computed here."""
    path = run_dir / "metrics.json"
    if path.exists():
        try:
            return dict(json.loads(path.read_text()))
        except ValueError as exc:
            raise InputFileError(f"not valid JSON: {exc}", file=path) from None
    if np.isfinite(ref).sum() >= 10 and np.isfinite(est).sum() >= 10:
        try:
            return compare(ref, est, step_m, max_lag_m=10.0).to_dict()
        except ValueError:
            return {}
    return {}


def export_run(run_dir: Path, limits: TrackLimits, campaign_id: str, exported_at: str) -> RunExport:
    """The four tables of one estimated run (pure computation on its files; writes nothing)."""
    meta = _run_meta(run_dir)
    info = meta.get("run", {})
    run_id = str(meta.get("run_id", run_dir.name))
    p = load_profile(run_dir)
    chainage = p.chainage_m.astype(np.float64)
    valid = p.valid
    est = np.where(valid, p.estimate_mm.astype(np.float64), np.nan)
    ref = p.reference_mm.astype(np.float64)
    residual = p.residual_mm.astype(np.float64)
    speed = p.speed_mps.astype(np.float64)
    time_ns = p.time_ns
    provenance = p.provenance
    par = p.estimate_step
    band = str(par.get("band", "D1"))
    step_m = float(par.get("step_m", 0.25))
    if chainage.size >= 2 and not np.all(np.diff(chainage) > 0):
        raise InputFileError("profile chainage does not increase", file=run_dir / PROFILE_FILE)
    line = info.get("line")
    line_speed = limits.line_speed_kmh(line)
    lat, lon = _gnss_at(run_dir, np.asarray(time_ns, dtype=np.int64))

    n = chainage.size
    profiles = pa.Table.from_arrays(
        [
            _arr(chainage, pa.float64()),
            _arr(est, pa.float64()),
            _arr(ref, pa.float64()),
            _arr(np.where(np.isfinite(est), residual, np.nan), pa.float64()),
            pa.array(valid, pa.bool_()),
            _arr(speed * 3.6, pa.float64()),
            _arr(lat, pa.float64()),
            _arr(lon, pa.float64()),
            pa.array([band] * n, pa.string()),
        ],
        names=[
            "chainage_m",
            "estimate_mm",
            "reference_mm",
            "residual_mm",
            "valid",
            "speed_kmh",
            "lat",
            "lon",
            "band",
        ],
    )
    has_ref = bool(np.isfinite(ref).any())
    sections = compute_sections(
        chainage,
        est,
        valid,
        speed,
        limits,
        reference_mm=ref if has_ref else None,
        band=band,
        line_speed_kmh=line_speed,
    )
    defects = detect_defects(chainage, est, valid, speed, limits, band=band, line_speed_kmh=line_speed)
    metrics = _metrics(run_dir, ref, est, step_m)
    v = valid & np.isfinite(est)
    runs_row = {
        "campaign": campaign_id,
        "direction": str(info.get("direction", "increasing")),
        "chainage_min_m": float(chainage[0]) if n else None,
        "chainage_max_m": float(chainage[-1]) if n else None,
        "band": band,
        "model": par.get("model"),
        "params_source": Path(par["params_file"]).name if par.get("params_file") else "defaults",
        "speed_kmh_mean": float(np.nanmean(speed[v]) * 3.6) if v.any() else None,
        "length_m": float(chainage[-1] - chainage[0]) if n else 0.0,
        "masked_share": float(1 - v.mean()) if n else 1.0,
        **{k: metrics.get(k) for k in ("r", "r2", "rmse_mm", "mean_abs_residual_mm", "lag_m")},
        "n_sections": len(sections),
        "n_defects": len(defects),
        "limits_example": limits.example,
        "limits_source": limits.source,
        "trackforce_version": TRACKFORCE_VERSION,
        "exported_at": exported_at,
        "run_json": json.dumps(meta, sort_keys=True),
        "provenance_json": json.dumps(provenance),
        "metrics_json": json.dumps(metrics, allow_nan=True) if metrics else None,
    }
    schema = table_schema("runs")
    runs = pa.Table.from_pylist(
        [
            {
                "run_id": run_id,
                **{
                    k: (None if isinstance(x, float) and not np.isfinite(x) else x)
                    for k, x in runs_row.items()
                },
            }
        ],
        schema=schema,
    )
    tables = {
        "profiles": _with_run_id(profiles, "profiles", run_id),
        "sections": _with_run_id(sections.to_arrow(), "sections", run_id),
        "defects": _with_run_id(defects.to_arrow(), "defects", run_id),
        "runs": runs,
    }
    return RunExport(
        run_id,
        str(line or UNKNOWN),
        str(info.get("track") or UNKNOWN),
        str(info.get("date") or UNKNOWN),
        tables,
    )


# --------------------------------------------------------------------------- the dataset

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


def _check_campaign_id(campaign_id: str) -> str:
    if not re.fullmatch(r"[A-Za-z0-9][A-Za-z0-9._-]{0,127}", campaign_id):
        raise ConfigError(
            f"campaign id {campaign_id!r} must be letters, digits, '.', '_' or '-' "
            "(starting with a letter or digit); give one with --campaign-id"
        )
    return campaign_id


def _read_manifest(out: Path) -> dict[str, Any]:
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
    if str(doc.get("dataset_version")) != DATASET_VERSION:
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


@contextlib.contextmanager
def _locked(out: Path) -> Iterator[None]:
    lock = out.parent / f".{out.name}.lock"
    with open(lock, "a+b") as fh:
        fcntl.flock(fh, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(fh, fcntl.LOCK_UN)


def write_dataset(
    out: Path,
    campaign_id: str,
    exports: list[RunExport],
    campaign_meta: dict[str, Any],
) -> list[Path]:
    """Write (or replace) one campaign's files in the dataset at ``out``, atomically."""
    out = Path(os.path.abspath(out))
    if not out.parent.is_dir():
        raise ConfigError(f"folder {out.parent} does not exist", file=out)
    name = _campaign_file(_check_campaign_id(campaign_id))
    written: list[Path] = []
    with _locked(out):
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
            manifest["campaigns"] = _read_manifest(out).get("campaigns", {})
        with atomic.atomic_dir(out, replace=True) as tmp:
            if out.exists():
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
    summary = export_campaign(campaign, out, limits_path=limits_path, campaign_id=campaign_id)
    for line in summary.lines():
        echo(line)
    return summary


def export_campaign(
    campaign: Path,
    out: Path,
    *,
    limits_path: Path | None = None,
    campaign_id: str | None = None,
) -> ExportSummary:
    """Export every estimated run of ``campaign`` into the dataset ``out``."""
    campaign = Path(campaign)
    cid = _check_campaign_id(campaign_id or Path(os.path.abspath(campaign)).name)
    limits = load_limits(limits_path)
    done, skipped = campaign_runs(campaign)
    if not done:
        raise InputFileError("no estimated run to export (run `trackforce estimate` first)", file=campaign)
    at = _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds")
    exports = [export_run(r, limits, cid, at) for r in done]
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
    files = write_dataset(out, cid, exports, campaign_meta)
    rows = {t: sum(e.tables[t].num_rows for e in exports) for t in TABLES}
    return ExportSummary(Path(out), cid, ids, [str(s) for s in skipped], rows, files, limits.example)
