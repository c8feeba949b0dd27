"""One function per stage of a run: estimate, report, view.  Each reads
its inputs from the run folder, calls the pure libraries, and writes its
outputs atomically."""

from __future__ import annotations

import json
import os
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa

from estimator.bands import parse_band
from estimator.metrics import compare
from estimator.odometry import distance_from_speed, distance_from_tacho
from estimator.params import HalfCoach3Params
from estimator.profile import EstimateConfig, Geometry, Profile, estimate_profile, filter_reference
from ingest.channel_map import FORCE_CHANNELS
from ingest.parquet_io import read_parquet, write_parquet
from ingest.provenance import step
from ingest.run_reader import RunData, load_run
from schemas.errors import ConfigError, InputFileError, ParameterError
from schemas.tables import META_PROVENANCE, PROFILE_SCHEMA, read_json_meta, schema_metadata

PROFILE_FILE = "profile.parquet"
METRICS_FILE = "metrics.json"


def load_params(path: Path | None) -> HalfCoach3Params:
    """Vehicle parameters from a TOML file (``[params]`` table or top-level keys)."""
    if path is None:
        return HalfCoach3Params()
    try:
        doc = tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise ConfigError("parameter file not found", file=path) from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"not valid TOML: {exc}", file=path) from None
    values = doc.get("params", {k: v for k, v in doc.items() if not isinstance(v, dict) and k != "model"})
    try:
        return HalfCoach3Params.from_mapping(values, where=str(path))
    except ParameterError as exc:
        raise ParameterError(exc.problem, file=path) from None


def _odometry(run: RunData) -> tuple[np.ndarray, str]:
    ch = run.main.channels
    if "tacho" in ch:
        spec = run.channel_map.channels["tacho"]
        pulses = ch["tacho"].values.astype(np.float64)
        if np.isnan(pulses).any():
            good = np.flatnonzero(np.isfinite(pulses))
            pulses = np.interp(np.arange(pulses.size), good, pulses[good])
        return distance_from_tacho(pulses, spec.pulses_per_rev, spec.wheel_diameter_m), "tacho"
    if "odometer" in ch:
        d = ch["odometer"].values.astype(np.float64)
        good = np.flatnonzero(np.isfinite(d))
        d = np.interp(np.arange(d.size), good, d[good])
        return d - d[0], "odometer"
    if "speed" in ch:
        return distance_from_speed(run.main.time_ns, ch["speed"].values), "speed (integrated: no tacho or odometer)"
    raise InputFileError("no odometry: the run has neither tacho, odometer nor speed", file=run.run_dir)


def compute_profile(run: RunData, params: HalfCoach3Params, config: EstimateConfig) -> tuple[Profile, str]:
    ch = run.main.channels
    missing = [name for name in FORCE_CHANNELS if name not in ch]
    if missing:
        raise InputFileError(f"force channel(s) {missing} not in the recording", file=run.run_dir / "recording.parquet")
    forces = np.vstack([ch[name].values for name in FORCE_CHANNELS])
    distance, odo_source = _odometry(run)
    speed = ch["speed"].values if "speed" in ch else None
    info = run.channel_map.run
    geometry = Geometry(info.start_chainage_m, info.direction, info.iws_offset_m)
    try:
        profile = estimate_profile(run.main.time_ns, forces, distance, speed, params, geometry, config)
    except ParameterError as exc:
        raise ParameterError(exc.problem, file=run.run_dir) from None
    return profile, odo_source


def estimate_run(run_dir: Path, params_path: Path | None = None, model: str = "halfcoach3", band: str = "D1") -> Path:
    """Estimate the profile of one run -> ``RUN_DIR/profile.parquet``."""
    run = load_run(run_dir)
    params = load_params(params_path)
    config = EstimateConfig(model=model, band=parse_band(band))
    profile, odo_source = compute_profile(run, params, config)
    reference_mm = np.full(profile.chainage_m.shape, np.nan)
    if run.reference is not None:
        level = 0.5 * (run.reference.left_mm + run.reference.right_mm)
        reference_mm = filter_reference(run.reference.chainage_m, level, profile.chainage_m, config.band, config.step_m)
    residual = np.abs(reference_mm) - np.abs(profile.estimate_mm)
    prov = (read_json_meta(read_parquet(run_dir / "recording.parquet").schema, META_PROVENANCE) or []) + [
        step("estimate", **config.to_dict(), params=params.to_dict(), odometry=odo_source, params_file=str(params_path) if params_path else None)
    ]
    meta = schema_metadata(table="profile", run=run.meta.get("run", {}) | {"run_id": run.run_id}, provenance=prov)
    table = pa.Table.from_arrays(
        [
            pa.array(profile.chainage_m),
            pa.array(profile.time_ns),
            pa.array(profile.speed_mps),
            pa.array(profile.valid),
            pa.array(profile.estimate_mm),
            pa.array(reference_mm),
            pa.array(residual),
        ],
        schema=PROFILE_SCHEMA.with_metadata(meta),
    )
    out = run_dir / PROFILE_FILE
    write_parquet(table, out)
    return out


