"""The steps of a campaign, as the tasks a Dask worker runs.

A task receives paths and parameters (a :class:`RunTask`, a
:class:`Settings`) and the small :class:`Outcome` of the step before it,
never arrays: it reads its inputs from disk and writes its outputs there,
through the stage functions that the single-run commands use.  It never
raises: a refused input or an internal error becomes a ``failed`` outcome
(isolated: the run's later steps are ``blocked``, other runs go on).
Whether a step can be skipped is decided here, on the worker, from its key
(:mod:`trackforce.campaign.keys`).
"""

from __future__ import annotations

import contextlib
import re
import shutil
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from schemas import atomic
from trackforce.campaign.keys import FileStamp, StepLog, sha256_file, step_key
from trackforce.campaign.outcome import Outcome, Status, Step, blocked, cpu_timed, failed
from trackforce.campaign.sources import is_url, local_copy

CALIBRATION_DIR = "calibration"
VEHICLE_FILE = "VEHICLE.toml"
DATASET_DIR = "dataset"


@dataclass(frozen=True)
class RunTask:
    """One run's inputs, as paths (strings travel to any worker)."""

    run_id: str
    raw: tuple[str, ...]
    map: str
    reference: str | None
    out: str  # the campaign output folder (CAMPAIGN/runs/<id>/ is written)
    rehash: bool = False

    @property
    def run_dir(self) -> Path:
        return Path(self.out) / "runs" / self.run_id


@dataclass(frozen=True)
class Settings:
    """The estimate's parameters, the same for every run of a campaign."""

    params: str | None  # VEHICLE.toml, or None: the model's defaults (or the calibration's output)
    model: str | None
    band: str = "D1"
    figures: bool = True  # PNG figures and the HTML reports
    limits: str | None = None  # limit table (TOML) for sections and defects; None: the example table


def _reference_source(task: RunTask) -> str | None:
    """The reference the run is ingested with: the manifest's (path or URL), else the
    channel map's [reference] file."""
    if task.reference:
        return task.reference
    from ingest.channel_map import load_channel_map

    cmap = load_channel_map(Path(task.map))
    if cmap.reference is not None and cmap.reference.file:
        return str(Path(task.map).parent / cmap.reference.file)
    return None


def _clean_leftovers(run_dir: Path) -> None:
    """Remove what an earlier, killed attempt at this run left: its temporaries
    beside ``run_dir`` and inside it.

    Only this run's: the campaign lock allows one ``run`` command at a time and
    a run's steps run one after the other, so any temporary of this run is
    from a dead attempt, whatever host it ran on.  (``atomic.clean_stale`` on
    the whole ``runs/`` folder would judge other runs' temporaries by a PID
    that means nothing on another host of a cluster.)"""
    own = re.compile(rf"\.{re.escape(run_dir.name)}\.(?:tmp|old)-\d+-[A-Za-z0-9_]+")
    leftovers = [p for p in _entries(run_dir.parent) if atomic.is_temporary(p) and own.fullmatch(p.name)]
    leftovers += [p for p in _entries(run_dir) if atomic.is_temporary(p)]
    for p in leftovers:
        if p.is_dir() and not p.is_symlink():
            shutil.rmtree(p, ignore_errors=True)
        else:
            p.unlink(missing_ok=True)


def _entries(folder: Path) -> list[Path]:
    try:
        return list(folder.iterdir())
    except OSError:
        return []


@cpu_timed
def ingest_step(task: RunTask) -> Outcome:
    """Ingest the run's raw file(s) into ``RUN/``, unless its key is already recorded.

    Sources named by URL are copied to this worker only when their content
    must be read (new or changed since their sha256 was recorded, or to ingest)."""
    t0 = time.perf_counter()
    run_dir = task.run_dir
    try:
        _clean_leftovers(run_dir)
        log = StepLog(run_dir)
        known = log.info(Step.INGEST).get("sources", [])
        with contextlib.ExitStack() as stack:
            copies: dict[str, Path] = {}

            def local(source: str) -> Path:
                if not is_url(source):
                    return Path(source)
                if source not in copies:
                    copies[source] = stack.enter_context(local_copy(source))
                return copies[source]

            sources = [FileStamp.of(p, known, task.rehash, local) for p in task.raw]
            ref = _reference_source(task)
            ref_stamp = (
                FileStamp.of(ref, known, task.rehash, local)
                if ref and (is_url(ref) or Path(ref).is_file())
                else None
            )
            key = step_key(
                Step.INGEST,
                run_id=task.run_id,
                sources=[s.sha256 for s in sources],
                map=sha256_file(Path(task.map)),
                reference=ref_stamp.sha256 if ref_stamp else None,
            )
            if log.done(Step.INGEST, key, [run_dir / "run.json", run_dir / "recording.parquet"]):
                return Outcome(
                    Step.INGEST,
                    task.run_id,
                    Status.SKIPPED,
                    key,
                    "same sources, map and reference",
                    seconds=time.perf_counter() - t0,
                )
            from ingest.run_folder import ingest_run

            result = ingest_run(
                [local(r) for r in task.raw],  # several: consecutive parts of one run
                Path(task.map),
                Path(task.out),
                reference_path=local(ref) if ref else None,
                run_id=task.run_id,
                force=True,
            )
        stamps = sources + ([ref_stamp] if ref_stamp else [])
        StepLog(run_dir).record(Step.INGEST, key, sources=[s.to_dict() for s in stamps])
        return Outcome(
            Step.INGEST,
            task.run_id,
            Status.DONE,
            key,
            "; ".join(result.warnings),
            seconds=time.perf_counter() - t0,
        )
    except Exception as exc:  # isolated: reported, never raised to the scheduler
        return failed(Step.INGEST, task.run_id, exc, t0)


