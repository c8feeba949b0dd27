"""The ``trackforce`` command line: parses arguments and calls one stage
function per command (``trackforce/stages/``).  User errors exit 2 with one line
on stderr; the system refusing a read or write (disk full, permissions) exits
3; anything else is an internal error, exit 1."""

from __future__ import annotations

import errno
import functools
import math
import sys
import traceback
import warnings
from collections.abc import Callable
from enum import StrEnum
from pathlib import Path
from typing import Annotated, Any, TypeVar

import typer

from estimator.bands import Band
from estimator.models import Model
from schemas.errors import TrackforceError

app = typer.Typer(
    name="trackforce",
    help="Railway track vertical alignment from instrumented-wheelset forces.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
    # plain help: Rich markup would take the units in brackets ("[km/h]", "[s]") for style tags
    # and drop them, and the channel map's table names ("[source]") with them
    rich_markup_mode=None,
)

F = TypeVar("F", bound=Callable[..., Any])

#: exit code when the system refuses to read or write (README, docs/design.md "Exit codes")
EXIT_REFUSED = 3
_REFUSED = {
    errno.ENOSPC: "the disk is full",
    errno.EDQUOT: "the disk quota is used up",
    errno.EROFS: "the file system is read-only",
    errno.EACCES: "no permission",
    errno.EPERM: "no permission",
    errno.EIO: "the device reported an I/O error",
    errno.EFBIG: "the file-size limit was reached (ulimit -f, or the file system's largest file)",
}


def _show_warning(
    message: Warning | str,
    category: type[Warning],
    filename: str,
    lineno: int,
    file: Any = None,
    line: Any = None,
) -> None:
    """A stage's ``UserWarning`` as one ``warning: ...`` line on stderr, like the warnings
    the stages echo (not Python's ``file:line: UserWarning`` and the source line under it);
    any other category as Python shows it."""
    if category is UserWarning:
        typer.echo(f"warning: {message}", err=True)
    else:
        _PYTHON_SHOWWARNING(message, category, filename, lineno, file, line)


_PYTHON_SHOWWARNING = warnings.showwarning


def _user_errors(fn: F) -> F:
    @functools.wraps(fn)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        try:
            with warnings.catch_warnings():
                warnings.showwarning = _show_warning
                return fn(*args, **kwargs)
        except TrackforceError as exc:
            typer.echo(f"error: {exc.one_line()}", err=True)
            raise typer.Exit(2) from None
        except (typer.Exit, typer.Abort, KeyboardInterrupt):
            raise
        except BrokenPipeError:  # the reader of our output went away (`| head`): not an error of ours
            raise typer.Exit(141) from None
        except OSError as exc:
            where = f"{exc.filename}: " if exc.filename else ""
            refused = _REFUSED.get(exc.errno or 0)
            if refused is not None:  # the machine refused (disk full, permissions): not a bad input
                typer.echo(
                    f"error: {where}{exc.strerror or exc}: {refused}; the input is not at fault, "
                    "no partial output was left: fix that and run again",
                    err=True,
                )
                raise typer.Exit(EXIT_REFUSED) from None
            # a path the user gave that does not exist, is a folder, ...: bad input
            typer.echo(f"error: {where}{exc.strerror or exc}", err=True)
            raise typer.Exit(2) from None
        except Exception as exc:  # an internal error: say so, keep the trace for a bug report
            typer.echo(f"internal error: {type(exc).__name__}: {exc}", err=True)
            traceback.print_exc(file=sys.stderr)
            raise typer.Exit(1) from None

    return wrapper  # type: ignore[return-value]


def _not_yet(name: str) -> None:
    typer.echo(f"error: `trackforce {name}` is not available yet in this version", err=True)
    raise typer.Exit(2)


class SimFormat(StrEnum):
    csv = "csv"
    csv_eu = "csv-eu"
    tdms = "tdms"
    mdf4 = "mdf4"
    mcap = "mcap"


class Intervals(StrEnum):
    """``calibrate --intervals``: estimator.calibration.IntervalMethod's choices."""

    factors = "factors"
    profile = "profile"


