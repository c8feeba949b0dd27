"""Ingest one run into ``CAMPAIGN/runs/<run_id>/``, atomically, in bounded memory.

:func:`ingest_run` is the entry point: the channel map, the run id, the raw
files and the reference are read and validated first, the run is locked
against a second writer, and its key (:mod:`ingest.ingest_key`) decides
whether it is already done (a no-op), refused (another ingest made it) or
written.  Writing is :mod:`ingest.run_writer`'s: the raw files read chunk
by chunk (the reader's ``iter_read``), each chunk assembled and appended to
the Parquet tables and ``recording.mcap`` in a folder under a temporary
name, renamed when every whole-file check has passed; the sink and
``run.json`` live in :mod:`ingest.run_sink`.  A failure leaves no trace and
never touches other runs.
"""

from __future__ import annotations

import re
import warnings
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa

from ingest.assemble import assemble
from ingest.channel_map import ChannelMap, load_channel_map
from ingest.files import regular_file
from ingest.ingest_key import ingest_key, stored_meta, what_changed
from ingest.readers import reader_for
from ingest.readers.base import DEFAULT_CHUNK_ROWS
from ingest.recording import Recording, SourceInfo
from ingest.reference import Reference, read_reference
from ingest.run_writer import Progress, remove_created, write_streamed
from schemas.atomic import locked, stale_report
from schemas.errors import ConfigError, InputFileError


@dataclass(frozen=True)
class IngestResult:
    run_dir: Path
    run_id: str
    skipped: bool  # True: the same source was already ingested
    recording: Recording | None  # None: streamed in chunks, read it back with ingest.run_reader
    message: str
    warnings: tuple[str, ...] = ()


def read_recording_source(raw_path: Path, cmap: ChannelMap) -> Recording:
    """The whole raw file as one in-memory Recording (small files, tests, API)."""
    regular_file(raw_path, "raw file")
    reader = reader_for(raw_path, cmap.format)
    raw = reader.read(raw_path, cmap)
    if raw.losses:
        raise InputFileError(f"{raw.losses[0]}; refused (damaged file?)", file=raw_path)
    return assemble(raw, cmap)


def default_run_id(raw_path: Path) -> str:
    return re.sub(r"[^0-9A-Za-z_.-]+", "_", raw_path.stem) or "run"


def ingest_run(
    raw_path: Path | Sequence[Path],
    map_path: Path,
    campaign: Path,
    *,
    reference_path: Path | None = None,
    run_id: str | None = None,
    force: bool = False,
    chunk_rows: int = DEFAULT_CHUNK_ROWS,
    progress: Progress | None = None,
    write_mcap: bool = True,
    best_effort: bool = False,
    allow_no_overlap: bool = False,
    strict_units: bool = False,
    notify: Callable[[str], None] | None = None,
) -> IngestResult:
    """Read ``raw_path`` with the channel map at ``map_path`` and write the run folder.

    ``raw_path`` may be a sequence of files of the same run (a DAQ that splits
    one recording into consecutive files, same format and channel map): they
    are read in the given order into one run; each file's first sample must
    come after the previous file's last one (else refused, naming both files
    and times), a first sample that repeats the previous file's last one (same
    time, same values) being dropped once; a gap between files stays a gap; a tacho counter that restarts
    below the previous file's last count is offset by that count
    (:class:`ingest.file_join.FileJoin`).  The run id defaults to the first file's name.

    ``chunk_rows``: rows of the largest table read at a time (bounds memory);
    ``progress(fraction, what)`` is called as the file is read;
    ``write_mcap=False`` skips ``recording.mcap`` (benchmarks, Parquet-only use);
    ``best_effort=True`` ingests a file the reader could not read whole (an
    MDF4 group whose header counts fewer records than its data holds) with a
    warning that names the group and both counts, instead of refusing it;
    ``allow_no_overlap=True`` accepts a reference whose chainage does not
    meet the recording's (otherwise refused; the overlap in m and % is in
    ``run.json`` and the message either way);
    ``strict_units``: a unit the file declares that contradicts the map's is an
    error, not a warning (as ``[source] strict_units = true`` in the map);
    ``notify(message)``: told when the run is being written by another
    process and this call waits for it.

    The run is keyed on everything that determines it (:func:`ingest_key`):
    the same key again is a no-op (``skipped``); a run that exists with
    another key is refused, saying what changed, unless ``force``.

    Examples
    --------
    >>> ingest_run(Path("rec.csv"), Path("channels.toml"), Path("campaign"))  # doctest: +SKIP
    """
    # numpy's floating-point RuntimeWarnings (overflow, invalid) on damaged
    # data would print lines around the one-line error: ingest checks values
    # explicitly (non-finite time, overflow of a unit conversion) instead
    with np.errstate(all="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        return _ingest_run(
            raw_path,
            map_path,
            campaign,
            reference_path=reference_path,
            run_id=run_id,
            force=force,
            chunk_rows=chunk_rows,
            progress=progress,
            write_mcap=write_mcap,
            best_effort=best_effort,
            allow_no_overlap=allow_no_overlap,
            strict_units=strict_units,
            notify=notify,
        )


