"""``trackforce calibrate``: fit a model's parameters on a run with a
reference, write them as a VEHICLE.toml that ``estimate --params`` reads."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path

import numpy as np

from estimator.bands import parse_band
from estimator.calibration import CalibrationResult, CalibrationRun, calibrate_runs
from estimator.profile import EstimateConfig, estimate_profile, filter_reference
from ingest.run_reader import load_run
from schemas import atomic
from schemas.errors import InputFileError, ParameterError
from trackforce.pipeline import load_vehicle, run_inputs


def _calibration_run(run_dir: Path, name: str, start: object, band: str) -> CalibrationRun:
    run = load_run(run_dir)
    if run.reference is None:
        raise InputFileError("no reference.parquet: calibration needs the optical TG reference", file=run_dir)
    x = run_inputs(run)
    config = EstimateConfig(model=name, band=parse_band(band), wheel_circumference_m=x.circumference_m)
    try:
        grid = estimate_profile(x.time_ns, x.forces_n, x.distance_m, x.speed_mps, start, x.geometry, config)
    except ParameterError as exc:
        raise ParameterError(exc.problem, file=run_dir) from None
    config = replace(config, line_hz=grid.line_hz)  # detected once
    level = 0.5 * (run.reference.left_mm + run.reference.right_mm)
    ref = filter_reference(run.reference.chainage_m, level, grid.chainage_m, config.band, config.step_m)
    return CalibrationRun(x.time_ns, x.forces_n, x.distance_m, x.speed_mps, x.geometry, config, grid, ref)


def calibrate_run(
    run_dir: Path | Sequence[Path],
    model: str | None = None,
    params_path: Path | None = None,
    band: str = "D1",
    fit: tuple[str, ...] | None = None,
) -> CalibrationResult:
    """Fit the model on ``run_dir`` (it needs a reference), from ``params_path`` or
    the defaults.  Several run folders are fitted together, one parameter set for all."""
    dirs = [run_dir] if isinstance(run_dir, Path) else list(run_dir)
    name, start = load_vehicle(params_path, model)
    runs = [_calibration_run(d, name, start, band) for d in dirs]
    try:
        return calibrate_runs(runs, start=start, names=fit)
    except ParameterError as exc:
        raise ParameterError(exc.problem, file=", ".join(map(str, dirs))) from None


def vehicle_toml(result: CalibrationResult, run_dir: Path | Sequence[Path]) -> str:
    """The VEHICLE.toml text: model, [params], and the fit as comments and a [calibration] table."""
    dirs = [run_dir] if isinstance(run_dir, Path) else list(run_dir)
    lines = [
        f"# vehicle parameters fitted by `trackforce calibrate` on {', '.join(map(str, dirs))}",
        f"# R {result.r_start:.4f} -> {result.r_fit:.4f}, RMSE {result.rmse_start_mm:.3f} -> {result.rmse_fit_mm:.3f} mm",
        f'model = "{result.model}"',
        "",
        "[params]",
    ]
    fitted = {f.name: f for f in result.fitted}
    for k, v in result.params.to_dict().items():
        f = fitted.get(k)
        note = f"  # {result.params.unit(k)}"
        if f is not None:
            note += f", +/- {f.sd:.3g} (1 sd)"
            if f.at_bound:
                note += ", AT BOUND: poorly identified"
            elif f.sd > f.value:
                note += ", poorly identified (sd > value)"
        else:
            note += ", not fitted"
        lines.append(f"{k} = {v!r}{note}")
    lines += [
        "",
        "[calibration]",
        "runs = [" + ", ".join(f'"{d}"' for d in dirs) + "]",
        f"r_start = {result.r_start!r}",
        f"r_fit = {result.r_fit!r}",
        f"rmse_start_mm = {result.rmse_start_mm!r}",
        f"rmse_fit_mm = {result.rmse_fit_mm!r}",
        f"lag_m = {result.lag_m!r}",
        f"at_bound = {result.at_bound!r}".replace("'", '"'),
        "",
    ]
    return "\n".join(lines)


def write_vehicle(result: CalibrationResult, run_dir: Path | Sequence[Path], out: Path) -> Path:
    return atomic.write_text(out, vehicle_toml(result, run_dir))


def calibration_report(result: CalibrationResult) -> str:
    """A terminal table of the fit."""
    rows = [
        f"model {result.model}: R {result.r_start:.4f} -> {result.r_fit:.4f} "
        f"(gain {result.r_fit - result.r_start:+.4f}), RMSE {result.rmse_start_mm:.3f} -> {result.rmse_fit_mm:.3f} mm, "
        f"{result.evaluations} evaluations in {result.elapsed_s:.1f} s"
    ]
    rows.append(f"{'parameter':10} {'start':>11} {'fitted':>11} {'+/- 1 sd':>10}  unit")
    for f in result.fitted:
        flag = (
            "  AT BOUND (poorly identified)"
            if f.at_bound
            else "  poorly identified (sd > value)"
            if f.sd > f.value
            else ""
        )
        rows.append(f"{f.name:10} {f.start:11.4g} {f.value:11.4g} {f.sd:10.2g}  {f.unit}{flag}")
    if not np.isfinite(result.r_fit) or not result.success:
        rows.append(f"warning: the optimiser says: {result.message}")
    return "\n".join(rows)
