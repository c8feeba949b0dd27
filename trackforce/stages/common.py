"""What several stages share: a run's arrays for the estimator, the estimated
profile read back, terminal output, and the check of an output path."""

from __future__ import annotations

import contextlib
import warnings
from collections.abc import Iterator
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, Protocol

import numpy as np
import pyarrow as pa

from estimator.odometry import FROM_SPEED, travelled_distance, wheel_circumference_m
from estimator.profile import Geometry
from ingest.channel_map import FORCE_CHANNELS
from ingest.parquet_io import read_parquet, read_stacked
from ingest.run_reader import RunData, load_run
from schemas import atomic
from schemas.errors import ConfigError, InputFileError, ParameterError
from schemas.tables import META_PROVENANCE, read_json_meta

PROFILE_FILE = "profile.parquet"
# the recording channels run_inputs uses: estimate and calibrate read only these
ESTIMATOR_CHANNELS = (*FORCE_CHANNELS, "speed", "tacho", "odometer")
METRICS_FILE = "metrics.json"


class Echo(Protocol):
    """Where a stage says what it did (``typer.echo``): ``err=True`` for stderr."""

    def __call__(self, message: str, *, err: bool = False) -> Any: ...


@contextlib.contextmanager
def run_locked(run_dir: Path, echo: Echo | None = None) -> Iterator[None]:
    """Hold the run's writer lock (the one ``trackforce ingest`` takes,
    :func:`schemas.atomic.locked`) while a stage reads the run and writes into
    it: an ``ingest --force`` of the same run waits for it, and it for the
    ingest, so the run folder cannot be swapped between the reads and the
    write (an estimate of the old recording landing in the new folder).  A
    run folder that does not exist is left to the stage's own message."""
    if not run_dir.is_dir():
        yield
        return
    note = (
        None
        if echo is None
        else lambda: echo(f"{run_dir}: being written by another process: waiting for it", err=True)
    )
    with atomic.locked(run_dir, on_wait=note):
        yield


def writable_file(path: Path, what: str) -> None:
    """Refuse, before any work, an output path that cannot be written."""
    if path.is_dir():
        raise ConfigError(f"{what} is a folder; give a file name", file=path)
    parent = path.parent if str(path.parent) else Path(".")
    if not parent.is_dir():
        raise ConfigError(f"folder {parent} does not exist", file=path)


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


def run_inputs(run: RunData, forces_n: np.ndarray | None = None) -> RunInputs:
    """Forces, odometry, speed and the run's place on the line, from a run folder's tables
    (``forces_n``: the (4, n) forces already read, see :func:`load_inputs`)."""
    ch = run.main.channels
    if forces_n is None:
        missing = [name for name in FORCE_CHANNELS if name not in ch]
        if missing:
            raise InputFileError(
                f"force channel(s) {missing} not in the recording", file=run.run_dir / "recording.parquet"
            )
        forces_n = np.empty((len(FORCE_CHANNELS), len(run.main)), dtype=np.float64)
        for i, name in enumerate(FORCE_CHANNELS):  # one (4, n) array, no stacked temporary
            forces_n[i] = ch[name].values
    return with_odometry(run, forces_n)


def with_odometry(run: RunData, forces_n: np.ndarray) -> RunInputs:
    """:func:`run_inputs` with the forces given: distance, speed and geometry from ``run``."""
    ch = run.main.channels
    tacho = run.channel_map.channels.get("tacho") if "tacho" in ch else None
    try:
        distance, odo_source = travelled_distance(
            run.main.time_ns,
            tacho=ch["tacho"].values if tacho is not None else None,
            pulses_per_rev=tacho.pulses_per_rev if tacho is not None else None,
            wheel_diameter_m=tacho.wheel_diameter_m if tacho is not None else None,
            odometer_m=ch["odometer"].values if "odometer" in ch else None,
            speed_mps=ch["speed"].values if "speed" in ch else None,
        )
    except ParameterError as exc:
        raise InputFileError(exc.problem, file=run.run_dir, channel=exc.channel) from None
    if odo_source == FROM_SPEED:
        warnings.warn(
            f"{run.run_dir}: no tacho or odometer: distance integrated from speed (drifts with speed error)",
            stacklevel=2,
        )
    speed = np.asarray(ch["speed"].values, dtype=np.float64) if "speed" in ch else None
    info = run.channel_map.run
    geometry = Geometry(info.start_chainage_m, info.direction, info.iws_offset_m)
    spec = run.channel_map.channels.get("tacho")
    circumference = wheel_circumference_m(spec.wheel_diameter_m if spec is not None else None)
    return RunInputs(run.main.time_ns, forces_n, distance, speed, geometry, odo_source, circumference)