@app.command()
@_user_errors
def simulate(
    out_dir: Annotated[
        Path, typer.Argument(help="folder for recording.*, channels.toml, reference.csv, truth.json")
    ],
    speed_kmh: Annotated[float, typer.Option(help="mean train speed [km/h]")] = 160.0,
    length_km: Annotated[float, typer.Option(help="run length [km]")] = 5.0,
    seed: Annotated[int, typer.Option(help="random seed (deterministic)")] = 1,
    format: Annotated[SimFormat, typer.Option(help="raw file format")] = SimFormat.csv,
    accel_mps2: Annotated[float, typer.Option(help="amplitude of accelerating/braking phases [m/s^2]")] = 0.0,
    stop: Annotated[bool, typer.Option(help="include a standstill")] = False,
    spectrum: Annotated[
        str,
        typer.Option(
            help="track spectrum: german-low | german-high | fra1..fra6 | welded-mainline "
            "(default: the world's own: german-low, world c welded-mainline)"
        ),
    ] = "",
    noise: Annotated[bool, typer.Option(help="sensor errors on/off")] = True,
    track_seed: Annotated[
        int | None, typer.Option(help="seed of the track alone (same track at any speed); default: --seed")
    ] = None,
    n_defects: Annotated[
        int | None, typer.Option(help="isolated defects (default: about one per km)")
    ] = None,
    direction: Annotated[str, typer.Option(help="increasing | decreasing chainage")] = "increasing",
    start_chainage_m: Annotated[float, typer.Option(help="chainage at the start [m]")] = 12000.0,
    sample_rate_hz: Annotated[
        float | None,
        typer.Option(help="DAQ sampling rate [Hz] (default: the world's own: 1000, world c 500)"),
    ] = None,
    contact_position_error: Annotated[
        bool, typer.Option(help="IWS error from the contact position across the tread")
    ] = False,
    support_variation: Annotated[bool, typer.Option(help="sleeper-to-sleeper support variation")] = True,
    world: Annotated[
        str,
        typer.Option(
            help="simulator family: a (linear coach, moving track masses) | b (samples/world_b.py) "
            "| c (samples/world_c.py, the held-out check)"
        ),
    ] = "a",
    force: Annotated[bool, typer.Option(help="replace a run already in OUT_DIR")] = False,
) -> None:
    """Write a synthetic TRV recording from the reference simulator (samples/)."""
    from samples.simulate import SimConfig
    from trackforce.stages.simulate import simulate as simulate_stage

    cfg = SimConfig(
        speed_kmh=speed_kmh,
        length_km=length_km,
        seed=seed,
        format=format.value,
        accel_mps2=accel_mps2,
        stop=stop,
        spectrum=spectrum,
        noise=noise,
        track_seed=track_seed,
        n_defects=n_defects,
        direction=direction,  # type: ignore[arg-type]
        start_chainage_m=start_chainage_m,
        sample_rate_hz=math.nan if sample_rate_hz is None else sample_rate_hz,
        contact_position_error=contact_position_error,
        support_variation=support_variation,
        world=world,  # type: ignore[arg-type]
    )
    typer.echo(simulate_stage(out_dir, cfg, force=force))


@app.command()
@_user_errors
def ingest(
    raw: Annotated[list[Path], typer.Argument(help="raw recording file(s)")],
    map: Annotated[Path, typer.Option("--map", help="channel map (TOML)")],
    out: Annotated[Path, typer.Option("--out", help="campaign folder")],
    reference: Annotated[
        Path | None, typer.Option(help="optical TG reference file (read as the map's [reference] says)")
    ] = None,
    run_id: Annotated[str | None, typer.Option(help="run id (default: the file name)")] = None,
    force: Annotated[bool, typer.Option(help="re-ingest even if already done")] = False,
    quiet: Annotated[bool, typer.Option(help="no progress output")] = False,
    chunk_rows: Annotated[int, typer.Option(help="rows read at a time (bounds memory)")] = 1 << 19,
    strict_units: Annotated[
        bool, typer.Option(help="a unit the file declares that contradicts the map's is an error")
    ] = False,
    best_effort: Annotated[
        bool, typer.Option(help="ingest a damaged file's readable part, with a warning of what was lost")
    ] = False,
    allow_no_overlap: Annotated[
        bool, typer.Option(help="accept a reference whose chainage does not overlap the recording")
    ] = False,
    concat: Annotated[
        bool,
        typer.Option(
            help="the RAW files are consecutive parts of ONE run (in the given order), not one run each"
        ),
    ] = False,
) -> None:
    """Convert raw telemetry into CAMPAIGN/runs/<run_id>/ (Parquet, MCAP, run.json).

    The channel map (TOML, written once per DAQ) says which column of the file
    is which channel and in which unit: [source] format and time (CSV: also
    delimiter, decimal, encoding, skip_rows, units_row), [channels] Q_fR, Q_fL, Q_rR, Q_rL, speed,
    tacho or odometer, [run] start_chainage_m and direction, and optionally
    [reference].  Complete examples: the channels.toml that `trackforce
    simulate` writes beside its recording, samples/campaign/*/channels.toml;
    every key: docs/design.md, "The channel map".  A mapped column the file
    does not have is refused with the names the file has.
    """
    from trackforce.stages.ingest import ingest as ingest_stage

    ingest_stage(
        raw,
        map,
        out,
        typer.echo,
        reference=reference,
        run_id=run_id,
        force=force,
        quiet=quiet,
        chunk_rows=chunk_rows,
        strict_units=strict_units,
        best_effort=best_effort,
        allow_no_overlap=allow_no_overlap,
        concat=concat,
    )


