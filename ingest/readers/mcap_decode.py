"""Decoding the messages of one MCAP topic into Arrow columns, for
:mod:`ingest.readers.mcap_reader` (which reads the file and its records):
``json`` messages parsed in bulk by Arrow's JSON reader (``null`` -> NaN),
``protobuf`` messages flattened field by field (``a.b``, ``a[i]``), and
trackforce's own block messages (``trackforce.mcap.*Block``) expanded back
to one row per sample.  A :class:`Topic` collects one topic's decoded
pieces until the reader takes them as a group.
"""

from __future__ import annotations

import io
import json
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.json as pajson

from schemas.errors import InputFileError
from schemas.mcap_schemas import META_COLUMNS, PACKAGE, TIME_FIELD, columns_from_meta

BATCH = 50_000  # JSON messages parsed per Arrow call (bounds the raw-bytes buffer)


def _arrow_type(spec: Any) -> pa.DataType | None:
    """Arrow type of a JSON-schema property, for scalar numbers only."""
    if not isinstance(spec, dict):
        return None
    t = spec.get("type")
    types = set(t) if isinstance(t, list) else {t}
    types.discard("null")
    if types == {"number"} or types == {"integer", "number"}:
        return pa.float64()
    if types == {"integer"}:
        return pa.int64()
    return None


def _explicit_schema(schema_data: bytes) -> pa.Schema | None:
    try:
        doc = json.loads(schema_data)
    except (ValueError, UnicodeDecodeError):
        return None
    props = doc.get("properties") if isinstance(doc, dict) else None
    if not isinstance(props, dict):
        return None
    fields = [pa.field(k, t) for k, v in props.items() if (t := _arrow_type(v)) is not None]
    return pa.schema(fields) if fields else None


class Topic:
    """Messages of one channel, accumulated in bounded batches."""

    def __init__(self, topic: str, encoding: str, schema: Any) -> None:
        self.topic = topic
        self.encoding = encoding
        self.schema = schema
        self.times: list[int] = []
        self.pending: list[bytes] = []
        self.tables: list[pa.Table] = []
        self.block_columns: dict[str, list[np.ndarray]] = {}
        self.block_meta: list | None = None
        self.decoder: Any = None
        self.explicit: pa.Schema | None = None
        self.rows: list[dict[str, Any]] = []
        self.count = 0
        self.first = 0  # the earliest and latest log time of its messages [ns]
        self.last = 0


def _repeated(fd: Any) -> bool:
    rep = getattr(fd, "is_repeated", None)  # protobuf >= 5; `label` is gone in 7
    return bool(rep) if rep is not None else fd.label == fd.LABEL_REPEATED


def flatten_proto(msg: Any, prefix: str, out: dict[str, Any]) -> None:
    """Every field of ``msg`` (proto3 defaults included, so that rows agree),
    nested messages as ``a.b``, repeated fields as ``a[i]``; a field with
    presence that is unset is None (a dropout)."""
    for fd in msg.DESCRIPTOR.fields:
        key = prefix + fd.name
        value = getattr(msg, fd.name)
        if fd.type == fd.TYPE_MESSAGE:
            if _repeated(fd):
                if fd.message_type.GetOptions().map_entry:
                    out[key] = json.dumps({str(k): str(v) for k, v in value.items()})
                else:
                    for j, sub in enumerate(value):
                        flatten_proto(sub, f"{key}[{j}].", out)
            else:
                flatten_proto(value, key + ".", out)
        elif _repeated(fd):
            for j, v in enumerate(value):
                out[f"{key}[{j}]"] = v
        elif getattr(fd, "has_presence", False) and not msg.HasField(fd.name):
            out[key] = None
        elif isinstance(value, bytes):
            out[key] = value.hex()
        else:
            out[key] = value


def rows_to_arrow(rows: list[dict[str, Any]]) -> pa.Table:
    keys = list(dict.fromkeys(k for r in rows for k in r))
    cols = {}
    for k in keys:
        vals = [r.get(k) for r in rows]
        try:
            cols[k] = pa.array(vals)
        except (pa.ArrowInvalid, pa.ArrowTypeError):
            cols[k] = pa.array([None if v is None else str(v) for v in vals], pa.string())
    return pa.table(cols)


