"""The ``trackforce`` command line: parses arguments and calls one stage
function per command (``trackforce/stages/``).  User errors exit 2 with one line on stderr; anything
else is an internal error, exit 1."""

from __future__ import annotations

import functools
import sys
import traceback
from collections.abc import Callable
from enum import StrEnum
from pathlib import Path
from typing import Annotated, Any, TypeVar

import typer

from schemas.errors import TrackforceError

app = typer.Typer(
    name="trackforce",
    help="Railway track vertical alignment from instrumented-wheelset forces.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)

F = TypeVar("F", bound=Callable[..., Any])


def _user_errors(fn: F) -> F:
    @functools.wraps(fn)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        try:
            return fn(*args, **kwargs)
        except TrackforceError as exc:
            typer.echo(f"error: {exc.one_line()}", err=True)
            raise typer.Exit(2) from None
        except (typer.Exit, typer.Abort, KeyboardInterrupt):
            raise
        except BrokenPipeError:  # the reader of our output went away (`| head`): not an error of ours
            raise typer.Exit(141) from None
        except OSError as exc:  # a path the user gave that cannot be read or written
            where = exc.filename or ""
            typer.echo(f"error: {where}: {exc.strerror or exc}" if where else f"error: {exc}", err=True)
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
        str, typer.Option(help="track spectrum: german-low | german-high | fra1..fra6")
    ] = "german-low",
    noise: Annotated[bool, typer.Option(help="sensor errors on/off")] = True,
    track_seed: Annotated[
        int | None, typer.Option(help="seed of the track alone (same track at any speed); default: --seed")
    ] = None,
    n_defects: Annotated[
        int | None, typer.Option(help="isolated defects (default: about one per km)")
    ] = None,
    direction: Annotated[str, typer.Option(help="increasing | decreasing chainage")] = "increasing",
    start_chainage_m: Annotated[float, typer.Option(help="chainage at the start [m]")] = 12000.0,
    sample_rate_hz: Annotated[float, typer.Option(help="DAQ sampling rate [Hz]")] = 1000.0,
    contact_position_error: Annotated[
        bool, typer.Option(help="IWS error from the contact position across the tread")
    ] = False,
    support_variation: Annotated[bool, typer.Option(help="sleeper-to-sleeper support variation")] = True,
    world: Annotated[
        str,
        typer.Option(help="simulator family: a (linear coach, moving track masses) | b (samples/world_b.py)"),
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
        sample_rate_hz=sample_rate_hz,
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
    reference: Annotated[Path | None, typer.Option(help="optical TG reference file")] = None,
    run_id: Annotated[str | None, typer.Option(help="run id (default: the file name)")] = None,
    force: Annotated[bool, typer.Option(help="re-ingest even if already done")] = False,
    quiet: Annotated[bool, typer.Option(help="no progress output")] = False,
    chunk_rows: Annotated[int, typer.Option(help="rows read at a time (bounds memory)")] = 1 << 19,
    strict_units: Annotated[
        bool, typer.Option(help="a unit the file declares that contradicts the map's is an error")
    ] = False,
) -> None:
    """Convert raw telemetry into CAMPAIGN/runs/<run_id>/ (Parquet, MCAP, run.json)."""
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
        str | None,
        typer.Option(help="vehicle model: coach10 (default) | halfcoach5 | halfcoach3 (the paper's)"),
    ] = None,
    band: Annotated[
        str, typer.Option(help="EN 13848-1 band: D1 (3-25 m) | D2 (25-70 m) | D0 (1-5 m) | D3 (70-150 m)")
    ] = "D1",
    streaming: Annotated[
        bool, typer.Option(help="causal on-board computation, chunk by chunk (known delay reported)")
    ] = False,
    chunk_s: Annotated[float, typer.Option(help="chunk length for --streaming [s]")] = 1.0,
    notches: Annotated[
        bool | None,
        typer.Option(
            "--notches/--no-notches", help="notch the ~8 Hz and once-per-revolution lines (default: model's)"
        ),
    ] = None,
) -> None:
    """Estimate the longitudinal level -> RUN_DIR/profile.parquet."""
    from trackforce.stages.estimate import estimate_run

    typer.echo(
        f"wrote {estimate_run(run_dir, params, model, band, streaming=streaming, chunk_s=chunk_s, notches=notches)}"
    )


@app.command()
@_user_errors
def calibrate(
    run_dirs: Annotated[
        list[Path],
        typer.Argument(help="run folder(s) with a reference; several are fitted together (e.g. two speeds)"),
    ],
    out: Annotated[Path, typer.Option(help="VEHICLE.toml to write")] = Path("VEHICLE.toml"),
    model: Annotated[
        str | None, typer.Option(help="vehicle model: coach10 (default) | halfcoach5 | halfcoach3")
    ] = None,
    params: Annotated[
        Path | None, typer.Option(help="starting parameters (TOML); default: the model's defaults")
    ] = None,
    band: Annotated[str, typer.Option(help="EN 13848 band to fit in")] = "D1",
) -> None:
    """Fit the vehicle parameters to the reference (bounded least squares) -> VEHICLE.toml."""
    from trackforce.stages.calibrate import calibrate as calibrate_stage

    calibrate_stage(run_dirs, out, model, params, band, typer.echo)


@app.command()
@_user_errors
def report(
    run_dirs: Annotated[list[Path], typer.Argument(help="estimated run folder(s), or a campaign folder")],
    figures: Annotated[bool, typer.Option(help="write PNG figures")] = True,
) -> None:
    """Error analysis -> RUN_DIR/metrics.json and figures/*.png; a table for all runs."""
    from trackforce.stages.report import report as report_stage

    report_stage(run_dirs, figures, typer.echo)


@app.command()
@_user_errors
def view(
    run_dir: Annotated[Path, typer.Argument(help="an estimated run folder")],
    save: Annotated[Path | None, typer.Option(help="write an .rrd file instead of showing")] = None,
    spawn: Annotated[bool, typer.Option(help="open a Rerun viewer")] = False,
    serve: Annotated[bool, typer.Option(help="serve the replay over gRPC for a remote viewer")] = False,
) -> None:
    """Replay measured vs estimated profiles in Rerun, keyed by chainage."""
    from schemas.errors import ConfigError
    from trackforce.stages.view import view_run

    if sum([save is not None, spawn, serve]) != 1:
        raise ConfigError("choose exactly one of --save FILE.rrd, --spawn, --serve")
    typer.echo(view_run(run_dir, save, "serve" if serve else "spawn"))


@app.command()
def export(campaign: Path, out: Annotated[Path | None, typer.Option()] = None) -> None:
    """NOT AVAILABLE YET: Hive-partitioned Parquet dataset for asset managers."""
    _not_yet("export")


@app.command()
def run(campaign: Path, scheduler: Annotated[str, typer.Option()] = "local") -> None:
    """NOT AVAILABLE YET: Every stage for every run of a campaign, on Dask."""
    _not_yet("run")


@app.command()
@_user_errors
def demo(out: Annotated[Path, typer.Option(help="output folder")] = Path("demo-output")) -> None:
    """The whole pipeline on the bundled sample campaign; prints the metrics."""
    from trackforce.stages.demo import demo as demo_stage

    demo_stage(out, echo=typer.echo)


def main() -> None:  # pragma: no cover
    app()
