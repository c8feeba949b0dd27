"""``trackforce ingest RAW... --map CHANNELS.toml --out CAMPAIGN``: raw
telemetry -> CAMPAIGN/runs/<run_id>/ (Parquet, MCAP, run.json), one run per file;
with ``--concat`` the files are consecutive parts of one run."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from ingest.progress import ProgressReporter
from ingest.run_folder import IngestResult, default_run_id, ingest_run
from schemas.errors import ConfigError
from trackforce.stages.common import Echo


def ingest(
    raw: Sequence[Path],
    map_path: Path,
    out: Path,
    echo: Echo,
    *,
    reference: Path | None = None,
    run_id: str | None = None,
    force: bool = False,
    quiet: bool = False,
    chunk_rows: int = 1 << 19,
    strict_units: bool = False,
    best_effort: bool = False,
    allow_no_overlap: bool = False,
    concat: bool = False,
) -> list[IngestResult]:
    """Ingest every RAW file with one channel map into the campaign ``out``;
    run ids that would clash are refused before any run is written.
    ``strict_units``: a unit the file declares that contradicts the map's is
    an error.  A run another process is writing is waited for (said on
    stderr unless ``quiet``).  ``concat``: the RAW files are consecutive parts
    of one run, read in the given order into one run (``ingest_run`` with a list)."""
    if out.exists() and not out.is_dir():
        raise ConfigError("--out is a file: give the campaign folder (created if missing)", file=out)
    parts: list[Sequence[Path]] = [list(raw)] if concat else [[p] for p in raw]
    if not concat and run_id is not None and len(raw) > 1:
        raise ConfigError(
            "--run-id names one run: give one RAW file with it (or --concat for parts of one run)"
        )
    ids = [default_run_id(p[0]) for p in parts]
    clash = sorted({i for i in ids if ids.count(i) > 1})
    if clash:  # found before any run is written, not half-way through
        raise ConfigError(
            f"several RAW files would all be run '{clash[0]}' (run ids come from file names): "
            "ingest them one at a time with --run-id, or with --concat if they are parts of one run"
        )
    results = []
    for files in parts:
        path = files[0]
        bar = None if quiet else ProgressReporter(path.name)
        try:
            result = ingest_run(
                files,
                map_path,
                out,
                reference_path=reference,
                run_id=run_id,
                force=force,
                progress=bar,
                chunk_rows=chunk_rows,
                strict_units=strict_units,
                notify=None if quiet else lambda m: echo(m, err=True),
                best_effort=best_effort,
                allow_no_overlap=allow_no_overlap,
            )
        finally:
            if bar is not None:
                bar.close()
        for warning in result.warnings:
            echo(f"warning: {path.name}: {warning}", err=True)
        if not quiet:
            echo(result.message)
        results.append(result)
    return results
