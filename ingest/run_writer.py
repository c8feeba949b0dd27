"""Write one run folder from a stream of raw chunks, all of it or nothing.

Every chunk is assembled (:func:`ingest.assemble.assemble`), joined across
files (:class:`ingest.file_join.FileJoin`) and appended to a
:class:`ingest.run_sink.RunSink` in a folder under a temporary name
(:func:`schemas.atomic.atomic_dir`); the whole-source checks, the clocks,
the reference's overlap, the stored channel map and ``run.json`` follow, and
the folder is renamed into place only when all of them have passed.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
from collections.abc import Callable, Iterator
from dataclasses import replace
from pathlib import Path
from typing import Any

import pyarrow.parquet as pq

from ingest.assemble import assemble
from ingest.channel_map import FORCE_CHANNELS, ChannelMap
from ingest.file_join import FileJoin
from ingest.force_clock import check_clocks, onto_force_clock
from ingest.ingest_key import RUN_JSON
from ingest.parquet_io import write_parquet
from ingest.provenance import step
from ingest.readers.base import RawSource, RetypeNeeded
from ingest.recording import MAIN_TABLE, Recording, SourceInfo
from ingest.reference import Overlap, Reference, overlap, travelled_m
from ingest.run_sink import RunSink, check_complete, run_summary
from ingest.speed_check import check_speed
from schemas.atomic import atomic_dir
from schemas.errors import ConfigError, InputFileError

CHANNEL_MAP_NAME = "channels.toml"  # the channel map the run was made with, stored once
Progress = Callable[[float, str], None]
#: ``(type_hints) -> (raw chunk, fraction read, index of its file)``
Chunks = Callable[[dict[str, Any]], Iterator[tuple[Any, float, int]]]


def _check_losses(raw: RawSource, best_effort: bool, warnings: list[str]) -> None:
    """What the reader could not read: refused, or with best effort a warning."""
    if raw.losses and not best_effort:
        raise InputFileError(
            f"{raw.losses[0]}; refused (damaged file?) - --best-effort ingests what can be read",
            file=raw.path,
        )
    for loss in raw.losses:
        if f"best effort: {loss}" not in warnings:
            warnings.append(f"best effort: {loss}")


ODOMETRY_CHANNELS = ("tacho", "odometer", "speed")


def _without_lost(raw: RawSource, cmap: ChannelMap, warnings: list[str]) -> ChannelMap:
    """``cmap`` without the channels whose columns the damage took entirely
    (``raw.lost``), each said in ``warnings``; a wheel force, or the last source of
    odometry, is needed: its loss is refused, naming it."""
    gone = {
        name: spec
        for name, spec in cmap.channels.items()
        if spec.column in raw.lost.get(spec.group or spec.topic or cmap.group or cmap.topic or "", [])
    }
    if not gone:
        return cmap
    left = {k: v for k, v in cmap.channels.items() if k not in gone}
    needed = [k for k in gone if k in FORCE_CHANNELS]
    if needed or not any(k in left for k in ODOMETRY_CHANNELS):
        name = needed[0] if needed else next(k for k in gone if k in ODOMETRY_CHANNELS)
        raise InputFileError(
            f"column '{gone[name].column}' has no sample before the cut (truncated file): "
            "the run cannot be made without it",
            file=raw.path,
            channel=name,
        )
    for name, spec in gone.items():
        note = f"best effort: channel '{name}' (column '{spec.column}') left out: no sample before the cut"
        if note not in warnings:
            warnings.append(note)
    return replace(cmap, channels=left)


def _read_into(
    folder: Path,
    chunks: Chunks,
    cmap: ChannelMap,
    sources: list[SourceInfo],
    run_meta: dict[str, Any],
    prov: list[dict[str, Any]],
    progress: Progress | None,
    write_mcap: bool,
    best_effort: bool,
) -> tuple[RunSink, dict[str, int], ChannelMap]:
    """Stream every chunk into a :class:`RunSink` in ``folder``; read again
    from the start, with the wider type, when a column's inferred type did
    not hold (``RetypeNeeded``); with ``best_effort``, without the channels the damage
    took entirely (:func:`_without_lost`: the map used is returned).  ``chunks`` yields ``(raw, fraction, i)``, ``i``
    the index in ``sources`` of the file the chunk comes from (:class:`ingest.file_join.FileJoin`)."""
    source = sources[0]
    asked = cmap
    type_hints: dict[str, Any] = {}
    for _attempt in range(64):
        for p in folder.iterdir():  # what an abandoned attempt wrote
            shutil.rmtree(p) if p.is_dir() else p.unlink()
        sink = RunSink(folder, run_meta, prov, write_mcap)
        try:
            offsets: dict[str, int] = {}
            join = FileJoin(sources)
            groups: set[str] | None = None  # what the reader found in the file(s), for check_complete
            for raw, fraction, part in chunks(type_hints):
                if not isinstance(raw, Recording):
                    _check_losses(raw, best_effort, sink.warnings)
                    if raw.lost:
                        cmap = _without_lost(raw, asked, sink.warnings)
                    groups = (groups or set()) | set(raw.groups)
                rec = (
                    raw
                    if isinstance(raw, Recording)
                    else assemble(raw, cmap, chunked=True, row_offsets=offsets)
                )
                rec = join.add(rec, part, sink.stats)
                sink.add(rec)
                offsets = {name: st.rows for name, st in sink.stats.items()}
                if progress is not None:
                    progress(fraction, f"{sum(s.rows for s in sink.stats.values())} samples")
            sink.warnings.extend(join.deduplicated)
        except RetypeNeeded as r:  # a column's inferred type did not hold: read again
            sink.abort()
            if type_hints.get(r.column) == r.type:
                raise InputFileError(
                    f"column '{r.column}' changes type within the file ({r.type} did not settle it)",
                    file=source.name,
                ) from None
            type_hints[r.column] = r.type
            continue
        except BaseException:
            sink.abort()
            raise
        check_complete(sink.stats, cmap, sink.source_file or source.name, groups)
        counts = sink.close()
        sink.clocks, notes = check_clocks(sink.stats, cmap, MAIN_TABLE, sink.source_file or source.name)
        sink.warnings.extend(notes)
        sink.resampled, notes = onto_force_clock(
            folder, sink.stats, cmap, MAIN_TABLE, sink.source_file or source.name
        )
        sink.warnings.extend(notes)
        return sink, counts, cmap
    raise InputFileError("column types do not settle", file=source.name)  # pragma: no cover


def _motion(folder: Path, sink: RunSink, cmap: ChannelMap) -> tuple[dict[str, Any], Any, Any]:
    """The main table's odometry and speed columns, its ``time_ns`` and the
    tacho's (pulses_per_rev, wheel_diameter_m) or None, read once for the
    speed check and the reference's overlap."""
    cols: list[str] = [c for c in ("tacho", "odometer", "speed") if c in sink.stats[MAIN_TABLE].channels]
    table = pq.read_table(folder / sink.stats[MAIN_TABLE].file, columns=["time_ns", *cols])
    spec = cmap.channels.get("tacho")
    tacho = (spec.pulses_per_rev, spec.wheel_diameter_m) if spec and spec.pulses_per_rev else None
    columns: dict[str, Any] = {c: table.column(c).to_numpy(zero_copy_only=False) for c in cols}
    return columns, table.column("time_ns").to_numpy(), tacho


