"""Ingest one run into ``CAMPAIGN/runs/<run_id>/``, atomically, in bounded memory.

The channel map and the reference are read and validated first; then the
raw file is read chunk by chunk (the reader's ``iter_read``), each chunk
assembled and appended to the Parquet tables and to ``recording.mcap`` in a
folder under a temporary name beside the final one (:func:`schemas.atomic.atomic_dir`),
which is renamed when everything, including the whole-file checks (time
monotonic across chunks, no channel entirely NaN), has passed.  The sink and
``run.json`` live in :mod:`ingest.run_sink`.  A failure leaves no trace and never
touches other runs; re-ingesting the same source (same sha256) is a no-op
unless forced.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import shutil
import warnings
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from ingest.assemble import assemble
from ingest.channel_map import ChannelMap, load_channel_map
from ingest.files import regular_file
from ingest.force_clock import onto_force_clock
from ingest.parquet_io import write_parquet
from ingest.provenance import step
from ingest.readers import reader_for
from ingest.readers.base import DEFAULT_CHUNK_ROWS, RawSource, RetypeNeeded
from ingest.recording import MAIN_TABLE, Recording, SourceInfo
from ingest.reference import Overlap, Reference, overlap, read_reference, travelled_m
from ingest.run_sink import RunSink, check_complete, run_summary
from schemas.atomic import atomic_dir, clean_stale, locked
from schemas.errors import ConfigError, InputFileError
from schemas.tables import SCHEMA_VERSION
from schemas.version import TRACKFORCE_VERSION

RUN_JSON = "run.json"
CHANNEL_MAP_NAME = "channels.toml"  # the channel map the run was made with, stored once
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
    regular_file(raw_path, "raw file")
    reader = reader_for(raw_path, cmap.format)
    raw = reader.read(raw_path, cmap)
    if raw.losses:
        raise InputFileError(f"{raw.losses[0]}; refused (damaged file?)", file=raw_path)
    return assemble(raw, cmap)


def default_run_id(raw_path: Path) -> str:
    return re.sub(r"[^0-9A-Za-z_.-]+", "_", raw_path.stem) or "run"


def ingest_key(
    source: SourceInfo | Sequence[SourceInfo],
    cmap: ChannelMap,
    reference_path: Path | None,
    write_mcap: bool,
) -> dict[str, Any]:
    """Everything that determines an ingest's output: the raw file(s) in their
    order, the channel map, the reference file, trackforce's version, the
    options.  The same key again is a no-op; stored in ``run.json`` as ``ingest_key``."""
    sources = [source] if isinstance(source, SourceInfo) else list(source)
    return {
        "sources": [s.to_dict() for s in sources],
        "channel_map_sha256": hashlib.sha256(cmap.text.encode("utf-8")).hexdigest(),
        "reference": None if reference_path is None else SourceInfo.of(reference_path).to_dict(),
        "trackforce_version": TRACKFORCE_VERSION,
        "schema_version": SCHEMA_VERSION,
        "options": {"mcap": write_mcap, "strict_units": cmap.strict_units},
    }


def _existing(run_dir: Path) -> dict[str, Any]:
    try:
        meta = json.loads((run_dir / RUN_JSON).read_text())
    except (OSError, ValueError):
        return {}
    return meta if isinstance(meta, dict) else {}


def _short(sha: object) -> str:
    return str(sha)[:12] if sha else "none"


def _what_changed(old_meta: dict[str, Any], key: dict[str, Any], cmap: ChannelMap) -> list[str]:
    """What differs between the stored run's key and ``key``, in words."""
    old = old_meta.get("ingest_key")
    if not isinstance(old, dict):
        return ["the run was written by a trackforce that kept no ingest key (re-ingest it with --force)"]
    changes = []
    if old.get("sources") != key["sources"]:

        def files(sources: list[dict[str, Any]]) -> str:
            return " + ".join(f"{s.get('name')} sha256 {_short(s.get('sha256'))}" for s in sources) or "none"

        what = "the raw file" if len(key["sources"]) == 1 else "the raw files"
        changes.append(f"{what} ({files(old.get('sources') or [{}])} -> {files(key['sources'])})")
    if old.get("channel_map_sha256") != key["channel_map_sha256"]:
        new_run = cmap.run.to_dict()
        old_run = {k: v for k, v in (old_meta.get("run") or {}).items() if k != "run_id"}
        keys = [k for k in dict.fromkeys([*old_run, *new_run]) if old_run.get(k) != new_run.get(k)]
        detail = ", ".join(f"[run] {k} {old_run.get(k)!r} -> {new_run.get(k)!r}" for k in keys)
        changes.append(
            "the channel map"
            + (f" ({detail})" if detail else "")
            + f" (sha256 {_short(old.get('channel_map_sha256'))} -> {_short(key['channel_map_sha256'])})"
        )
    if old.get("reference") != key["reference"]:
        o, n = old.get("reference") or {}, key["reference"] or {}
        changes.append(
            f"the reference ({o.get('name', 'none')} sha256 {_short(o.get('sha256'))} -> "
            f"{n.get('name', 'none')} sha256 {_short(n.get('sha256'))})"
        )
    for k in ("trackforce_version", "schema_version"):
        if old.get(k) != key[k]:
            changes.append(f"{k.replace('_', ' ')} {old.get(k)} -> {key[k]}")
    if old.get("options") != key["options"]:
        changes.append(f"the options ({old.get('options')} -> {key['options']})")
    return changes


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
    (:class:`_FileJoin`).  The run id defaults to the first file's name.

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
    clean_stale(runs)  # what a killed ingest left (even if this one turns out a no-op)
    try:
        # one writer per run: a second ingest of it waits here, then finds it done
        with locked(
            run_dir,
            on_wait=None
            if notify is None
            else lambda: notify(f"run '{run_id}' is being written by another process: waiting for it"),
        ):
            if run_dir.exists() and not force:
                old = _existing(run_dir)
                if old.get("ingest_key") == key:
                    return IngestResult(
                        run_dir,
                        run_id,
                        True,
                        None,
                        f"{names} already ingested as {run_id} (same source, map, reference "
                        "and version); --force redoes it",
                    )
                changed = "; ".join(_what_changed(old, key, cmap))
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

            summary = _write_streamed(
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
        _remove_created(created)  # a campaign / runs folder this command made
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


def _read_into(
    folder: Path,
    chunks: Callable[[dict[str, Any]], Iterator[tuple[Any, float, int]]],
    cmap: ChannelMap,
    sources: list[SourceInfo],
    run_meta: dict[str, Any],
    prov: list[dict[str, Any]],
    progress: Progress | None,
    write_mcap: bool,
    best_effort: bool,
) -> tuple[RunSink, dict[str, int]]:
    """Stream every chunk into a :class:`RunSink` in ``folder``; read again
    from the start, with the wider type, when a column's inferred type did
    not hold (``RetypeNeeded``).  ``chunks`` yields ``(raw, fraction, i)``, ``i``
    the index in ``sources`` of the file the chunk comes from (:func:`_FileJoin`)."""
    source = sources[0]
    type_hints: dict[str, Any] = {}
    for _attempt in range(64):
        for p in folder.iterdir():  # what an abandoned attempt wrote
            shutil.rmtree(p) if p.is_dir() else p.unlink()
        sink = RunSink(folder, run_meta, prov, write_mcap)
        try:
            offsets: dict[str, int] = {}
            join = _FileJoin(sources)
            for raw, fraction, part in chunks(type_hints):
                if not isinstance(raw, Recording):
                    _check_losses(raw, best_effort, sink.warnings)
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
        check_complete(sink.stats, cmap, sink.source_file or source.name)
        counts = sink.close()
        sink.resampled, notes = onto_force_clock(
            folder, sink.stats, cmap, MAIN_TABLE, sink.source_file or source.name
        )
        sink.warnings.extend(notes)
        return sink, counts
    raise InputFileError("column types do not settle", file=source.name)  # pragma: no cover


class _FileJoin:
    """Several consecutive files of one run, joined chunk by chunk: at each
    file's first chunk, every table's first time must come after the previous
    file's last (else refused, naming both files and times), except that a
    first sample equal to the previous file's last one, same time and same
    values (a DAQ that repeats the boundary sample in both files), is dropped
    once; the same time with other values is refused.  A ``tacho`` counter
    whose first value is below the previous file's last count (the DAQ
    restarted it) is offset by that count from then on, so the count goes on
    rising; a counter that continues is left as it is."""

    def __init__(self, sources: list[SourceInfo]) -> None:
        self.sources = sources
        self.part = 0
        self.tacho_offset = 0.0
        self.last_tacho: float | None = None
        self.last_rows: dict[str, dict[str, Any]] = {}  # table -> channel -> its last value so far
        self.deduplicated: list[str] = []  # what was dropped, for the ingest's warnings

    def add(self, rec: Recording, part: int, stats: dict[str, Any]) -> Recording:
        first_chunk = part != self.part
        if first_chunk:
            self.part = part
            self._restart_tacho(rec)
        tables = rec.tables
        if self.tacho_offset:
            tables = {
                name: _offset_tacho(t, self.tacho_offset) if "tacho" in t.channels else t
                for name, t in tables.items()
            }
        if first_chunk:
            tables = self._check_order(tables, stats)
        if tables is not rec.tables:
            rec = replace(rec, tables=tables)
        for name, t in tables.items():
            if len(t):
                self.last_rows[name] = {c: s.values[-1] for c, s in t.channels.items()}
            if "tacho" in t.channels:
                v = np.asarray(t.channels["tacho"].values, dtype=float)
                ok = v[np.isfinite(v)]
                if ok.size:
                    self.last_tacho = float(ok[-1])
        return rec

    def _check_order(self, tables: dict[str, Any], stats: dict[str, Any]) -> dict[str, Any]:
        prev, this = self.sources[self.part - 1], self.sources[self.part]
        out = dict(tables)
        for name, t in tables.items():
            st = stats.get(name)
            if st is None or not len(t.time_ns) or int(t.time_ns[0]) > st.end_ns:
                continue
            where = f"{this.name} starts at {_seconds(int(t.time_ns[0]))} but {prev.name} ends at {_seconds(st.end_ns)}"
            if int(t.time_ns[0]) == st.end_ns:
                last = self.last_rows.get(name, {})
                differ = [
                    c for c, s in t.channels.items() if c not in last or not _same_value(s.values[0], last[c])
                ]
                if differ:
                    raise InputFileError(
                        f"{this.name} starts with the sample at {_seconds(st.end_ns)} that {prev.name} ends with, "
                        f"but with other values ({', '.join(differ)}; table '{name}'): a repeated boundary sample "
                        "must repeat the values too",
                        file=this.name,
                        channel=t.channels[differ[0]].source_column or None,
                    )
                self.deduplicated.append(
                    f"{this.name}: its first sample (table '{name}', {_seconds(st.end_ns)}) repeats "
                    f"{prev.name}'s last, dropped once"
                )
                if len(t) == 1:
                    del out[name]
                    continue
                out[name] = replace(
                    t,
                    time_ns=t.time_ns[1:],
                    channels={c: replace(s, values=s.values[1:]) for c, s in t.channels.items()},
                    row_offset=t.row_offset + 1,
                )
                continue
            raise InputFileError(
                f"{where} (table '{name}'): the files of one run must follow each other in time, "
                "given in their order",
                file=this.name,
                channel=t.time_source or None,
            )
        return out

    def _restart_tacho(self, rec: Recording) -> None:
        if self.last_tacho is None:
            return
        for t in rec.tables.values():
            if "tacho" not in t.channels:
                continue
            v = np.asarray(t.channels["tacho"].values, dtype=float) + self.tacho_offset
            ok = v[np.isfinite(v)]
            if ok.size and ok[0] < self.last_tacho:
                self.tacho_offset += self.last_tacho
            return


def _same_value(a: Any, b: Any) -> bool:
    """Equal, a NaN (a dropout) equal to a NaN."""
    if a == b:
        return True
    try:
        return bool(np.isnan(a) and np.isnan(b))
    except TypeError:
        return False


def _seconds(ns: int) -> str:
    return f"{ns / 1e9:.6f} s"


def _offset_tacho(t: Any, offset: float) -> Any:
    s = t.channels["tacho"]
    values = s.values + (int(offset) if s.values.dtype.kind in "iu" else offset)
    return replace(t, channels=t.channels | {"tacho": replace(s, values=values)})


def _reference_overlap(
    folder: Path,
    sink: RunSink,
    cmap: ChannelMap,
    reference: Reference,
    reference_path: Path | None,
    allow_no_overlap: bool,
) -> Overlap | None:
    """The reference's overlap with the recording; none at all is refused unless allowed."""
    cols = [c for c in ("tacho", "odometer", "speed") if c in sink.stats[MAIN_TABLE].channels]
    table = pq.read_table(folder / sink.stats[MAIN_TABLE].file, columns=["time_ns", *cols])
    spec = cmap.channels.get("tacho")
    tacho = (spec.pulses_per_rev, spec.wheel_diameter_m) if spec and spec.pulses_per_rev else None
    travelled = travelled_m(
        {c: table.column(c).to_numpy(zero_copy_only=False) for c in cols},
        table.column("time_ns").to_numpy(),
        tacho,  # type: ignore[arg-type]
    )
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


def _write_streamed(
    run_dir: Path,
    run_id: str,
    chunks: Callable[[dict[str, Any]], Iterator[tuple[Any, float, int]]],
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
            sink, counts = _read_into(
                tmp, chunks, cmap, sources, run_meta, prov, progress, write_mcap, best_effort
            )
            cover = None
            if reference is not None:
                cover = _reference_overlap(tmp, sink, cmap, reference, reference_path, allow_no_overlap)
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
        _remove_created(created)
        if exc.filename is None:  # Arrow's and zstd's write errors name no file: say which run
            strerror = os.strerror(exc.errno) if exc.errno else (exc.strerror or str(exc))
            raise OSError(exc.errno, f"writing the run folder: {strerror}", str(run_dir)) from None
        raise
    except BaseException:
        _remove_created(created)
        raise


def _remove_created(created: list[Path]) -> None:
    """The campaign folders this ingest made, if they stayed empty."""
    for p in reversed(created):
        try:
            p.rmdir()
        except OSError:
            pass