def load_inputs(run_dir: Path) -> tuple[RunData, RunInputs]:
    """A run folder (without its channel arrays) and its estimator inputs, read
    in bounded memory: the odometry first (its channels dropped once the
    distance is made), then the four forces column by column straight into
    one (4, n) array, nothing else (a 2 h run at 1 kHz: ~0.4 GB of arrays)."""
    run = load_run(run_dir, [c for c in ESTIMATOR_CHANNELS if c not in FORCE_CHANNELS])
    odometry = with_odometry(run, np.empty((len(FORCE_CHANNELS), 0)))
    run = without_channels(run)  # the tacho or odometer counts: not needed once the distance is made
    forces = read_stacked(run_dir / "recording.parquet", list(FORCE_CHANNELS))
    # Arrow's pool keeps what its reader threads freed until asked (~90 MB on a 2 h run)
    pa.default_memory_pool().release_unused()
    return run, replace(odometry, forces_n=forces)


def without_channels(run: RunData) -> RunData:
    """``run`` without its recording's channel arrays (time kept): once
    :func:`run_inputs` has made its arrays, a long run's channels would be
    held twice (a 2 h run at 1 kHz: 230 MB of forces)."""
    return replace(run, main=replace(run.main, channels={}))


@dataclass(frozen=True)
class ProfileTable:
    """``profile.parquet`` read back (arrays (n,), chainage increasing) with its provenance."""

    chainage_m: np.ndarray
    speed_mps: np.ndarray
    valid: np.ndarray
    estimate_mm: np.ndarray
    reference_mm: np.ndarray
    residual_mm: np.ndarray
    provenance: list[dict[str, Any]]
    time_ns: np.ndarray  # when the bogie was at each grid point (int64)
    # the estimator's level where masked (None: a profile written before it was kept)
    masked_estimate_mm: np.ndarray | None = None

    @property
    def estimate_step(self) -> dict[str, Any]:
        """The parameters of the estimate that made it (the last ``estimate`` step)."""
        step: dict[str, Any] = next((s for s in reversed(self.provenance) if s.get("step") == "estimate"), {})
        return dict(step.get("parameters", {}))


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
        col("time_ns"),
        col("masked_estimate_mm") if "masked_estimate_mm" in t.column_names else None,
    )


def calibration_notes(par: dict[str, Any]) -> list[str]:
    """What the estimate says about its calibration (its ``estimate`` provenance step
    ``par``), for the report, the replay and the export: the estimate's warning where
    the run left the speeds its calibration fitted D1 at (the share below and above
    them), and the warnings ``calibrate`` gave about these parameters (unidentified
    ones that matter at other speeds).  [] when none apply (a run inside the
    calibrated speeds, with parameters calibrate did not warn about)."""
    out: list[str] = []
    kmh, share = par.get("calibrated_kmh"), par.get("outside_calibration_share")
    if isinstance(par.get("speed_range_warning"), str):
        out.append(f"estimate: {par['speed_range_warning']}")
    elif isinstance(kmh, list) and len(kmh) == 2 and isinstance(share, int | float) and share > 0:
        out.append(  # estimated before the warning was kept on its own
            f"estimate: {share:.1%} of the assessed profile ran outside the {kmh[0]:.0f}-{kmh[1]:.0f} "
            "km/h the calibration fitted D1 at"
        )
    out += [f"calibrate: {w}" for w in par.get("calibration_warnings") or [] if isinstance(w, str)]
    return out
