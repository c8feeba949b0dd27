"""Ingest one run into ``CAMPAIGN/runs/<run_id>/``, atomically, in bounded memory.

The channel map and the reference are read and validated first; then the
raw file is read chunk by chunk (the reader's ``iter_read``), each chunk
assembled and appended to the Parquet tables and to ``recording.mcap`` in a
folder under a temporary name beside the final one, which is renamed when
everything, including the whole-file checks (time monotonic across chunks,
no channel entirely NaN), has passed.  A failure leaves no trace and never
touches other runs; re-ingesting the same source (same sha256) is a no-op
unless forced.
"""

from __future__ import annotations

import json
import os
import re
import shutil
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from ingest.assemble import assemble
from ingest.channel_map import ChannelMap, load_channel_map
from ingest.mcap_writer import McapRunWriter
from ingest.parquet_io import table_to_arrow, write_parquet
from ingest.provenance import step
from ingest.readers import reader_for
from ingest.readers.base import DEFAULT_CHUNK_ROWS
from ingest.recording import MAIN_TABLE, Recording, SourceInfo, Table
from ingest.reference import Reference, read_reference
from schemas.errors import ConfigError, InputFileError
from schemas.tables import SCHEMA_VERSION
from schemas.version import TRACKFORCE_VERSION

RUN_JSON = "run.json"
MCAP_NAME = "recording.mcap"
Progress = Callable[[float, str], None]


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
    if not raw_path.is_file():
        raise InputFileError("not found", file=raw_path)
    reader = reader_for(raw_path, cmap.format)
    raw = reader.read(raw_path, cmap)
    return assemble(raw, cmap)


def default_run_id(raw_path: Path) -> str:
    return re.sub(r"[^0-9A-Za-z_.-]+", "_", raw_path.stem) or "run"


def _existing_sha(run_dir: Path) -> str | None:
    try:
        meta = json.loads((run_dir / RUN_JSON).read_text())
        return meta["sources"][0]["sha256"]
    except (OSError, KeyError, IndexError, ValueError):
        return None


def ingest_run(
    raw_path: Path,
    map_path: Path,
    campaign: Path,
    *,
    reference_path: Path | None = None,
    run_id: str | None = None,
    force: bool = False,
    chunk_rows: int = DEFAULT_CHUNK_ROWS,
    progress: Progress | None = None,
    write_mcap: bool = True,
    strict_units: bool = False,
) -> IngestResult:
    """Read ``raw_path`` with the channel map at ``map_path`` and write the run folder.

    ``chunk_rows``: rows of the largest table read at a time (bounds memory);
    ``progress(fraction, what)`` is called as the file is read;
    ``write_mcap=False`` skips ``recording.mcap`` (benchmarks, Parquet-only use);
    ``strict_units``: a unit the file declares that contradicts the map's is an
    error, not a warning (as ``[source] strict_units = true`` in the map).

    Examples
    --------
    >>> ingest_run(Path("rec.csv"), Path("channels.toml"), Path("campaign"))  # doctest: +SKIP
    """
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
    if not raw_path.is_file():
        raise InputFileError(
            "is a folder, not a raw file" if raw_path.is_dir() else "not found", file=raw_path
        )
    run_dir = campaign / "runs" / run_id
    source = SourceInfo.of(raw_path)
    if run_dir.exists() and not force:
        if _existing_sha(run_dir) == source.sha256:
            return IngestResult(
                run_dir,
                run_id,
                True,
                None,
                f"{raw_path.name} already ingested as {run_id} (same sha256); --force redoes it",
            )
        raise ConfigError(
            f"run '{run_id}' already exists from another source; use --force or another --run-id",
            file=run_dir,
        )

    reference: Reference | None = None
    if reference_path is None and cmap.reference is not None and cmap.reference.file:
        reference_path = map_path.parent / cmap.reference.file
    if reference_path is not None:
        if cmap.reference is None:
            raise ConfigError(
                "a reference file was given but the channel map has no [reference] table",
                file=map_path,
            )
        if not reference_path.is_file():
            raise InputFileError("reference file not found", file=reference_path)
        reference = read_reference(reference_path, cmap.reference)
        pa.default_memory_pool().release_unused()  # the reference's Arrow buffers, before the big read
    reader = reader_for(raw_path, cmap.format)

    def chunks(type_hints: dict[str, Any]):
        kwargs = {"type_hints": type_hints} if reader.name in ("csv", "mcap") else {}
        return reader.iter_read(raw_path, cmap, chunk_rows, **kwargs)

    summary = _write_streamed(
        run_dir,
        run_id,
        chunks,
        cmap,
        source,
        reference,
        reference_path,
        force=force,
        progress=progress,
        write_mcap=write_mcap,
    )
    return IngestResult(
        run_dir,
        run_id,
        False,
        None,
        f"ingested {raw_path.name} -> {run_dir}",
        tuple(summary["warnings"]),
    )


