"""``trackforce demo``: every stage on the bundled sample campaign, as the paper used
its data: the paper's model with its Table 2 parameters first (seed mode),
then the default model self-calibrated on the calibration run (the first run
of campaign.toml) and validated with those parameters on the others."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

from ingest.run_folder import ingest_run
from trackforce.stages.calibrate import calibrate_run
from trackforce.stages.estimate import estimate_run
from trackforce.stages.export import export_campaign
from trackforce.stages.report import report_campaign, report_run
from trackforce.stages.view import Target, view, view_run
from trackforce.tables import calibration_table, metrics_table
from trackforce.vehicle import equalizer_summary, write_vehicle

Rows = list[tuple[str, dict[str, Any]]]


def sample_campaign() -> Path:
    from samples import campaign_dir

    return campaign_dir()


def run_demo(
    out: Path, echo: Callable[[str], object] = print, campaign: Path | None = None
) -> tuple[Rows, Rows]:
    """Ingest, estimate (seed mode), calibrate, estimate (calibrated), report and
    replay every run of the sample campaign into ``out``; then the campaign's
    HTML report (``out/report.html``) and its export (``out/dataset``).

    Returns (seed-mode rows, calibrated rows) of (run id, metrics).
    """
    from trackforce.campaign.manifest import load_manifest

    manifest = load_manifest(campaign or sample_campaign())
    run_dirs = []
    for entry in manifest.runs:
        ref = Path(entry.reference) if entry.reference else None
        res = ingest_run(
            Path(entry.raw[0]), entry.map, out, reference_path=ref, run_id=entry.run_id, force=True
        )
        echo(res.message)
        run_dirs.append(res.run_dir)

    echo("\nseed mode: the paper's halfcoach3 with its Table 2 parameters")
    seed_rows = []
    for run_dir in run_dirs:
        estimate_run(run_dir, model="halfcoach3")
        seed_rows.append((run_dir.name, report_run(run_dir, figures=False)))

    cal_dir = out / "runs" / (manifest.calibration[0] if manifest.calibration else manifest.runs[0].run_id)
    echo(f"\ncalibrating the default model on {cal_dir.name} (the calibration run) ...")
    result = calibrate_run(cal_dir)
    echo(calibration_table(result))
    if result.equalizer is not None:
        echo(equalizer_summary(result.equalizer))
    vehicle = write_vehicle(result, cal_dir, out / "VEHICLE.toml")
    echo(f"wrote {vehicle}\n")

    cal_rows = []
    for run_dir in run_dirs:
        estimate_run(run_dir, vehicle)
        metrics = report_run(run_dir)
        view_run(run_dir, save=run_dir / "profile.mcap")
        echo(
            f"{run_dir.name}: profile.parquet, metrics.json, figures/*.png, profile.mcap, "
            f"{view_run(run_dir, save=run_dir / 'replay.rrd')}"
        )
        cal_rows.append((run_dir.name, metrics))
    echo(view(out, Target(save=out / "campaign.rrd")) + ": every run side by side on the same chainage")
    echo(f"wrote {report_campaign(out)} (and runs/*/report.html)")
    # the demo's dataset is its own output, rebuilt whole (also over one an older trackforce wrote)
    for line in export_campaign(out, out / "dataset", campaign_id="demo", fresh=True).lines():
        echo(line)
    return seed_rows, cal_rows


def demo(out: Path, echo: Callable[[str], object] = print) -> tuple[Rows, Rows]:
    """The command: :func:`run_demo` into ``out``, then the two metrics tables."""
    seed_rows, cal_rows = run_demo(out, echo=echo)
    echo("\nThe paper's model, Table 2 parameters (seed mode):")
    echo(metrics_table(seed_rows))
    echo(f"\nThe default model calibrated on {cal_rows[0][0]}, the same parameters on every run:")
    echo(metrics_table(cal_rows))
    return seed_rows, cal_rows
