"""Read back a run folder written by :mod:`ingest.run_folder`."""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ingest.channel_map import ChannelMap, parse_channel_map
from ingest.parquet_io import columns_to_table, read_columns, read_parquet
from ingest.recording import MAIN_TABLE, Table
from ingest.reference import Reference
from schemas.errors import InputFileError
from schemas.tables import META_CHANNEL_MAP


@dataclass(frozen=True)
class RunData:
    run_dir: Path
    meta: dict[str, Any]
    main: Table
    channel_map: ChannelMap
    reference: Reference | None

    @property
    def run_id(self) -> str:
        return str(self.meta.get("run_id", self.run_dir.name))


def load_run(run_dir: Path, channels: Sequence[str] | None = None) -> RunData:
    """Load ``run.json``, the main recording table, the channel map it was made with, and the reference.

    ``channels``: read only these channels of the main table (absent ones
    are skipped; ``time_ns`` always), one column at a time, so that memory
    is what the caller needs (estimate and calibrate read the forces and the
    odometry of a 2 h run, not its every channel).
    """
    if not run_dir.is_dir():
        raise InputFileError("run folder not found", file=run_dir)
    try:
        meta = json.loads((run_dir / "run.json").read_text())
    except FileNotFoundError:
        runs = sorted(q.parent.name for q in (run_dir / "runs").glob("*/run.json"))
        if runs:  # a campaign folder: say which run folders it holds
            more = f" (and {len(runs) - 3} more)" if len(runs) > 3 else ""
            raise InputFileError(
                f"no run.json: a campaign folder, not a run folder: give one of its runs "
                f"({', '.join(str(run_dir / 'runs' / r) for r in runs[:3])}{more})",
                file=run_dir,
            ) from None
        raise InputFileError(
            "no run.json: not a run folder (make one with `trackforce ingest`)", file=run_dir
        ) from None
    except ValueError as exc:
        raise InputFileError(f"run.json is not valid JSON: {exc}", file=run_dir / "run.json") from None
    path = run_dir / f"{MAIN_TABLE}.parquet"
    schema, cols = read_columns(path, None if channels is None else ["time_ns", *channels])
    if "time_ns" not in cols:
        raise InputFileError("no time_ns column: not a trackforce recording", file=path)
    stored = run_dir / "channels.toml"
    if stored.is_file():
        cmap = parse_channel_map(stored.read_text(encoding="utf-8"), str(stored))
    else:  # run folders of earlier versions carried it in the table metadata
        text = (schema.metadata or {}).get(META_CHANNEL_MAP, b"").decode()
        cmap = parse_channel_map(text, f"{path} (stored channel map)")
    main = columns_to_table(schema, cols, MAIN_TABLE, str(path))
    del cols
    reference = None
    ref_path = run_dir / "reference.parquet"
    if ref_path.exists():
        r = read_parquet(ref_path)
        reference = Reference(
            r.column("chainage_m").to_numpy().astype(np.float64),
            r.column("left_mm").to_numpy().astype(np.float64),
            r.column("right_mm").to_numpy().astype(np.float64),
            str(ref_path),
        )
    return RunData(run_dir, meta, main, cmap, reference)


def gnss_fixes(run_dir: Path, meta: dict[str, Any]) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """``(time_ns, lat, lon)`` of the run's GNSS, on the force clock (ingest
    applied the map's ``clock_offset_s``), read from whichever table holds
    them (``gnss.parquet`` at the GNSS's own rate, or the main table), only
    those three columns; None if the run has no GNSS."""
    tables = meta.get("tables") or {}
    names = sorted(tables, key=lambda n: (n == MAIN_TABLE, n))  # a GNSS table of its own first
    for name in names:
        info = tables[name]
        channels = info.get("channels", {}) if isinstance(info, dict) else {}
        if "lat" in channels and "lon" in channels:
            path = run_dir / str(info.get("file", f"{name}.parquet"))
            _, cols = read_columns(path, ["time_ns", "lat", "lon"])
            if len(cols) == 3:
                return cols["time_ns"], cols["lat"].astype(np.float64), cols["lon"].astype(np.float64)
    return None


def load_gnss(run: RunData) -> Table | None:
    """The run's table that holds ``lat`` and ``lon`` (the main table or one at
    the GNSS's own rate, as ``run.json`` lists them), or None."""
    if "lat" in run.main.channels and "lon" in run.main.channels:
        return run.main
    for name, info in sorted((run.meta.get("tables") or {}).items()):
        channels = info.get("channels", {}) if isinstance(info, dict) else {}
        if name != MAIN_TABLE and "lat" in channels and "lon" in channels:
            path = run.run_dir / str(info.get("file", f"{name}.parquet"))
            schema, cols = read_columns(path)
            return columns_to_table(schema, cols, name, str(path))
    return None