@dataclass
class _TableStats:
    rows: int = 0
    start_ns: int = 0
    end_ns: int = 0
    time_source: str = ""
    channels: dict[str, dict[str, Any]] = field(default_factory=dict)
    nan_counts: dict[str, int] = field(default_factory=dict)
    file: str = ""


class _RunSink:
    """Appends chunks of a Recording to the Parquet tables and the MCAP file in ``folder``."""

    def __init__(
        self,
        folder: Path,
        run_meta: dict[str, Any],
        prov: list[dict[str, Any]],
        channel_map_text: str,
        write_mcap: bool = True,
    ) -> None:
        self.folder = folder
        self.run_meta = run_meta
        self.prov = prov
        self.channel_map_text = channel_map_text
        self.writers: dict[str, pq.ParquetWriter] = {}
        self.schemas: dict[str, pa.Schema] = {}
        self.stats: dict[str, _TableStats] = {}
        self.first_series: dict[str, dict[str, Any]] = {}
        self.mcap_file = (folder / MCAP_NAME).open("wb") if write_mcap else None
        self.mcap = McapRunWriter(self.mcap_file) if self.mcap_file is not None else None
        self.warnings: list[str] = []
        self.attributes: dict[str, Any] = {}
        self.source_file = ""

    def add(self, rec: Recording) -> None:
        for w in rec.warnings:
            if w not in self.warnings:
                self.warnings.append(w)
        self.attributes = rec.source_attributes or self.attributes
        filled = {name: self._add_table(name, t) for name, t in rec.tables.items()}
        if self.mcap is not None:
            self.mcap.add(replace(rec, tables=filled))

    def _fill_missing(self, name: str, t: Table, st: _TableStats) -> Table:
        """A later chunk lacking some of the first chunk's channels (an MCAP
        field absent from every message of the chunk): those samples are
        dropouts, NaN (or empty text), in the first chunk's column order."""
        first = self.first_series[name]
        if list(t.channels) == list(first):
            return t
        extra = [c for c in t.channels if c not in first]
        if extra:
            raise InputFileError(
                f"table '{name}' gains channel(s) {extra} at sample {st.rows} (not in its first {st.rows} rows)",
                file=t.file,
            )
        channels = {}
        for cname, s0 in first.items():
            s = t.channels.get(cname)
            if s is None:
                if s0.values.dtype.kind == "f":
                    values = np.full(len(t), np.nan)
                elif s0.values.dtype == object:
                    values = np.full(len(t), None, dtype=object)
                else:
                    raise InputFileError(
                        f"integer channel has no value in rows {st.rows}..{st.rows + len(t) - 1}",
                        file=t.file,
                        channel=cname,
                    )
                s = replace(s0, values=values)
            channels[cname] = s
        return Table(
            t.name,
            t.time_ns,
            channels,
            file=t.file,
            time_source=t.time_source,
            row_offset=t.row_offset,
        )

    def _add_table(self, name: str, t: Table) -> Table:
        self.source_file = t.file
        st = self.stats.get(name)
        if st is not None:
            t = self._fill_missing(name, t, st)
        if st is not None and int(t.time_ns[0]) <= st.end_ns:
            kind = "duplicate" if int(t.time_ns[0]) == st.end_ns else "non-monotonic"
            raise InputFileError(
                f"{kind} timestamp at sample {st.rows}: {int(t.time_ns[0])} ns after {st.end_ns} ns",
                file=t.file,
                channel=t.time_source or None,
            )
        arrow = table_to_arrow(t, run=self.run_meta, provenance=self.prov, channel_map=self.channel_map_text)
        if st is None:
            st = self.stats[name] = _TableStats(
                start_ns=int(t.time_ns[0]),
                time_source=t.time_source,
                channels={
                    s.name: {
                        "unit": s.unit,
                        "source_column": s.source_column,
                        "source_unit": s.source_unit,
                        "canonical": s.canonical,
                    }
                    for s in t.channels.values()
                },
                nan_counts=dict.fromkeys(t.channels, 0),
                file=f"{name}.parquet",
            )
            self.schemas[name] = arrow.schema
            self.first_series[name] = dict(t.channels)
            # dictionary pages only for text: on float samples they cost 1.5x the
            # write time and make the file bigger (measured on a 2 h run)
            text = [
                f.name for f in arrow.schema if pa.types.is_string(f.type) or pa.types.is_large_string(f.type)
            ]
            self.writers[name] = pq.ParquetWriter(
                self.folder / st.file,
                arrow.schema,
                compression="zstd",
                use_dictionary=text or False,
            )
        else:
            arrow = self._conform(name, arrow, st)
        self.writers[name].write_table(arrow, row_group_size=1 << 20)
        for ch, n in t.nan_counts().items():
            st.nan_counts[ch] += n
        st.rows += len(t)
        st.end_ns = int(t.time_ns[-1])
        return t

    def _conform(self, name: str, arrow: pa.Table, st: _TableStats) -> pa.Table:
        """A later chunk in the first chunk's schema (same columns; types widened losslessly or refused)."""
        schema = self.schemas[name]
        if arrow.schema.names != schema.names:
            missing = [n for n in schema.names if n not in arrow.schema.names]
            extra = [n for n in arrow.schema.names if n not in schema.names]
            raise InputFileError(
                f"table '{name}' changes its columns at sample {st.rows} (missing {missing}, new {extra})",
                file=self.source_file,
            )
        if arrow.schema.equals(schema, check_metadata=False):
            return arrow.replace_schema_metadata(schema.metadata)
        cols = []
        for f, col in zip(schema, arrow.columns, strict=True):
            if col.type == f.type:
                cols.append(col)
                continue
            try:
                cols.append(col.cast(f.type, safe=True))
            except (pa.ArrowInvalid, pa.ArrowNotImplementedError):
                if pa.types.is_integer(f.type) and pa.types.is_floating(col.type):
                    # an integer channel that gets dropouts later: read again, as float from the start
                    from ingest.readers.csv_reader import RetypeNeeded

                    raise RetypeNeeded(self.first_series[name][f.name].source_column, pa.float64()) from None
                raise InputFileError(
                    f"column '{f.name}' changes type from {f.type} to {col.type} at sample {st.rows}",
                    file=self.source_file,
                    channel=f.name,
                ) from None
        return pa.Table.from_arrays(cols, schema=schema)

    def close(self) -> dict[str, int]:
        for w in self.writers.values():
            w.close()
        if self.mcap is None or self.mcap_file is None:
            return {}
        counts = self.mcap.finish(self.run_meta, self.prov, self.channel_map_text)
        self.mcap_file.close()
        return counts

    def abort(self) -> None:
        for w in self.writers.values():
            try:
                w.close()
            except Exception:  # noqa: BLE001 - the folder is deleted anyway
                pass
        if self.mcap_file is not None:
            self.mcap_file.close()