@app.command()
@_user_errors
def estimate(
    run_dir: Annotated[Path, typer.Argument(help="a run folder made by `trackforce ingest`")],
    params: Annotated[
        Path | None,
        typer.Option(help="vehicle parameters (TOML, e.g. from `calibrate`); default: Table 2 derived"),
    ] = None,
    model: Annotated[
        Model | None,
        typer.Option(help="vehicle model: coach10 (default), halfcoach5, halfcoach3 (the paper's)"),
    ] = None,
    band: Annotated[
        Band,
        typer.Option(
            case_sensitive=False, help="EN 13848-1 band: D1 (3-25 m), D2 (25-70 m), D0 (1-5 m), D3 (70-150 m)"
        ),
    ] = Band.D1,
    streaming: Annotated[
        bool,
        typer.Option(
            help="on-board computation, chunk by chunk: held back --lookahead s (its wait reported), "
            "or causal with --lookahead 0 (its measured delay reported)"
        ),
    ] = False,
    chunk_s: Annotated[float, typer.Option(help="chunk length for --streaming [s]")] = 1.0,
    lookahead: Annotated[
        float | None,
        typer.Option(
            help="--streaming: hold each bin back until this many seconds (and 40 m) of data past it "
            "are in and apply the batch's zero-phase chain there (0: causal, no wait, ~11 m delay); "
            "default: 2 (docs/estimator.md 'Held-back streaming')",
            min=0.0,
        ),
    ] = None,
    notches: Annotated[
        bool | None,
        typer.Option(
            "--notches/--no-notches",
            help="take out the ~8 Hz lines (time) and notch the once-per-revolution line (distance); "
            "default: the model's (coach10: the lines, tracked and cancelled; no revolution notch)",
        ),
    ] = None,
    equalizer: Annotated[
        bool,
        typer.Option(
            "--equalizer/--no-equalizer",
            help="apply the output correction of --params, if it has one (streaming: its causal part; default: on)",
        ),
    ] = True,
) -> None:
    """Estimate the longitudinal level -> RUN_DIR/profile.parquet."""
    from trackforce.stages.common import run_locked
    from trackforce.stages.estimate import estimate_run, streaming_lookahead

    name = model.value if model is not None else None
    with run_locked(run_dir, typer.echo):  # not while an ingest --force replaces the run
        out = estimate_run(
            run_dir,
            params,
            name,
            band.value,
            streaming=streaming,
            chunk_s=chunk_s,
            lookahead=streaming_lookahead(lookahead),
            notches=notches,
            equalizer=equalizer,
            echo=typer.echo,
        )
    typer.echo(f"wrote {out}")