def _reference_overlap(
    motion: tuple[dict[str, Any], Any, Any],
    sink: RunSink,
    cmap: ChannelMap,
    reference: Reference,
    reference_path: Path | None,
    allow_no_overlap: bool,
) -> Overlap | None:
    """The reference's overlap with the recording; none at all is refused unless allowed."""
    travelled = travelled_m(*motion)
    if travelled is None:
        return None
    cover = overlap(reference, cmap.run.start_chainage_m, cmap.run.direction, travelled)
    if cover.overlap_m <= 0 and not allow_no_overlap:
        raise InputFileError(
            f"{cover.describe()}: no overlap (wrong [run] start_chainage_m, or [reference] chainage unit?); "
            "--allow-no-overlap ingests it anyway",
            file=reference_path or reference.file,
        )
    if cover.fraction < 0.9:
        sink.warnings.append(cover.describe())
    return cover


def write_streamed(
    run_dir: Path,
    run_id: str,
    chunks: Chunks,
    cmap: ChannelMap,
    sources: list[SourceInfo],
    reference: Reference | None,
    reference_path: Path | None,
    *,
    force: bool,
    progress: Progress | None,
    write_mcap: bool = True,
    best_effort: bool = False,
    allow_no_overlap: bool = False,
    key: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """Write the run folder through :func:`schemas.atomic.atomic_dir`: all of it or nothing."""
    runs = run_dir.parent
    created = [p for p in (runs.parent, runs) if not p.exists()]
    runs.mkdir(parents=True, exist_ok=True)
    run_meta = cmap.run.to_dict() | {"run_id": run_id}
    # the map is stored once, as CHANNEL_MAP_NAME in the run folder; every
    # output's metadata names it by its sha256 instead of carrying its text
    map_ref = {"file": CHANNEL_MAP_NAME, "sha256": hashlib.sha256(cmap.text.encode()).hexdigest()}
    # one file: its source, as always; several: every one, in their order
    files = (
        {"source": sources[0].to_dict()} if len(sources) == 1 else {"sources": [s.to_dict() for s in sources]}
    )
    prov = [step("ingest", **files, channel_map=map_ref)]
    try:
        with atomic_dir(run_dir, replace=force) as tmp:
            sink, counts, cmap = _read_into(
                tmp, chunks, cmap, sources, run_meta, prov, progress, write_mcap, best_effort
            )
            motion = _motion(tmp, sink, cmap)
            check_speed(
                *motion,
                sink.stats[MAIN_TABLE].channels.get("speed"),
                str(sink.source_file or sources[0].name),
                sink.stats[MAIN_TABLE].channels.get("odometer"),
            )
            cover = None
            if reference is not None:
                cover = _reference_overlap(motion, sink, cmap, reference, reference_path, allow_no_overlap)
                write_parquet(reference.to_arrow(run_meta, prov), tmp / "reference.parquet")
            (tmp / CHANNEL_MAP_NAME).write_text(cmap.text, encoding="utf-8")
            summary = run_summary(run_id, sink, sources, reference, reference_path, counts)
            summary["channel_map"] = map_ref
            summary["ingest_key"] = key
            if cover is not None:
                summary["reference"] |= cover.to_dict()
                summary["reference_overlap"] = cover.describe()
            (tmp / RUN_JSON).write_text(json.dumps(summary, indent=2, default=str))
        return summary
    except FileExistsError:
        if not run_dir.exists():
            raise
        raise ConfigError(f"run '{run_id}' already exists", file=run_dir) from None
    except OSError as exc:
        remove_created(created)
        if exc.filename is None:  # Arrow's and zstd's write errors name no file: say which run
            strerror = os.strerror(exc.errno) if exc.errno else (exc.strerror or str(exc))
            raise OSError(exc.errno, f"writing the run folder: {strerror}", str(run_dir)) from None
        raise
    except BaseException:
        remove_created(created)
        raise


def remove_created(created: list[Path]) -> None:
    """The campaign folders this ingest made, if they stayed empty."""
    for p in reversed(created):
        try:
            p.rmdir()
        except OSError:
            pass