@dataclass(frozen=True)
class CalibrationTask:
    run_ids: tuple[str, ...]
    out: str
    settings: Settings

    @property
    def vehicle(self) -> Path:
        return Path(self.out) / CALIBRATION_DIR / VEHICLE_FILE


@cpu_timed
def calibrate_step(task: CalibrationTask, *ingested: Outcome) -> Outcome:
    """Fit the model on the calibration runs -> ``CAMPAIGN/calibration/VEHICLE.toml``."""
    t0 = time.perf_counter()
    bad = [o.run_id for o in ingested if not o.ok]
    if bad:
        return blocked(Step.CALIBRATE, None, f"calibration run(s) {', '.join(map(str, bad))} not ingested")
    try:
        s = task.settings
        key = step_key(
            Step.CALIBRATE,
            runs={o.run_id: o.key for o in ingested},
            params=sha256_file(Path(s.params)) if s.params else None,
            model=s.model,
            band=s.band,
        )
        out = Path(task.out)
        log = StepLog(out)
        if log.done(Step.CALIBRATE, key, [task.vehicle]):
            return Outcome(
                Step.CALIBRATE,
                None,
                Status.SKIPPED,
                key,
                "same runs and starting parameters",
                seconds=time.perf_counter() - t0,
                info=log.info(Step.CALIBRATE).get("fit", {}),
            )
        from trackforce.stages.calibrate import calibrate_run
        from trackforce.vehicle import write_vehicle

        dirs = [out / "runs" / r for r in task.run_ids]
        result = calibrate_run(dirs, s.model, Path(s.params) if s.params else None, s.band)
        task.vehicle.parent.mkdir(exist_ok=True)
        write_vehicle(result, dirs, task.vehicle)
        fit = {"model": result.model, "r_start": result.r_start, "r_fit": result.r_fit}
        log.record(Step.CALIBRATE, key, fit=fit)
        return Outcome(Step.CALIBRATE, None, Status.DONE, key, seconds=time.perf_counter() - t0, info=fit)
    except Exception as exc:
        return failed(Step.CALIBRATE, None, exc, t0)


@cpu_timed
def estimate_step(
    task: RunTask, settings: Settings, ingested: Outcome, calibrated: Outcome | None = None
) -> Outcome:
    """Estimate the run's profile -> ``RUN/profile.parquet`` (with the calibration's
    parameters when the campaign calibrates)."""
    t0 = time.perf_counter()
    if not ingested.ok:
        return blocked(Step.ESTIMATE, task.run_id, "not ingested", ingested)
    if calibrated is not None and not calibrated.ok:
        return blocked(Step.ESTIMATE, task.run_id, "the calibration failed", calibrated)
    try:
        params = (
            Path(task.out) / CALIBRATION_DIR / VEHICLE_FILE
            if calibrated is not None
            else Path(settings.params)
            if settings.params
            else None
        )
        key = step_key(
            Step.ESTIMATE,
            ingest=ingested.key,
            params=sha256_file(params) if params is not None else None,
            model=settings.model,
            band=settings.band,
        )
        log = StepLog(task.run_dir)
        from trackforce.stages.common import PROFILE_FILE
        from trackforce.stages.estimate import estimate_run

        if log.done(Step.ESTIMATE, key, [task.run_dir / PROFILE_FILE]):
            return Outcome(
                Step.ESTIMATE,
                task.run_id,
                Status.SKIPPED,
                key,
                "same recording and parameters",
                seconds=time.perf_counter() - t0,
            )
        from trackforce.stages.common import run_locked

        with run_locked(task.run_dir):
            estimate_run(task.run_dir, params, settings.model, settings.band)
        log.record(Step.ESTIMATE, key)
        return Outcome(Step.ESTIMATE, task.run_id, Status.DONE, key, seconds=time.perf_counter() - t0)
    except Exception as exc:
        return failed(Step.ESTIMATE, task.run_id, exc, t0)


_SUMMARY_KEYS = (
    "r",
    "r2",
    "rmse_mm",
    "mean_abs_residual_mm",
    "lag_m",
    "speed_kmh_mean",
    "length_m",
    "model",
    "calibration_run",
)