def _ingest_run(
    raw_path: Path | Sequence[Path],
    map_path: Path,
    campaign: Path,
    *,
    reference_path: Path | None,
    run_id: str | None,
    force: bool,
    chunk_rows: int,
    progress: Progress | None,
    write_mcap: bool,
    best_effort: bool,
    allow_no_overlap: bool,
    strict_units: bool,
    notify: Callable[[str], None] | None,
) -> IngestResult:
    raw_paths = [raw_path] if isinstance(raw_path, Path) else [Path(p) for p in raw_path]
    if not raw_paths:
        raise ConfigError("no raw file given")
    raw_path = raw_paths[0]
    cmap = load_channel_map(map_path)
    if strict_units:
        cmap = replace(cmap, strict_units=True)
    if run_id is not None and not run_id.strip():
        raise ConfigError("--run-id is empty; give a name or leave it out to use the file name")
    run_id = run_id or default_run_id(raw_path)
    if not re.fullmatch(r"[0-9A-Za-z_.-]+", run_id) or run_id.startswith("."):
        raise ConfigError(f"run id {run_id!r} may only hold letters, digits, '_', '-', '.'")
    if chunk_rows < 1:
        raise ConfigError(f"chunk_rows must be >= 1, found {chunk_rows}")
    for p in raw_paths:
        regular_file(p, "raw file")
    if len({p.resolve() for p in raw_paths}) != len(raw_paths):  # after: resolve() fails on a loop
        raise ConfigError("the same raw file is given twice for one run", file=raw_paths[0])
    run_dir = campaign / "runs" / run_id
    sources = [SourceInfo.of(p) for p in raw_paths]
    names = " + ".join(s.name for s in sources)
    if reference_path is None and cmap.reference is not None and cmap.reference.file:
        reference_path = map_path.parent / cmap.reference.file
    if reference_path is not None:
        if cmap.reference is None:
            raise ConfigError(
                "a reference file was given but the channel map has no [reference] table",
                file=map_path,
            )
        regular_file(reference_path, "reference file")
    key = ingest_key(sources, cmap, reference_path, write_mcap)

    runs = run_dir.parent
    created = [p for p in (runs.parent, runs) if not p.exists()]
    runs.mkdir(parents=True, exist_ok=True)
    stale = stale_report(runs)  # what a killed ingest left (even if this one turns out a no-op)
    if stale.left and notify is not None:
        notify(stale.describe())
    try:
        # one writer per run: a second ingest of it waits here, then finds it done
        with locked(
            run_dir,
            on_wait=None
            if notify is None
            else lambda: notify(f"run '{run_id}' is being written by another process: waiting for it"),
        ):
            if run_dir.exists() and not force:
                old = stored_meta(run_dir)
                if old.get("ingest_key") == key:
                    return IngestResult(
                        run_dir,
                        run_id,
                        True,
                        None,
                        f"{names} already ingested as {run_id} (same source, map, reference "
                        "and version); --force redoes it",
                    )
                changed = "; ".join(what_changed(old, key, cmap))
                raise ConfigError(
                    f"run '{run_id}' already exists from another ingest: {changed}; "
                    "--force re-ingests it, or give another --run-id",
                    file=run_dir,
                )
            reference: Reference | None = None
            if reference_path is not None:
                assert cmap.reference is not None
                reference = read_reference(reference_path, cmap.reference)
                pa.default_memory_pool().release_unused()  # the reference's Arrow buffers, before the big read
            readers = [reader_for(p, cmap.format) for p in raw_paths]

            def chunks(type_hints: dict[str, Any]) -> Iterator[tuple[Any, float, int]]:
                for i, (path, reader) in enumerate(zip(raw_paths, readers, strict=True)):
                    kwargs = {"type_hints": type_hints} if reader.retypes else {}
                    for raw, fraction in reader.iter_read(path, cmap, chunk_rows, **kwargs):
                        yield raw, (i + fraction) / len(raw_paths), i

            summary = write_streamed(
                run_dir,
                run_id,
                chunks,
                cmap,
                sources,
                reference,
                reference_path,
                force=force,
                progress=progress,
                write_mcap=write_mcap,
                best_effort=best_effort,
                allow_no_overlap=allow_no_overlap,
                key=key,
            )
    except BaseException:
        remove_created(created)  # a campaign / runs folder this command made
        raise
    overlap_note = f"; {summary['reference_overlap']}" if summary.get("reference_overlap") else ""
    return IngestResult(
        run_dir,
        run_id,
        False,
        None,
        f"ingested {names} -> {run_dir}{overlap_note}",
        tuple(summary["warnings"]),
    )
