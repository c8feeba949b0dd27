"""One estimated run as the dataset's tables (profiles, sections, defects,
unassessed, runs; :mod:`schemas.dataset`): its profile with GNSS, its fixed
sections, isolated defects and masked stretches against a limit table
(:func:`assess`, which the report uses too), its metrics and metadata.
Where they are written is :mod:`trackforce.stages.export_dataset`.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa

from estimator.defects import Defects, detect_defects
from estimator.metrics import compare
from estimator.profile import EstimateConfig
from estimator.sections import Sections, compute_sections
from estimator.unassessed import Unassessed, unassessed_stretches
from ingest.run_reader import gnss_fixes
from schemas.dataset import table_schema
from schemas.errors import InputFileError
from schemas.limits import TrackLimits
from schemas.version import TRACKFORCE_VERSION
from trackforce.stages.common import PROFILE_FILE, ProfileTable, calibration_notes, load_profile
from trackforce.stages.export_dataset import UNKNOWN, RunExport


@dataclass(frozen=True)
class Assessment:
    """What a run says about the track: its sections, its defects (with their
    status) and the stretches it does not assess (with their reason)."""

    sections: Sections
    defects: Defects
    unassessed: Unassessed


def assess(p: ProfileTable, limits: TrackLimits, *, band: str, line_speed_kmh: float | None) -> Assessment:
    """Sections, defects and masked stretches of a profile against ``limits`` (pure)."""
    chainage = p.chainage_m.astype(np.float64)
    valid = p.valid
    est = np.where(valid, p.estimate_mm.astype(np.float64), np.nan)
    ref = p.reference_mm.astype(np.float64)
    speed = p.speed_mps.astype(np.float64)
    masked = None if p.masked_estimate_mm is None else p.masked_estimate_mm.astype(np.float64)
    min_speed = float(p.estimate_step.get("min_speed_mps", EstimateConfig().min_speed_mps))
    gaps = unassessed_stretches(
        chainage, valid, speed, min_speed_mps=min_speed, level_mm=est, masked_level_mm=masked
    )
    sections = compute_sections(
        chainage,
        est,
        valid,
        speed,
        limits,
        reference_mm=ref if np.isfinite(ref).any() else None,
        band=band,
        line_speed_kmh=line_speed_kmh,
        unassessed=gaps,
    )
    defects = detect_defects(
        chainage,
        est,
        valid,
        speed,
        limits,
        band=band,
        line_speed_kmh=line_speed_kmh,
        masked_level_mm=masked,
        unassessed=gaps,
    )
    return Assessment(sections, defects, gaps)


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
    a = assess(p, limits, band=band, line_speed_kmh=line_speed)
    sections, defects, gaps = a.sections, a.defects, a.unassessed
    metrics = _metrics(run_dir, ref, est, step_m)
    v = valid & np.isfinite(est)
    cal_kmh = par.get("calibrated_kmh") if isinstance(par.get("calibrated_kmh"), list) else None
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
        "n_defects_unconfirmed": int(defects.only("unconfirmed").size),
        "n_defects_masked": int(defects.only("masked").size),
        "n_unassessed": len(gaps),
        "unassessed_m": float(gaps.length_m.sum()),
        "n_sections_not_graded": sum(st == "not_graded" for st in sections.status),
        "calibration_run": par.get("calibration_run"),
        "calibrated_kmh_min": cal_kmh[0] if cal_kmh else None,
        "calibrated_kmh_max": cal_kmh[1] if cal_kmh else None,
        "outside_calibration_share": par.get("outside_calibration_share"),
        "calibration_notes": "\n".join(calibration_notes(par)) or None,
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
        "unassessed": _with_run_id(gaps.to_arrow(), "unassessed", run_id),
        "runs": runs,
    }
    return RunExport(
        run_id,
        str(line or UNKNOWN),
        str(info.get("track") or UNKNOWN),
        str(info.get("date") or UNKNOWN),
        tables,
    )