@app.command()
@_user_errors
def calibrate(
    run_dirs: Annotated[
        list[Path],
        typer.Argument(help="run folder(s) with a reference; several are fitted together (e.g. two speeds)"),
    ],
    out: Annotated[Path, typer.Option(help="VEHICLE.toml to write")] = Path("VEHICLE.toml"),
    model: Annotated[
        Model | None, typer.Option(help="vehicle model: coach10 (default), halfcoach5, halfcoach3")
    ] = None,
    params: Annotated[
        Path | None, typer.Option(help="starting parameters (TOML); default: the model's defaults")
    ] = None,
    band: Annotated[Band, typer.Option(case_sensitive=False, help="EN 13848 band to fit in")] = Band.D1,
    equalizer: Annotated[
        bool | None,
        typer.Option(
            "--equalizer/--no-equalizer",
            help="also fit the output correction G(f) in Hz after the parameters (default: on for "
            "coach10, off for the others; docs/accuracy-log.md 'Equalizer')",
        ),
    ] = None,
    intervals: Annotated[
        Intervals,
        typer.Option(
            case_sensitive=False,
            help="68 / 95 % intervals: 'factors' the local sd x the model's factors measured on "
            "simulated vehicles; 'profile' each parameter's profile likelihood (per run, no factor; "
            "several times the fit's time); the fitted parameters are the same "
            "(docs/accuracy-log.md 'Uncertainties')",
        ),
    ] = Intervals.factors,
) -> None:
    """Fit the vehicle parameters to the reference (bounded least squares) -> VEHICLE.toml."""
    from trackforce.stages.calibrate import calibrate as calibrate_stage

    calibrate_stage(
        run_dirs,
        out,
        model.value if model is not None else None,
        params,
        band.value,
        typer.echo,
        equalizer,
        intervals.value,  # type: ignore[arg-type]
    )


@app.command()
@_user_errors
def report(
    run_dirs: Annotated[list[Path], typer.Argument(help="estimated run folder(s), or a campaign folder")],
    figures: Annotated[bool, typer.Option(help="write the HTML report(s) and PNG figures")] = True,
    limits: Annotated[
        Path | None, typer.Option(help="limit table TOML for severities/classes (default: EXAMPLE values)")
    ] = None,
) -> None:
    """Error analysis -> RUN_DIR/metrics.json, RUN_DIR/report.html + figures/*.png (and
    CAMPAIGN/report.html for a campaign folder); a table for all runs."""
    from trackforce.stages.report import report as report_stage

    report_stage(run_dirs, figures, typer.echo, limits)


@app.command()
@_user_errors
def view(
    path: Annotated[
        Path, typer.Argument(help="an estimated run folder, or a campaign (every estimated run)")
    ],
    save: Annotated[
        Path | None, typer.Option(help="write FILE.rrd (Rerun) or FILE.mcap (plottable topics for Foxglove)")
    ] = None,
    spawn: Annotated[bool, typer.Option(help="open a native Rerun viewer")] = False,
    serve: Annotated[bool, typer.Option(help="host the web viewer until Ctrl-C (on --host)")] = False,
    connect: Annotated[
        str | None, typer.Option(help="send to a running viewer or server (rerun+http://HOST:PORT/proxy)")
    ] = None,
    live: Annotated[
        bool,
        typer.Option(
            help="replay as on board: raw chunks through the streaming estimator (held back, as "
            "`estimate --streaming`), in real time"
        ),
    ] = False,
    speed: Annotated[float, typer.Option(help="--live: times real time")] = 1.0,
    lookahead: Annotated[
        float | None,
        typer.Option(
            help="--live: the stream `estimate --streaming` runs: held back this many seconds "
            "(default: 2, as there), 0 the causal stream",
            min=0.0,
        ),
    ] = None,
    web_port: Annotated[int, typer.Option(help="--serve: web viewer port")] = 9090,
    grpc_port: Annotated[int, typer.Option(help="--serve: gRPC data port")] = 9876,
    host: Annotated[
        str,
        typer.Option(help="--serve: the address to listen on; 0.0.0.0 (or ::) opens it to the network"),
    ] = "127.0.0.1",
    limits: Annotated[
        Path | None, typer.Option(help="limit table for defects and sections (default: the EXAMPLE table)")
    ] = None,
) -> None:
    """Replay a run (or a campaign, one recording per run) along the line in Rerun."""
    from schemas.errors import ConfigError
    from trackforce.stages.view import Target
    from trackforce.stages.view import view as view_stage

    if save is not None:
        from trackforce.stages.common import writable_file

        writable_file(save, "--save")
        if save.suffix not in (".rrd", ".mcap"):
            raise ConfigError(
                "--save writes a Rerun recording (.rrd) or a plottable MCAP for Foxglove (.mcap): "
                "give a name ending in one",
                file=save,
            )
    target = Target(
        save=save,
        spawn=spawn,
        serve=serve,
        connect=connect,
        grpc_port=grpc_port,
        web_port=web_port,
        host=host,
    )
    if live:
        from trackforce.stages.view import view_live

        if save is not None:
            raise ConfigError("--live streams to a viewer: use it with --spawn, --serve or --connect URL")
        typer.echo(view_live(path, target, speed=speed, lookahead_s=lookahead, echo=typer.echo))
        return
    if lookahead is not None:
        raise ConfigError(
            "--lookahead is for --live (the streaming estimate); a replay shows the run's profile"
        )
    typer.echo(view_stage(path, target, limits_path=limits, echo=typer.echo))