@dataclass(frozen=True)
class ProfileTable:
    chainage_m: np.ndarray
    speed_mps: np.ndarray
    valid: np.ndarray
    estimate_mm: np.ndarray
    reference_mm: np.ndarray
    residual_mm: np.ndarray
    provenance: list[dict[str, Any]]


def load_profile(run_dir: Path) -> ProfileTable:
    path = run_dir / PROFILE_FILE
    if not path.exists():
        raise InputFileError("no profile.parquet: run `trackforce estimate` first", file=run_dir)
    t = read_parquet(path)
    col = lambda name: t.column(name).to_numpy(zero_copy_only=False)  # noqa: E731
    return ProfileTable(
        col("chainage_m"), col("speed_mps"), col("valid").astype(bool), col("estimate_mm"), col("reference_mm"), col("residual_mm"),
        read_json_meta(t.schema, META_PROVENANCE) or [],
    )


def report_run(run_dir: Path, figures: bool = True) -> dict[str, Any]:
    """Error analysis of an estimated run -> ``metrics.json`` (+ PNG figures)."""
    p = load_profile(run_dir)
    est_step = next((s for s in reversed(p.provenance) if s.get("step") == "estimate"), {})
    par = est_step.get("parameters", {})
    band = parse_band(par.get("band", "D1"))
    step_m = float(par.get("step_m", 0.25))
    valid = p.valid & np.isfinite(p.estimate_mm)
    metrics: dict[str, Any] = {
        "band": band.value,
        "model": par.get("model", "halfcoach3"),
        "params": par.get("params", {}),
        "length_m": float(p.chainage_m[-1] - p.chainage_m[0]) if p.chainage_m.size else 0.0,
        "speed_kmh_mean": float(np.nanmean(p.speed_mps[valid]) * 3.6) if valid.any() else float("nan"),
        "masked_share": float(1 - valid.mean()) if valid.size else 1.0,
        "has_reference": bool(np.isfinite(p.reference_mm).any()),
    }
    if metrics["has_reference"]:
        c = compare(p.reference_mm, np.where(valid, p.estimate_mm, np.nan), step_m, max_lag_m=10.0)
        metrics |= c.to_dict()
    else:
        metrics |= {k: None for k in ("r", "r2", "rmse_mm", "mean_abs_residual_mm", "lag_m")}
        metrics["note"] = "no reference in this run: estimate only, no error figures"
    out = run_dir / METRICS_FILE
    tmp = out.with_name(f".{out.name}.tmp-{os.getpid()}")
    tmp.write_text(json.dumps(metrics, indent=2, allow_nan=False if all(_finite(v) for v in metrics.values()) else True))
    tmp.replace(out)
    if figures and metrics["has_reference"]:
        from viz import figures as fig

        fdir = run_dir / "figures"
        fdir.mkdir(exist_ok=True)
        shifted = np.interp(p.chainage_m + metrics["lag_m"], p.chainage_m, np.where(valid, p.estimate_mm, np.nan))
        title = f"{run_dir.name}: {band.value}, R = {metrics['r']:.3f}, RMSE = {metrics['rmse_mm']:.2f} mm"
        fig.profile_overlay(fdir / "profile.png", p.chainage_m, p.reference_mm, shifted, title)
        fig.scatter(fdir / "scatter.png", p.reference_mm, shifted, metrics["r"])
        fig.spectra(fdir / "spectra.png", step_m, p.reference_mm, shifted, band.wavelengths_m)
    return metrics


def _finite(v: Any) -> bool:
    return not isinstance(v, float) or np.isfinite(v)


def view_series(run_dir: Path) -> tuple[np.ndarray, dict[str, np.ndarray], str]:
    p = load_profile(run_dir)
    series = {"profile/estimated": p.estimate_mm, "speed_kmh": p.speed_mps * 3.6}
    if np.isfinite(p.reference_mm).any():
        series = {"profile/measured": p.reference_mm, **series, "residual": p.residual_mm}
    band = next((s["parameters"].get("band", "D1") for s in reversed(p.provenance) if s.get("step") == "estimate"), "D1")
    return p.chainage_m, series, band


def view_run(run_dir: Path, save: Path | None = None, mode: str | None = None) -> str:
    from viz import rerun_replay

    chainage_m, series, band = view_series(run_dir)
    run_id = run_dir.name
    if save is not None:
        rerun_replay.save_rrd(save, run_id, chainage_m, series, band)
        return f"wrote {save}"
    return rerun_replay.stream_live(run_id, chainage_m, series, how=mode or "spawn", band=band)