@cpu_timed
def report_step(task: RunTask, settings: Settings, estimated: Outcome) -> Outcome:
    """The run's error analysis -> ``RUN/metrics.json`` and figures."""
    t0 = time.perf_counter()
    if not estimated.ok:
        return blocked(Step.REPORT, task.run_id, "not estimated", estimated)
    try:
        key = step_key(
            Step.REPORT, estimate=estimated.key, figures=settings.figures, limits=_limits_sha(settings)
        )
        log = StepLog(task.run_dir)
        from trackforce.stages.common import METRICS_FILE
        from trackforce.stages.report import report_run

        if log.done(Step.REPORT, key, [task.run_dir / METRICS_FILE]):
            return Outcome(
                Step.REPORT,
                task.run_id,
                Status.SKIPPED,
                key,
                "same profile",
                seconds=time.perf_counter() - t0,
                info=log.info(Step.REPORT).get("metrics", {}),
            )
        from schemas.limits import load_limits

        limits = load_limits(_limits(settings))
        metrics = report_run(task.run_dir, figures=settings.figures, limits=limits)
        summary = {k: metrics.get(k) for k in _SUMMARY_KEYS}
        log.record(Step.REPORT, key, metrics=summary)
        return Outcome(
            Step.REPORT, task.run_id, Status.DONE, key, seconds=time.perf_counter() - t0, info=summary
        )
    except Exception as exc:
        return failed(Step.REPORT, task.run_id, exc, t0)


def _limits_sha(settings: Settings) -> str | None:
    return sha256_file(Path(settings.limits)) if settings.limits else None


@dataclass(frozen=True)
class CampaignTask:
    """The campaign's own steps after every run: its folder and parameters."""

    out: str
    settings: Settings

    @property
    def dataset(self) -> Path:
        return Path(self.out) / DATASET_DIR


def _reported(reports: tuple[Outcome, ...]) -> dict[str, str | None]:
    return {str(o.run_id): o.key for o in reports if o.ok}


def _over_complete_runs(
    step: Step,
    task: CampaignTask,
    reports: tuple[Outcome, ...],
    output: Path,
    make: Callable[[], dict[str, Any]],
    **more_key: Any,
) -> Outcome:
    """A campaign step over the runs that are complete: skipped when its key (their
    report keys, the limit table) is recorded and ``output`` exists, else ``make()``
    (which returns what to record and report); ``more_key``: what else its output
    depends on (the campaign report: the runs it leaves out, and why)."""
    t0 = time.perf_counter()
    runs = _reported(reports)
    if not runs:
        return blocked(step, None, "no run is complete")
    try:
        key = step_key(step, runs=runs, limits=_limits_sha(task.settings), **more_key)
        log = StepLog(Path(task.out))
        if log.done(step, key, [output]):
            info = {k: v for k, v in log.info(step).items() if k not in ("key", "trackforce_version")}
            return Outcome(
                step, None, Status.SKIPPED, key, "same runs", seconds=time.perf_counter() - t0, info=info
            )
        info = make()
        log.record(step, key, **info)
        return Outcome(step, None, Status.DONE, key, seconds=time.perf_counter() - t0, info=info)
    except Exception as exc:
        return failed(step, None, exc, t0)


def _limits(settings: Settings) -> Path | None:
    return Path(settings.limits) if settings.limits else None


@cpu_timed
def export_step(task: CampaignTask, *reports: Outcome) -> Outcome:
    """The campaign's dataset -> ``CAMPAIGN/dataset/`` (``trackforce export``), over
    the runs that are complete; redone when any of them changed."""

    def make() -> dict[str, Any]:
        from trackforce.stages.export import export_campaign

        summary = export_campaign(Path(task.out), task.dataset, limits_path=_limits(task.settings))
        return {"runs": len(summary.runs), "rows": summary.rows, "dataset": str(task.dataset)}

    return _over_complete_runs(Step.EXPORT, task, reports, task.dataset, make)


@cpu_timed
def campaign_report_step(task: CampaignTask, *reports: Outcome) -> Outcome:
    """The campaign's HTML report -> ``CAMPAIGN/report.html`` over its reported runs.

    It needs only the runs' reports, so it runs beside the export (both record
    their keys in ``CAMPAIGN/.steps.json``, under its lock): the two serial
    tails of a campaign take one worker each."""
    from trackforce.stages.report_html import REPORT_FILE

    def make() -> dict[str, Any]:
        from schemas.limits import load_limits
        from trackforce.stages.report import report_campaign

        limits = load_limits(_limits(task.settings))
        return {"report": str(report_campaign(Path(task.out), limits, left_out=left_out))}

    # the runs of the manifest that did not complete: the report names them and why
    left_out = {str(o.run_id): o.why_not() for o in reports if not o.ok}
    return _over_complete_runs(
        Step.CAMPAIGN_REPORT,
        task,
        reports,
        Path(task.out) / REPORT_FILE,
        make,
        **({"left_out": left_out} if left_out else {}),
    )
