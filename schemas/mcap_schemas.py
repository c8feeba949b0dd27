"""MCAP channel schemas of ``recording.mcap`` (version 1).

Layout (chosen by measurement, see docs/ingest.md): every canonical table of
a run is one MCAP topic ``/trackforce/<table>`` whose messages are *blocks*:
one protobuf message per ``block_s`` of recording holding packed arrays, a
``time_ns`` array and one array per channel, so that each source sample is
stored once, bit-exactly (packed doubles as IEEE 754, integers as packed
sfixed64, text as strings).  The message type is ``trackforce.mcap.<Table>Block``,
generated from the table's columns (channel names that are not protobuf
identifiers are sanitised; the channel's metadata ``trackforce.columns``
maps fields back to channel names and units).  GNSS is published a second
time, one message per fix, as Foxglove's own ``foxglove.LocationFix`` (from
``foxglove-schemas-protobuf``) on ``/gnss`` so that map panels work.
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass

from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

MCAP_SCHEMA_VERSION = "1"
PACKAGE = "trackforce.mcap"
TOPIC_PREFIX = "/trackforce/"
GNSS_TOPIC = "/gnss"
META_COLUMNS = "trackforce.columns"
META_TABLE = "trackforce.table"
TIME_FIELD = "time_ns"

Kind = str  # "f64" | "i64" | "str"
_PROTO_TYPE = {
    "f64": descriptor_pb2.FieldDescriptorProto.TYPE_DOUBLE,
    "i64": descriptor_pb2.FieldDescriptorProto.TYPE_SFIXED64,
    "str": descriptor_pb2.FieldDescriptorProto.TYPE_STRING,
}


@dataclass(frozen=True)
class BlockColumn:
    """One channel of a block message: protobuf ``field`` <-> channel ``name``."""

    field: str
    name: str
    kind: Kind
    unit: str
    source_column: str = ""
    source_unit: str = ""
    canonical: bool = False


def proto_identifier(name: str, taken: set[str]) -> str:
    """A protobuf field name for channel ``name``, unique within ``taken``."""
    ident = re.sub(r"[^0-9A-Za-z_]", "_", name)
    if not ident or not (ident[0].isalpha() or ident[0] == "_"):
        ident = "c_" + ident
    out, k = ident, 1
    while out in taken or out == TIME_FIELD:
        out = f"{ident}_{k}"
        k += 1
    taken.add(out)
    return out


def message_name(table: str) -> str:
    camel = "".join(p[:1].upper() + p[1:] for p in re.split(r"[^0-9A-Za-z]+", table) if p) or "Table"
    if camel[0].isdigit():
        camel = "T" + camel
    return f"{camel}Block"


def block_file_descriptor(table: str, columns: list[BlockColumn]) -> descriptor_pb2.FileDescriptorProto:
    """The ``.proto`` file of one table's block message, as a descriptor."""
    fd = descriptor_pb2.FileDescriptorProto(
        name=f"trackforce/mcap/{table}.proto", package=PACKAGE, syntax="proto3"
    )
    msg = fd.message_type.add(name=message_name(table))
    msg.field.add(
        name=TIME_FIELD,
        number=1,
        type=descriptor_pb2.FieldDescriptorProto.TYPE_SFIXED64,
        label=descriptor_pb2.FieldDescriptorProto.LABEL_REPEATED,
        json_name=TIME_FIELD,
    )
    for i, c in enumerate(columns):
        msg.field.add(
            name=c.field,
            number=i + 2,
            type=_PROTO_TYPE[c.kind],
            label=descriptor_pb2.FieldDescriptorProto.LABEL_REPEATED,
        )
    return fd


def block_message_class(fd: descriptor_pb2.FileDescriptorProto) -> type:
    pool = descriptor_pool.DescriptorPool()
    pool.Add(fd)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(f"{PACKAGE}.{fd.message_type[0].name}"))


def block_schema_data(fd: descriptor_pb2.FileDescriptorProto) -> bytes:
    """The MCAP schema record data: a serialised FileDescriptorSet."""
    return descriptor_pb2.FileDescriptorSet(file=[fd]).SerializeToString()


def columns_to_meta(columns: list[BlockColumn]) -> str:
    return json.dumps([c.__dict__ for c in columns], separators=(",", ":"))


def columns_from_meta(text: str) -> list[BlockColumn]:
    return [BlockColumn(**d) for d in json.loads(text)]


def location_fix_descriptor_set() -> tuple[type, bytes]:
    """Foxglove's ``foxglove.LocationFix`` class and its FileDescriptorSet bytes."""
    from foxglove_schemas_protobuf.LocationFix_pb2 import LocationFix

    return LocationFix, _descriptor_set(LocationFix.DESCRIPTOR.file)


def _descriptor_set(file_desc) -> bytes:
    seen: dict[str, descriptor_pb2.FileDescriptorProto] = {}

    def add(fdesc) -> None:
        if fdesc.name in seen:
            return
        for dep in fdesc.dependencies:
            add(dep)
        proto = descriptor_pb2.FileDescriptorProto()
        fdesc.CopyToProto(proto)
        seen[fdesc.name] = proto

    add(file_desc)
    return descriptor_pb2.FileDescriptorSet(file=list(seen.values())).SerializeToString()


_PROTO_TEXT_TYPE = {"f64": "double", "i64": "sfixed64", "str": "string"}


def block_proto_text(table: str, columns: list[BlockColumn]) -> str:
    """The ``.proto`` source of one table's block message (what
    :func:`block_file_descriptor` builds), for documentation and tools that
    want the text."""
    lines = [
        'syntax = "proto3";',
        "",
        f"package {PACKAGE};",
        "",
        f"// One block of table '{table}': the samples of about block_s seconds, as packed arrays.",
        f"message {message_name(table)} {{",
        f"  repeated sfixed64 {TIME_FIELD} = 1;  // [ns]",
    ]
    for i, c in enumerate(columns):
        note = f"  // {c.name} [{c.unit}]" if c.unit else f"  // {c.name}"
        lines.append(f"  repeated {_PROTO_TEXT_TYPE[c.kind]} {c.field} = {i + 2};{note}")
    lines.append("}")
    return "\n".join(lines) + "\n"


def canonical_block_columns() -> list[BlockColumn]:
    """The block columns of a main table holding only the canonical channels."""
    from schemas.tables import CANONICAL_FIELDS, unit_of

    cols = []
    for name in ("Q_fR", "Q_fL", "Q_rR", "Q_rL", "speed", "tacho", "odometer"):
        f = CANONICAL_FIELDS[name]
        kind = "i64" if str(f.type) == "int64" else "f64"
        cols.append(BlockColumn(name, name, kind, unit_of(f), canonical=True))
    return cols
