"""One function per stage of a run: estimate, report, view.  Each reads
its inputs from the run folder, calls the pure libraries, and writes its
outputs atomically."""

from __future__ import annotations

import json
import tomllib
import warnings
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa

from estimator.bands import parse_band
from estimator.metrics import compare
from estimator.models import DEFAULT_MODEL, default_params, get_model
from estimator.odometry import distance_from_speed, distance_from_tacho
from estimator.params import HalfCoach3Params, _PositiveParams
from estimator.profile import (
    EstimateConfig,
    Geometry,
    Profile,
    StreamingEstimator,
    estimate_profile,
    filter_reference,
    resolve_line,
    sample_rate_hz,
)
from ingest.channel_map import FORCE_CHANNELS
from ingest.parquet_io import read_parquet, write_parquet
from ingest.provenance import step
from ingest.run_reader import RunData, load_run
from schemas import atomic
from schemas.errors import ConfigError, InputFileError, ParameterError
from schemas.tables import META_PROVENANCE, PROFILE_SCHEMA, read_json_meta, schema_metadata

PROFILE_FILE = "profile.parquet"
METRICS_FILE = "metrics.json"


def load_vehicle(path: Path | None, model: str | None = None) -> tuple[str, _PositiveParams]:
    """(model name, parameters) from a VEHICLE.toml: ``model = "..."`` and a
    ``[params]`` table (or top-level keys).  ``model`` given here must agree
    with the file's; without a file, the model's defaults (Table 2 derived)."""
    if path is None:
        name = model or DEFAULT_MODEL
        return name, default_params(name)
    try:
        doc = tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise ConfigError("parameter file not found", file=path) from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise ConfigError(f"not valid TOML: {exc}", file=path) from None
    file_model = doc.get("model")
    if file_model is not None and model is not None and file_model != model:
        raise ConfigError(
            f"parameters are for model {file_model!r}, but --model {model!r} was asked", file=path
        )
    values = doc.get("params", {k: v for k, v in doc.items() if not isinstance(v, dict) and k != "model"})
    name = model or file_model or _model_of(values, path)
    try:
        return name, get_model(name).params_type.from_mapping(values, where=str(path))
    except ParameterError as exc:
        raise ParameterError(exc.problem, file=path) from None


def _model_of(values: dict[str, Any], path: Path) -> str:
    """The one model whose parameter names hold every key of a file that names no model."""
    from estimator.models import MODELS

    fits = [m for m in MODELS if set(values) <= set(get_model(m).params_type.names())]
    if len(fits) == 1 or (fits and not values):
        return fits[0]
    if not fits:
        raise ConfigError(
            f"unknown parameter(s) {sorted(values)}: no model has them all; name the model with "
            f'model = "..." (one of {", ".join(MODELS)})',
            file=path,
        )
    raise ConfigError(f'parameters fit models {fits}: add model = "..." to say which', file=path)


def load_params(path: Path | None) -> HalfCoach3Params:
    """The paper's parameters from a TOML file (kept for the skeleton's callers)."""
    _, p = load_vehicle(path, "halfcoach3")
    assert isinstance(p, HalfCoach3Params)
    return p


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
        if good.size < 2:
            raise InputFileError(
                "the odometer channel has no valid samples", file=run.run_dir, channel="odometer"
            )
        d = np.interp(np.arange(d.size), good, d[good])
        return d - d[0], "odometer"
    if "speed" in ch and np.isfinite(ch["speed"].values).any():
        warnings.warn(
            f"{run.run_dir}: no tacho or odometer: distance integrated from speed (drifts with speed error)",
            stacklevel=2,
        )
        return distance_from_speed(
            run.main.time_ns, ch["speed"].values
        ), "speed (integrated: no tacho or odometer)"
    raise InputFileError("no odometry: the run has neither tacho, odometer nor speed", file=run.run_dir)


def wheel_circumference_m(run: RunData) -> float | None:
    """Odometer metres per wheel revolution, from the tacho's nominal diameter."""
    spec = run.channel_map.channels.get("tacho")
    if spec is None or spec.wheel_diameter_m is None:
        return None
    return float(np.pi * spec.wheel_diameter_m)


@dataclass(frozen=True)
class RunInputs:
    """A run's arrays, ready for the estimator (SI)."""

    time_ns: np.ndarray
    forces_n: np.ndarray  # (4, n)
    distance_m: np.ndarray
    speed_mps: np.ndarray | None
    geometry: Geometry
    odometry: str
    circumference_m: float | None


