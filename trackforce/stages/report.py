"""``trackforce report RUN_DIR...|CAMPAIGN``: the error analysis of estimated
runs -> RUN_DIR/metrics.json, and a self-contained HTML report per run
(RUN_DIR/report.html, figures as PNG in RUN_DIR/figures/) and per campaign
(CAMPAIGN/report.html, CAMPAIGN/figures/); one table for all runs."""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from estimator.bands import parse_band
from estimator.metrics import compare
from schemas import atomic
from schemas.errors import InputFileError
from schemas.limits import TrackLimits, load_limits
from trackforce.stages.common import (
    METRICS_FILE,
    PROFILE_FILE,
    Echo,
    calibration_notes,
    load_profile,
    run_locked,
)
from trackforce.stages.report_html import (
    REPORT_FILE,
    analyse_run,
    summarise,
    write_campaign_report,
    write_run_report,
)
from trackforce.stages.report_summary import RunSummary, read_summary, write_summary
from trackforce.tables import metrics_table
from trackforce.vehicle import calibrated_on


def report_run(run_dir: Path, figures: bool = True, limits: TrackLimits | None = None) -> dict[str, Any]:
    """Error analysis of an estimated run -> ``metrics.json``; with ``figures``
    also the HTML report ``report.html`` and its PNG figures (``figures/``),
    severities and classes from ``limits`` (default: the example table).
    Holds the run's writer lock (:func:`trackforce.stages.common.run_locked`)."""
    with run_locked(run_dir):
        return _report_run(run_dir, figures, limits)


def _calibration_run(par: dict[str, Any], run_dir: Path) -> bool:
    """The estimate's own mark (it had the VEHICLE.toml and the run at hand); for a
    profile estimated before the mark was kept, the VEHICLE.toml looked up again."""
    if isinstance(par.get("calibration_run"), bool):
        return bool(par["calibration_run"])
    return bool(par.get("params_file")) and calibrated_on(Path(par["params_file"]), run_dir)


def _report_run(run_dir: Path, figures: bool, limits: TrackLimits | None) -> dict[str, Any]:
    p = load_profile(run_dir)
    par = p.estimate_step
    band = parse_band(par.get("band", "D1"))
    step_m = float(par.get("step_m", 0.25))
    valid = p.valid & np.isfinite(p.estimate_mm)
    metrics: dict[str, Any] = {
        "band": band.value,
        "model": par.get("model", "halfcoach3"),
        "params": par.get("params", {}),
        # where the parameters came from: the model's defaults or a VEHICLE.toml (e.g. from calibrate)
        "params_source": Path(par["params_file"]).name if par.get("params_file") else "defaults",
        # the parameters were fitted on this very run: its figures are in-sample (the paper's
        # Table 4 marks its run 1 "calibration")
        "calibration_run": _calibration_run(par, run_dir),
        "length_m": float(p.chainage_m[-1] - p.chainage_m[0]) if p.chainage_m.size else 0.0,
        "speed_kmh_mean": float(np.nanmean(p.speed_mps[valid]) * 3.6) if valid.any() else float("nan"),
        "masked_share": float(1 - valid.mean()) if valid.size else 1.0,
        # the assessed share run outside the speeds the calibration fitted D1 at (None: not known)
        "outside_calibration_share": par.get("outside_calibration_share"),
        "calibrated_kmh": par.get("calibrated_kmh"),  # the speeds it fitted D1 at (None: not known)
        # that share, the estimate's notes and calibrate's warnings, as sentences
        "calibration_notes": calibration_notes(par),
        "has_reference": bool(np.isfinite(p.reference_mm).any()),
        "streaming": bool(par.get("streaming", False)),
        "delay_m": float(par.get("delay_m", 0.0) or 0.0),
        "line_hz": par.get("line_hz"),
        "notches": par.get("notches"),
    }
    estimate = np.where(valid, p.estimate_mm, np.nan)
    if metrics["has_reference"]:
        metrics |= compare(p.reference_mm, estimate, step_m, max_lag_m=10.0).to_dict()
    else:
        metrics |= {k: None for k in ("r", "r2", "rmse_mm", "mean_abs_residual_mm", "lag_m")}
        metrics["note"] = "no reference in this run: estimate only, no error figures"
    atomic.write_text(
        run_dir / METRICS_FILE,
        json.dumps(metrics, indent=2, allow_nan=False if all(_finite(v) for v in metrics.values()) else True),
    )
    if figures:
        limits = limits or load_limits()
        analysis = analyse_run(run_dir, p, metrics, limits)
        summary = summarise(analysis)
        write_run_report(analysis, limits, summary)
        write_summary(summary, limits)  # for the campaign report (after metrics.json: its stamp is in it)
    return metrics


