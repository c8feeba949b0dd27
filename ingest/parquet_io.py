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


def write_parquet(t: pa.Table, path: Path) -> None:
    """Write ``t`` to ``path`` via a temporary file in the same folder."""
    with atomic_file(path) as tmp:
        pq.write_table(t, tmp, compression="zstd", row_group_size=1 << 20)


def read_columns(path: Path, columns: list[str] | None = None) -> tuple[pa.Schema, dict[str, np.ndarray]]:
    """The file's schema and ``columns`` (all if None; absent ones skipped) as
    numpy arrays, read one column at a time: the peak is the arrays plus one
    column's Arrow buffers, not the whole table twice (Arrow's, then numpy's
    concatenation of its row groups)."""
    try:
        pf = pq.ParquetFile(path)
    except FileNotFoundError:
        raise InputFileError("not found", file=path) from None
    except (pa.ArrowInvalid, OSError) as exc:
        raise InputFileError(f"not a readable Parquet file: {exc}", file=path) from None
    schema = pf.schema_arrow
    names = schema.names if columns is None else [c for c in columns if c in schema.names]
    out: dict[str, np.ndarray] = {}
    try:
        for name in names:
            col = pf.read(columns=[name]).column(0)
            f = schema.field(name)
            if pa.types.is_string(f.type) or pa.types.is_large_string(f.type):
                out[name] = np.asarray(col.to_pylist(), dtype=object)
            else:  # numpy's own memory (freed at once when dropped), not a view of Arrow's pool
                out[name] = (
                    np.concatenate([c.to_numpy(zero_copy_only=False) for c in col.chunks])
                    if col.num_chunks
                    else col.to_numpy()
                )
            del col
    except (pa.ArrowInvalid, OSError) as exc:
        raise InputFileError(f"not a readable Parquet file: {exc}", file=path) from None
    finally:
        pf.close()
    pa.default_memory_pool().release_unused()
    return schema, out


def read_stacked(path: Path, columns: list[str]) -> np.ndarray:
    """``columns`` of the file as one float64 array (len(columns), n), read one
    row group at a time straight into it (memory: beside the result, one row
    group's Arrow buffers, not a whole column's)."""
    try:
        pf = pq.ParquetFile(path)
    except FileNotFoundError:
        raise InputFileError("not found", file=path) from None
    except (pa.ArrowInvalid, OSError) as exc:
        raise InputFileError(f"not a readable Parquet file: {exc}", file=path) from None
    try:
        missing = [c for c in columns if c not in pf.schema_arrow.names]
        if missing:
            raise InputFileError(f"channel(s) {missing} not in the recording", file=path)
        out = np.empty((len(columns), pf.metadata.num_rows), dtype=np.float64)
        j = 0
        for g in range(pf.num_row_groups):
            group = pf.read_row_group(g, columns=columns, use_threads=False)
            for i in range(len(columns)):
                for chunk in group.column(i).chunks:
                    v = chunk.to_numpy(zero_copy_only=False)
                    out[i, j : j + v.size] = v
            j += group.num_rows
            del group
    except (pa.ArrowInvalid, OSError) as exc:
        raise InputFileError(f"not a readable Parquet file: {exc}", file=path) from None
    finally:
        pf.close()
    pa.default_memory_pool().release_unused()
    return out


def columns_to_table(schema: pa.Schema, cols: dict[str, np.ndarray], name: str, file: str = "") -> Table:
    """:func:`read_columns`' result as a :class:`Table` (units etc. from the field metadata)."""
    channels: dict[str, Series] = {}
    for cname, values in cols.items():
        if cname == "time_ns":
            continue
        meta = {k.decode(): v.decode() for k, v in (schema.field(cname).metadata or {}).items()}
        channels[cname] = Series(
            cname,
            values,
            meta.get("unit", ""),
            meta.get("source_column", cname),
            meta.get("source_unit", ""),
            meta.get("canonical") == "true",
        )
    return Table(
        name,
        cols["time_ns"].astype(np.int64, copy=False),
        channels,
        file=file,
        time_source=(schema.field("time_ns").metadata or {}).get(b"source", b"").decode(),
    )


def read_parquet(path: Path) -> pa.Table:
    try:
        return pq.read_table(path)
    except FileNotFoundError:
        raise InputFileError("not found", file=path) from None
    except (pa.ArrowInvalid, OSError) as exc:
        raise InputFileError(f"not a readable Parquet file: {exc}", file=path) from None