def run_inputs(run: RunData) -> RunInputs:
    ch = run.main.channels
    missing = [name for name in FORCE_CHANNELS if name not in ch]
    if missing:
        raise InputFileError(
            f"force channel(s) {missing} not in the recording", file=run.run_dir / "recording.parquet"
        )
    forces = np.vstack([ch[name].values for name in FORCE_CHANNELS]).astype(np.float64)
    distance, odo_source = _odometry(run)
    speed = ch["speed"].values.astype(np.float64) if "speed" in ch else None
    info = run.channel_map.run
    geometry = Geometry(info.start_chainage_m, info.direction, info.iws_offset_m)
    return RunInputs(
        run.main.time_ns, forces, distance, speed, geometry, odo_source, wheel_circumference_m(run)
    )


def compute_profile(
    run: RunData,
    params: _PositiveParams,
    config: EstimateConfig,
    *,
    causal: bool = False,
    chunk_s: float | None = None,
) -> tuple[Profile, str]:
    """The profile of a run; ``chunk_s`` streams it in chunks of that many seconds (causal)."""
    x = run_inputs(run)
    if config.wheel_circumference_m is None and x.circumference_m is not None:
        config = replace(config, wheel_circumference_m=x.circumference_m)
    try:
        if chunk_s is None:
            profile = estimate_profile(
                x.time_ns, x.forces_n, x.distance_m, x.speed_mps, params, x.geometry, config, causal=causal
            )
        else:
            profile = stream_profile(x, params, config, chunk_s)
    except ParameterError as exc:
        raise ParameterError(exc.problem, file=run.run_dir) from None
    return profile, x.odometry


def stream_profile(x: RunInputs, params: _PositiveParams, config: EstimateConfig, chunk_s: float) -> Profile:
    """Feed the run to a :class:`StreamingEstimator` chunk by chunk, as on board."""
    if not chunk_s > 0:
        raise ConfigError(f"chunk length {chunk_s!r} s must be > 0")
    fs = sample_rate_hz(x.time_ns)
    if (
        config.line_hz == "auto"
    ):  # on board the line is known from an earlier run; here: from the first minute
        n0 = min(x.time_ns.size, int(60 * fs))
        line = resolve_line(config, config.spec.inputs(x.forces_n[:, :n0]), fs)
        config = replace(config, line_hz=line)
    st = StreamingEstimator(params, x.geometry, config, fs)
    n = max(int(round(chunk_s * fs)), 1)
    chunks = [
        st.push(
            x.time_ns[i : i + n],
            x.forces_n[:, i : i + n],
            x.distance_m[i : i + n],
            None if x.speed_mps is None else x.speed_mps[i : i + n],
        )
        for i in range(0, x.time_ns.size, n)
    ]
    chunks.append(st.finish())
    return st.assemble(chunks)


def estimate_run(
    run_dir: Path,
    params_path: Path | None = None,
    model: str | None = None,
    band: str = "D1",
    *,
    streaming: bool = False,
    chunk_s: float = 1.0,
    notches: bool | None = None,
) -> Path:
    """Estimate the profile of one run -> ``RUN_DIR/profile.parquet``.

    streaming: the causal on-board computation, fed in chunks of ``chunk_s``
    seconds; its known delay is in the provenance and in metrics.json.
    """
    run = load_run(run_dir)
    model_name, params = load_vehicle(params_path, model)
    config = EstimateConfig(model=model_name, band=parse_band(band), notches=notches)
    profile, odo_source = compute_profile(run, params, config, chunk_s=chunk_s if streaming else None)
    reference_mm = np.full(profile.chainage_m.shape, np.nan)
    if run.reference is not None:
        level = 0.5 * (run.reference.left_mm + run.reference.right_mm)
        reference_mm = filter_reference(
            run.reference.chainage_m,
            level,
            profile.chainage_m,
            config.band,
            config.step_m,
            zero_phase=not streaming,
            direction=run.channel_map.run.direction,
        )
    residual = np.abs(reference_mm) - np.abs(profile.estimate_mm)
    prov = (read_json_meta(read_parquet(run_dir / "recording.parquet").schema, META_PROVENANCE) or []) + [
        step(
            "estimate",
            **(profile.config.to_dict() | {"line_hz": profile.line_hz}),
            params=params.to_dict(),
            odometry=odo_source,
            params_file=str(params_path) if params_path else None,
            streaming=streaming,
            chunk_s=chunk_s if streaming else None,
            delay_m=profile.delay_m,
            masked_share=profile.masked_share,
            notes=profile.notes,
        )
    ]
    meta = schema_metadata(
        table="profile", run=run.meta.get("run", {}) | {"run_id": run.run_id}, provenance=prov
    )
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
    time_ns: np.ndarray | None = None  # the run clock at each grid point


