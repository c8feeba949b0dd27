"""Where an ingest's chunks go: the Parquet tables and ``recording.mcap`` of
one run folder under construction, with the per-table statistics that
``run.json`` reports and the whole-source checks no single chunk can make.

A :class:`RunSink` writes into a folder it is given (the caller makes it
atomic); it keeps every table's first-chunk schema and conforms later chunks
to it, widening losslessly or signalling :class:`RetypeNeeded` so that the
caller reads the source again with the wider type from the start.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from ingest.channel_map import ChannelMap
from ingest.mcap_writer import McapRunWriter
from ingest.parquet_io import table_to_arrow
from ingest.readers.base import RetypeNeeded
from ingest.recording import MAIN_TABLE, Recording, SourceInfo, Table, time_back
from ingest.reference import Reference
from schemas.errors import InputFileError, excerpt_list
from schemas.tables import SCHEMA_VERSION
from schemas.version import TRACKFORCE_VERSION

MCAP_NAME = "recording.mcap"


@dataclass
class TableStats:
    rows: int = 0
    start_ns: int = 0
    end_ns: int = 0
    time_source: str = ""
    channels: dict[str, dict[str, Any]] = field(default_factory=dict)
    nan_counts: dict[str, int] = field(default_factory=dict)
    file: str = ""


class RunSink:
    """Appends chunks of a Recording to the Parquet tables and the MCAP file in ``folder``."""

    def __init__(
        self,
        folder: Path,
        run_meta: dict[str, Any],
        prov: list[dict[str, Any]],
        write_mcap: bool = True,
    ) -> None:
        self.folder = folder
        self.run_meta = run_meta
        self.prov = prov
        self.writers: dict[str, pq.ParquetWriter] = {}
        self.schemas: dict[str, pa.Schema] = {}
        self.stats: dict[str, TableStats] = {}
        self.first_series: dict[str, dict[str, Any]] = {}
        self.mcap_file = (folder / MCAP_NAME).open("wb") if write_mcap else None
        self.mcap = McapRunWriter(self.mcap_file) if self.mcap_file is not None else None
        self.warnings: list[str] = []
        self.attributes: dict[str, Any] = {}
        self.source_file = ""
        self.resampled: dict[str, dict[str, Any]] = {}  # channels put on the force clock (ingest.force_clock)
        self.clocks: dict[str, dict[str, Any]] = {}  # other tables against the force clock (check_clocks)

    def add(self, rec: Recording) -> None:
        for w in rec.warnings:
            if w not in self.warnings:
                self.warnings.append(w)
        self.attributes = rec.source_attributes or self.attributes
        filled = {name: self._add_table(name, t) for name, t in rec.tables.items()}
        if self.mcap is not None:
            self.mcap.add(replace(rec, tables=filled))

    def _fill_missing(self, name: str, t: Table, st: TableStats) -> Table:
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
                f"{kind} timestamp at sample {st.rows}: {int(t.time_ns[0])} ns after {st.end_ns} ns"
                f"{time_back(st.end_ns, int(t.time_ns[0]))}",
                file=t.file,
                channel=t.time_source or None,
            )
        arrow = table_to_arrow(t, run=self.run_meta, provenance=self.prov, channel_map=None)
        if st is None:
            st = self.stats[name] = TableStats(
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

    def _conform(self, name: str, arrow: pa.Table, st: TableStats) -> pa.Table:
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
        counts = self.mcap.finish(self.run_meta, self.prov)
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


def check_complete(
    stats: dict[str, TableStats], cmap: ChannelMap, source_file: str, groups: set[str] | None = None
) -> None:
    """Whole-source checks that no single chunk can make; ``groups``: the
    groups / topics the reader found in the file (None: not known)."""
    for spec in cmap.channels.values():
        wanted = spec.group or spec.topic or cmap.group or cmap.topic
        if groups is not None and wanted is not None and wanted not in groups:
            kind = "topic" if spec.topic or (cmap.topic and not spec.group) else "group"
            raise InputFileError(
                f"{kind} '{wanted}' not found (found: {excerpt_list(sorted(groups)) or 'none'})",
                file=source_file,
                channel=spec.name,
            )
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


def run_summary(
    run_id: str,
    sink: RunSink,
    sources: list[SourceInfo],
    reference: Reference | None,
    reference_path: Path | None,
    counts: dict[str, int],
) -> dict[str, Any]:
    """The content of ``run.json``: what was read, from where, and what was written."""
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
        "sources": [s.to_dict() for s in sources],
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
        "resampled": sink.resampled,
        "clocks": sink.clocks,
        "mcap": {"file": MCAP_NAME, "messages": counts} if counts else None,
        "source_attributes": sink.attributes,
        "warnings": sink.warnings,
    }