def campaign_summaries(
    campaign: Path, limits: TrackLimits, echo: Echo | None = None
) -> tuple[list[RunSummary], int]:
    """(the summary of every reported run of ``campaign``, how many were computed
    here): each run's ``report_summary.json`` where it describes the run as it
    is, else the run's analysis computed from its profile; each run read under
    its lock (``echo`` told if it has to wait)."""
    runs, _ = estimated_runs([campaign])
    out, computed = [], 0
    for r in runs:
        with run_locked(r, echo):
            if not (r / METRICS_FILE).exists():
                continue
            metrics = json.loads((r / METRICS_FILE).read_text())
            s = read_summary(r, metrics, limits)
            if s is None:
                s = summarise(analyse_run(r, load_profile(r), metrics, limits))
                computed += 1
        out.append(s)
    return out, computed


def report_campaign(
    campaign: Path,
    limits: TrackLimits | None = None,
    left_out: Mapping[str, str] | None = None,
    echo: Echo | None = None,
) -> Path:
    """``CAMPAIGN/report.html`` over the campaign's reported runs (their ``metrics.json``
    and the summaries their reports wrote, :mod:`trackforce.stages.report_summary`);
    ``left_out``: the runs it does not cover (run id -> why: a failed ingest, not
    estimated yet), named at its top, so a reader knows the campaign is not whole."""
    limits = limits or load_limits()
    summaries, _computed = campaign_summaries(campaign, limits, echo)
    if not summaries:
        raise InputFileError("no reported run in the campaign (run `trackforce report` on it)", file=campaign)
    shown = {s.run_id for s in summaries}
    return write_campaign_report(campaign, summaries, limits, dict(left_out or {}), shown)


def _finite(v: Any) -> bool:
    return not isinstance(v, float) or np.isfinite(v)


def estimated_runs(folders: Sequence[Path]) -> tuple[list[Path], list[Path]]:
    """(runs to report, runs not estimated yet): a run folder as given; a
    campaign folder (one with ``runs/``): each of its estimated runs."""
    runs: list[Path] = []
    skipped: list[Path] = []
    for d in folders:
        if (d / "runs").is_dir():
            candidates = sorted(
                p for p in (d / "runs").iterdir() if p.is_dir() and not p.name.startswith(".")
            )
            skipped += [p for p in candidates if not (p / PROFILE_FILE).exists()]
            runs += [p for p in candidates if (p / PROFILE_FILE).exists()]
        else:
            runs.append(d)
    return runs, skipped


def report(
    folders: Sequence[Path], figures: bool, echo: Echo, limits_path: Path | None = None
) -> list[tuple[str, dict[str, Any]]]:
    """The command: every run's metrics (+ HTML report and figures), one table,
    a campaign report for every campaign folder given, the runs left out on stderr."""
    limits = load_limits(limits_path)
    runs, skipped = estimated_runs(folders)
    rows = [(r.name, report_run(r, figures=figures, limits=limits)) for r in runs]
    if not rows:
        raise InputFileError(
            "no estimated run to report (run `trackforce estimate` first)", file=", ".join(map(str, folders))
        )
    echo(metrics_table(rows))
    if figures:
        for d in folders:
            if (d / "runs").is_dir():
                left_out = {s.name: "not estimated yet" for s in skipped if s.parent == d / "runs"}
                echo(f"wrote {report_campaign(d, limits, left_out, echo)}")
        if len(runs) == 1:
            echo(f"wrote {runs[0] / REPORT_FILE}")
    for s in skipped:
        echo(f"not reported (not estimated yet): {s}", err=True)
    return rows