def load_profile(run_dir: Path) -> ProfileTable:
    path = run_dir / PROFILE_FILE
    if not path.exists():
        raise InputFileError("no profile.parquet: run `trackforce estimate` first", file=run_dir)
    t = read_parquet(path)
    col = lambda name: t.column(name).to_numpy(zero_copy_only=False)  # noqa: E731
    return ProfileTable(
        col("chainage_m"),
        col("speed_mps"),
        col("valid").astype(bool),
        col("estimate_mm"),
        col("reference_mm"),
        col("residual_mm"),
        read_json_meta(t.schema, META_PROVENANCE) or [],
        col("time_ns").astype(np.int64),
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
        # where the parameters came from: the model's defaults or a VEHICLE.toml (e.g. from calibrate)
        "params_source": Path(par["params_file"]).name if par.get("params_file") else "defaults",
        "length_m": float(p.chainage_m[-1] - p.chainage_m[0]) if p.chainage_m.size else 0.0,
        "speed_kmh_mean": float(np.nanmean(p.speed_mps[valid]) * 3.6) if valid.any() else float("nan"),
        "masked_share": float(1 - valid.mean()) if valid.size else 1.0,
        "has_reference": bool(np.isfinite(p.reference_mm).any()),
        "streaming": bool(par.get("streaming", False)),
        "delay_m": float(par.get("delay_m", 0.0) or 0.0),
        "line_hz": par.get("line_hz"),
        "notches": par.get("notches"),
    }
    if metrics["has_reference"]:
        c = compare(p.reference_mm, np.where(valid, p.estimate_mm, np.nan), step_m, max_lag_m=10.0)
        metrics |= c.to_dict()
    else:
        metrics |= {k: None for k in ("r", "r2", "rmse_mm", "mean_abs_residual_mm", "lag_m")}
        metrics["note"] = "no reference in this run: estimate only, no error figures"
    out = run_dir / METRICS_FILE
    atomic.write_text(
        out,
        json.dumps(metrics, indent=2, allow_nan=False if all(_finite(v) for v in metrics.values()) else True),
    )
    if figures and metrics["has_reference"]:
        from viz import figures as fig

        fdir = run_dir / "figures"
        fdir.mkdir(exist_ok=True)
        shifted = np.interp(
            p.chainage_m + metrics["lag_m"], p.chainage_m, np.where(valid, p.estimate_mm, np.nan)
        )
        title = f"{run_dir.name}: {band.value}, R = {metrics['r']:.3f}, RMSE = {metrics['rmse_mm']:.2f} mm"
        fig.profile_overlay(fdir / "profile.png", p.chainage_m, p.reference_mm, shifted, title)
        fig.scatter(
            fdir / "scatter.png",
            p.reference_mm,
            shifted,
            metrics["r"],
            title=f"{run_dir.name}, {band.value}:",
        )
        fig.spectra(
            fdir / "spectra.png",
            step_m,
            p.reference_mm,
            shifted,
            band.wavelengths_m,
            title=f"{run_dir.name}: amplitude spectra, measured vs estimated",
            band_name=band.value,
        )
    return metrics


def _finite(v: Any) -> bool:
    return not isinstance(v, float) or np.isfinite(v)


def view_series(run_dir: Path) -> tuple[np.ndarray, dict[str, np.ndarray], str]:
    p = load_profile(run_dir)
    series = {"profile/estimated": p.estimate_mm, "speed_kmh": p.speed_mps * 3.6}
    if np.isfinite(p.reference_mm).any():
        series = {"profile/measured": p.reference_mm, **series, "residual": p.residual_mm}
    band = next(
        (s["parameters"].get("band", "D1") for s in reversed(p.provenance) if s.get("step") == "estimate"),
        "D1",
    )
    return p.chainage_m, series, band


def view_run(run_dir: Path, save: Path | None = None, mode: str | None = None) -> str:
    from viz import rerun_replay

    chainage_m, series, band = view_series(run_dir)
    run_id = run_dir.name
    if save is not None:
        rerun_replay.save_rrd(save, run_id, chainage_m, series, band)
        return f"wrote {save}"
    return rerun_replay.stream_live(run_id, chainage_m, series, how=mode or "spawn", band=band)