def _check_complete(stats: dict[str, _TableStats], cmap: ChannelMap, source_file: str) -> None:
    """Whole-source checks that no single chunk can make."""
    if MAIN_TABLE not in stats:
        raise InputFileError("the channels mapped on the main clock have no samples", file=source_file)
    for spec in cmap.channels.values():
        st = next((s for s in stats.values() if spec.name in s.channels), None)
        if st is None:
            raise InputFileError(
                f"column '{spec.column}' has no samples in the file",
                file=source_file,
                channel=spec.name,
            )
        if st.rows and st.nan_counts.get(spec.name, 0) == st.rows and spec.name != "tacho":
            raise InputFileError(
                f"column '{spec.column}' is empty: all {st.rows} samples are NaN",
                file=source_file,
                channel=spec.name,
            )


def _write_streamed(
    run_dir: Path,
    run_id: str,
    chunks: Callable[[dict[str, Any]], Any],
    cmap: ChannelMap,
    source: SourceInfo,
    reference: Reference | None,
    reference_path: Path | None,
    *,
    force: bool,
    progress: Progress | None,
    write_mcap: bool = True,
) -> dict[str, Any]:
    from ingest.readers.csv_reader import RetypeNeeded

    runs = run_dir.parent
    created = [p for p in (runs.parent, runs) if not p.exists()]
    runs.mkdir(parents=True, exist_ok=True)
    tmp = runs / f".{run_id}.tmp-{os.getpid()}"
    run_meta = cmap.run.to_dict() | {"run_id": run_id}
    prov = [step("ingest", source=source.to_dict(), channel_map=cmap.text)]
    type_hints: dict[str, Any] = {}
    try:
        for _attempt in range(64):
            if tmp.exists():
                shutil.rmtree(tmp)
            tmp.mkdir()
            sink = _RunSink(tmp, run_meta, prov, cmap.text, write_mcap)
            try:
                offsets: dict[str, int] = {}
                for raw, fraction in chunks(type_hints):
                    rec = (
                        raw
                        if isinstance(raw, Recording)
                        else assemble(raw, cmap, chunked=True, row_offsets=offsets)
                    )
                    sink.add(rec)
                    offsets = {name: st.rows for name, st in sink.stats.items()}
                    if progress is not None:
                        progress(fraction, f"{sum(s.rows for s in sink.stats.values())} samples")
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
            _check_complete(sink.stats, cmap, sink.source_file or source.name)
            counts = sink.close()
            break
        else:  # pragma: no cover
            raise InputFileError("column types do not settle", file=source.name)
        if reference is not None:
            write_parquet(reference.to_arrow(run_meta, prov), tmp / "reference.parquet")
        summary = _run_meta(run_id, sink, source, reference, reference_path, counts)
        (tmp / RUN_JSON).write_text(json.dumps(summary, indent=2, default=str))
        if run_dir.exists():
            if not force:
                raise ConfigError(f"run '{run_id}' already exists", file=run_dir)
            trash = runs / f".{run_id}.old-{os.getpid()}"
            os.replace(run_dir, trash)
            os.replace(tmp, run_dir)
            shutil.rmtree(trash, ignore_errors=True)
        else:
            os.replace(tmp, run_dir)
        return summary
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        for p in reversed(created):
            try:
                p.rmdir()
            except OSError:
                pass
        raise


