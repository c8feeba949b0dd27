"""Parquet in and out: canonical tables <-> Arrow, zstd, units in field
metadata, run metadata and provenance in schema metadata.  Every write goes
to a temporary name in the destination folder first."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from ingest.recording import Series, Table
from schemas.atomic import atomic_file
from schemas.errors import InputFileError
from schemas.tables import CANONICAL_FIELDS, field, schema_metadata


def table_to_arrow(
    table: Table, *, run: dict[str, Any], provenance: list[dict[str, Any]], channel_map: str | None
) -> pa.Table:
    fields = [
        CANONICAL_FIELDS["time_ns"].with_metadata({b"unit": b"ns", b"source": table.time_source.encode()})
    ]
    arrays: list[pa.Array] = [pa.array(table.time_ns, pa.int64())]
    for s in table.channels.values():
        values = s.values
        if values.dtype == object:
            arr = pa.array(values.tolist(), pa.string())
        else:
            arr = pa.array(values)
        fields.append(
            field(
                s.name,
                arr.type,
                s.unit,
                source_column=s.source_column,
                source_unit=s.source_unit,
                canonical=str(s.canonical).lower(),
            )
        )
        arrays.append(arr)
    schema = pa.schema(
        fields,
        metadata=schema_metadata(table=table.name, run=run, provenance=provenance, channel_map=channel_map),
    )
    return pa.Table.from_arrays(arrays, schema=schema)


def arrow_to_table(t: pa.Table, name: str, file: str = "") -> Table:
    time_ns = t.column("time_ns").to_numpy().astype(np.int64)
    channels: dict[str, Series] = {}
    for f in t.schema:
        if f.name == "time_ns":
            continue
        meta = {k.decode(): v.decode() for k, v in (f.metadata or {}).items()}
        col = t.column(f.name)
        if pa.types.is_string(f.type) or pa.types.is_large_string(f.type):
            values = np.asarray(col.to_pylist(), dtype=object)
        else:
            values = col.to_numpy()
        channels[f.name] = Series(
            f.name,
            values,
            meta.get("unit", ""),
            meta.get("source_column", f.name),
            meta.get("source_unit", ""),
            meta.get("canonical") == "true",
        )
    return Table(
        name,
        time_ns,
        channels,
        file=file,
        time_source=(t.schema.field("time_ns").metadata or {}).get(b"source", b"").decode(),
    )


def write_parquet(t: pa.Table, path: Path) -> None:
    """Write ``t`` to ``path`` via a temporary file in the same folder."""
    with atomic_file(path) as tmp:
        pq.write_table(t, tmp, compression="zstd", row_group_size=1 << 20)


def read_parquet(path: Path) -> pa.Table:
    try:
        return pq.read_table(path)
    except FileNotFoundError:
        raise InputFileError("not found", file=path) from None
    except (pa.ArrowInvalid, OSError) as exc:
        raise InputFileError(f"not a readable Parquet file: {exc}", file=path) from None