def flatten_arrow(t: pa.Table) -> pa.Table:
    """Structs -> ``a.b`` columns; lists of one length -> ``a[i]``; other lists -> JSON text."""
    while any(pa.types.is_struct(f.type) for f in t.schema):
        t = t.flatten()
    cols: dict[str, pa.Array | pa.ChunkedArray] = {}
    for nm, col in zip(t.column_names, t.columns, strict=True):
        if pa.types.is_list(col.type) or pa.types.is_large_list(col.type):
            import pyarrow.compute as pc

            lengths = pc.list_value_length(col)
            lo, hi = pc.min(lengths).as_py(), pc.max(lengths).as_py()
            inner = col.type.value_type
            if (
                lo == hi
                and lo is not None
                and lengths.null_count == 0
                and hi <= 64
                and not pa.types.is_nested(inner)
            ):
                for j in range(hi):
                    cols[f"{nm}[{j}]"] = pc.list_element(col, j)
            else:
                cols[nm] = pa.array(
                    [None if v is None else json.dumps(v) for v in col.to_pylist()], pa.string()
                )
        else:
            cols[nm] = col
    return pa.table(cols)


def flush_json(tp: Topic, path: Path) -> None:
    if not tp.pending:
        return
    body = b"\n".join(m.replace(b"\n", b" ").replace(b"\r", b" ") for m in tp.pending)
    try:
        parse = (
            pajson.ParseOptions(explicit_schema=tp.explicit, unexpected_field_behavior="infer")
            if tp.explicit
            else None
        )
        table = pajson.read_json(
            io.BytesIO(body),
            parse_options=parse,
            read_options=pajson.ReadOptions(block_size=max(1 << 20, len(body) + 1)),
        )
    except (pa.ArrowInvalid, pa.ArrowNotImplementedError) as exc:
        first = tp.count - len(tp.pending)
        raise InputFileError(
            f"topic '{tp.topic}': messages {first}..{tp.count - 1} are not valid JSON objects: {str(exc).splitlines()[0]}",
            file=path,
        ) from None
    if table.num_rows != len(tp.pending):
        raise InputFileError(f"topic '{tp.topic}': a message is not one JSON object", file=path)
    tp.tables.append(table)
    tp.pending = []


def add_block(tp: Topic, data: bytes, path: Path) -> None:
    try:
        msg = tp.decoder(data)
    except Exception as exc:  # google.protobuf.message.DecodeError
        raise InputFileError(
            f"topic '{tp.topic}': block message {tp.count} does not decode: {exc}", file=path
        ) from None
    n = len(msg.time_ns)
    tp.block_columns.setdefault(TIME_FIELD, []).append(np.asarray(msg.time_ns, dtype=np.int64))
    assert tp.block_meta is not None
    for c in tp.block_meta:
        values = getattr(msg, c.field)
        if len(values) != n:
            raise InputFileError(
                f"topic '{tp.topic}': block at message {tp.count} has {len(values)} '{c.name}' values for {n} times",
                file=path,
            )
        dtype = {"f64": np.float64, "i64": np.int64, "str": object}[c.kind]
        tp.block_columns.setdefault(c.name, []).append(
            np.asarray(list(values) if c.kind == "str" else values, dtype=dtype)
        )


def decoder_for(tp: Topic, schema: Any, channel: Any, path: Path) -> None:
    if tp.encoding == "json":
        tp.explicit = (
            _explicit_schema(schema.data) if schema is not None and schema.encoding == "jsonschema" else None
        )
        return
    if tp.encoding == "protobuf":
        from mcap_protobuf.decoder import DecoderFactory

        try:
            tp.decoder = DecoderFactory().decoder_for("protobuf", schema)
        except Exception as exc:
            raise InputFileError(
                f"topic '{tp.topic}': protobuf schema not usable: {exc}", file=path
            ) from None
        if tp.decoder is None:
            raise InputFileError(f"topic '{tp.topic}': protobuf message without a protobuf schema", file=path)
        if schema.name.startswith(PACKAGE + ".") and META_COLUMNS in channel.metadata:
            tp.block_meta = columns_from_meta(channel.metadata[META_COLUMNS])