def _run_meta(
    run_id: str,
    sink: _RunSink,
    source: SourceInfo,
    reference: Reference | None,
    reference_path: Path | None,
    counts: dict[str, int],
) -> dict[str, Any]:
    tables = {
        name: {
            "file": st.file,
            "rows": st.rows,
            "time_source": st.time_source,
            "start_ns": st.start_ns,
            "end_ns": st.end_ns,
            "channels": st.channels,
            "nan_counts": st.nan_counts,
        }
        for name, st in sink.stats.items()
    }
    main = sink.stats[MAIN_TABLE]
    return {
        "run_id": run_id,
        "schema_version": SCHEMA_VERSION,
        "trackforce_version": TRACKFORCE_VERSION,
        "run": sink.run_meta | {"run_id": run_id},
        "sources": [source.to_dict()],
        "reference": None
        if reference is None
        else {
            "file": "reference.parquet",
            "source": SourceInfo.of(reference_path).to_dict() if reference_path else None,
            "rows": int(reference.chainage_m.size),
            "chainage_m": [float(reference.chainage_m.min()), float(reference.chainage_m.max())],
        },
        "time_span_s": (main.end_ns - main.start_ns) / 1e9,
        "tables": tables,
        "mcap": {"file": MCAP_NAME, "messages": counts} if counts else None,
        "source_attributes": sink.attributes,
        "warnings": sink.warnings,
    }


def write_run_folder(
    run_dir: Path,
    run_id: str,
    recording: Recording,
    reference: Reference | None,
    raw_path: Path,
    reference_path: Path | None,
    *,
    force: bool,
    cmap: ChannelMap | None = None,
) -> None:
    """Write an in-memory ``recording`` as a run folder (the streamed path with one chunk)."""
    from ingest.channel_map import parse_channel_map

    cmap = cmap or parse_channel_map(recording.channel_map_text, "<stored channel map>")
    source = recording.sources[0] if recording.sources else SourceInfo.of(raw_path)
    _write_streamed(
        run_dir,
        run_id,
        lambda _hints: iter([(recording, 1.0)]),
        cmap,
        source,
        reference,
        reference_path,
        force=force,
        progress=None,
    )
