"""``trackforce calibrate RUN_DIR...``: fit a model's parameters on runs with a
reference, write them as a VEHICLE.toml that ``estimate --params`` reads."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

from estimator.bands import parse_band
from estimator.batch import batch_inputs, estimate_prepared, estimate_profile
from estimator.calibration import (
    CalibrationResult,
    CalibrationRun,
    IntervalMethod,
    cal_rate_hz,
    calibrate_runs,
    fit_equalizer_runs,
    static_load_n,
)
from estimator.correction import EqualizerSettings, equalize_default
from estimator.gridding import to_grid
from estimator.lines import LineHandling
from estimator.models import VehicleParams
from estimator.profile import EstimateConfig, line_settings
from estimator.reference import filter_reference, reference_level
from schemas.errors import InputFileError, ParameterError
from trackforce.stages.common import Echo, load_inputs, run_locked, writable_file
from trackforce.tables import calibration_table
from trackforce.vehicle import equalizer_summary, load_vehicle, write_vehicle


def _calibration_run(
    run_dir: Path, name: str, start: VehicleParams, band: str, lines: dict[str, Any]
) -> CalibrationRun:
    with run_locked(run_dir):  # not while an ingest --force replaces the run
        run, x = load_inputs(run_dir)
    if run.reference is None:
        raise InputFileError("no reference.parquet: calibration needs the optical TG reference", file=run_dir)
    config = EstimateConfig(
        model=name, band=parse_band(band), wheel_circumference_m=x.circumference_m, **lines
    )
    geometry = x.geometry
    try:
        if config.model_rate_hz is None:  # the estimate at the recording's rate, the fit at CAL_RATE_HZ
            grid = estimate_profile(x.time_ns, x.forces_n, x.distance_m, x.speed_mps, start, geometry, config)
        load = static_load_n(x.forces_n)  # before the preparation overwrites the forces
        # memory: the recording's arrays are the preparation's working space, then dropped
        prepared = batch_inputs(
            x.time_ns,
            x.forces_n,
            x.distance_m,
            x.speed_mps,
            start,
            config,
            model_rate_hz=cal_rate_hz(config),
            overwrite_input=True,
        )
        del x
        if config.model_rate_hz is not None:  # one preparation for the estimate and the fit
            grid = estimate_prepared(prepared, start, geometry, config)
    except ParameterError as exc:
        raise ParameterError(exc.problem, file=run_dir) from None
    config = replace(config, line_hz=grid.line_hz)  # detected once
    level = reference_level(run.reference.left_mm, run.reference.right_mm)
    ref = filter_reference(run.reference.chainage_m, level, grid.chainage_m, config.band, config.step_m)
    level_on_grid = to_grid(run.reference.chainage_m, level, grid.chainage_m)
    return CalibrationRun(None, None, None, None, geometry, config, grid, ref, level_on_grid, prepared, load)


def calibration_runs(
    run_dir: Path | Sequence[Path],
    model: str | None = None,
    params_path: Path | None = None,
    band: str = "D1",
    lines: dict[str, Any] | None = None,
) -> tuple[VehicleParams, list[CalibrationRun]]:
    """The start parameters and the prepared calibration runs of ``run_dir`` (one or
    several folders); ``lines``: :func:`estimator.profile.line_settings` (None: the defaults)."""
    dirs = [run_dir] if isinstance(run_dir, Path) else list(run_dir)
    name, start = load_vehicle(params_path, model)
    return start, [_calibration_run(d, name, start, band, lines or {}) for d in dirs]


def calibrate_run(
    run_dir: Path | Sequence[Path],
    model: str | None = None,
    params_path: Path | None = None,
    band: str = "D1",
    fit: tuple[str, ...] | None = None,
    *,
    bounded: bool = True,
    lines: bool | None = None,
    line_handling: LineHandling | None = None,
    equalize: bool | None = None,
    equalizer: EqualizerSettings | None = None,
    multi_start: bool = True,
    intervals: IntervalMethod = "factors",
) -> CalibrationResult:
    """Fit the model on ``run_dir`` (it needs a reference), from ``params_path`` or
    the defaults.  Several run folders are fitted together, one parameter set for all.
    ``multi_start``: :func:`estimator.calibration.calibrate_runs`'s (False: the single fit
    from the start, for callers whose subject is not the fit's mode).
    lines, line_handling: the time-domain line removal of the inputs (the
    estimate's preparation; None: the model's default, as ``estimate`` runs it).
    ``equalize`` (None: :func:`estimator.correction.equalize_default`, on for the default model): then fit the output correction too
    (:func:`estimator.calibration.fit_equalizer_runs`, ``equalizer`` its settings).
    ``intervals``: how the 68 / 95 % intervals are built ("factors": the local sd scaled by the
    model's measured factors; "profile": each parameter's profile likelihood, several times the
    fit's cost; the fitted parameters are the same)."""
    dirs = [run_dir] if isinstance(run_dir, Path) else list(run_dir)
    start, runs = calibration_runs(dirs, model, params_path, band, line_settings(lines, line_handling))
    try:
        result = calibrate_runs(
            runs, start=start, names=fit, bounded=bounded, multi_start=multi_start, intervals=intervals
        )
        if equalize_default(result.model) if equalize is None else equalize:
            result = replace(
                result, equalizer=fit_equalizer_runs(runs, result.params, result.lag_m, equalizer)
            )
        return result
    except ParameterError as exc:
        raise ParameterError(exc.problem, file=", ".join(map(str, dirs))) from None


def calibrate(
    run_dirs: Sequence[Path],
    out: Path,
    model: str | None,
    params_path: Path | None,
    band: str,
    echo: Echo,
    equalize: bool | None = None,
    intervals: IntervalMethod = "factors",
) -> Path:
    """The command: fit, print the fit's table, write ``out`` (checked before the work)."""
    writable_file(out, "--out")
    result = calibrate_run(list(run_dirs), model, params_path, band, equalize=equalize, intervals=intervals)
    echo(calibration_table(result))
    if result.equalizer is not None:
        echo(equalizer_summary(result.equalizer))
    path = write_vehicle(result, list(run_dirs), out)
    echo(f"wrote {path}")
    return path