@app.command()
@_user_errors
def export(
    campaign: Annotated[Path, typer.Argument(help="a campaign folder (CAMPAIGN/runs/<id>/, estimated)")],
    out: Annotated[Path, typer.Option(help="the dataset folder (created, or updated in place)")],
    limits: Annotated[
        Path | None, typer.Option(help="limit table TOML (default: trackforce's EXAMPLE values)")
    ] = None,
    campaign_id: Annotated[
        str | None, typer.Option(help="the campaign's id in the dataset (default: the folder's name)")
    ] = None,
) -> None:
    """Hive-partitioned Parquet dataset for asset managers: profiles, sections, defects, runs."""
    from trackforce.stages.export import export as export_stage

    export_stage(campaign, out, limits, campaign_id, typer.echo)


@app.command()
@_user_errors
def compare(
    dataset_a: Annotated[Path, typer.Argument(help="the earlier exported dataset")],
    dataset_b: Annotated[Path, typer.Argument(help="the later exported dataset")],
    match_m: Annotated[
        float, typer.Option(help="defects within this distance are the same defect [m]")
    ] = 3.0,
    grown_mm: Annotated[float, typer.Option(help="growth that makes a defect 'grown' [mm]")] = 0.5,
    min_amplitude_mm: Annotated[float, typer.Option(help="smallest defect amplitude listed [mm]")] = 3.0,
    out: Annotated[Path | None, typer.Option(help="also write the whole comparison as JSON")] = None,
) -> None:
    """Per-section SD change and new / grown / gone defects between two datasets."""
    from trackforce.stages.compare import compare as compare_stage

    compare_stage(dataset_a, dataset_b, match_m, grown_mm, min_amplitude_mm, out, typer.echo)


@app.command()
@_user_errors
def run(
    campaign: Annotated[
        Path, typer.Argument(help="campaign folder holding campaign.toml (or the manifest itself)")
    ],
    scheduler: Annotated[
        str,
        typer.Option(
            help="local (a LocalCluster, default) | processes (no cluster, no dashboard) | tcp://HOST:PORT"
        ),
    ] = "local",
    workers: Annotated[
        int | None, typer.Option(help="local/processes: worker processes (default: cores, at most the runs)")
    ] = None,
    out: Annotated[Path | None, typer.Option(help="where runs/<id>/ are written (default: CAMPAIGN)")] = None,
    memory_limit: Annotated[str, typer.Option(help="local: memory limit per worker")] = "2GiB",
    figures: Annotated[bool, typer.Option(help="write each run's PNG figures")] = True,
    rehash: Annotated[
        bool, typer.Option(help="hash every raw file again (default: trust an unchanged size and mtime)")
    ] = False,
) -> None:
    """Every step for every run of a campaign on Dask: ingest, (calibrate,) estimate, report; resumable."""
    from trackforce.stages.run import run_campaign

    result = run_campaign(
        campaign,
        scheduler=scheduler,
        workers=workers,
        out=out,
        memory_limit=memory_limit,
        figures=figures,
        rehash=rehash,
        echo=typer.echo,
    )
    if result.exit_code:
        raise typer.Exit(result.exit_code)


@app.command()
@_user_errors
def demo(out: Annotated[Path, typer.Option(help="output folder")] = Path("demo-output")) -> None:
    """The whole pipeline on the bundled sample campaign; prints the metrics."""
    from trackforce.stages.demo import demo as demo_stage

    demo_stage(out, echo=typer.echo)


def main() -> None:  # pragma: no cover
    app()
