"""``recording.mcap``: every table of a run as MCAP, for Foxglove and other
standard MCAP tools; the layout and schemas are in :mod:`schemas.mcap_schemas`.

Block messages are encoded here directly from the numpy arrays (a packed
repeated field is a tag, a length and the little-endian bytes), which keeps
the cost per sample at memcpy speed; the standard protobuf runtime decodes
them (see the tests and :mod:`ingest.readers.mcap_reader`).  Messages of all
topics are written in log-time order into zstd chunks, and the writer is
always finished.
"""

from __future__ import annotations

import json
from typing import Any, BinaryIO

import numpy as np

from ingest.recording import Recording, Table
from schemas.errors import ParameterError
from schemas.mcap_schemas import (
    GNSS_TOPIC,
    MCAP_SCHEMA_VERSION,
    META_COLUMNS,
    META_TABLE,
    PACKAGE,
    TOPIC_PREFIX,
    BlockColumn,
    block_file_descriptor,
    block_schema_data,
    columns_to_meta,
    location_fix_descriptor_set,
    message_name,
    proto_identifier,
)
from schemas.version import TRACKFORCE_VERSION

DEFAULT_BLOCK_S = 0.1
MIN_BLOCK_SAMPLES = 64
_WIRE_LEN = 2


def _varint(n: int) -> bytes:
    if n < 0x80:
        return bytes((n,))
    if n < 0x4000:  # every block length below 16 KiB: the common case
        return bytes(((n & 0x7F) | 0x80, n >> 7))
    out = bytearray()
    while True:
        b = n & 0x7F
        n >>= 7
        if n:
            out.append(b | 0x80)
        else:
            out.append(b)
            return bytes(out)


_TAGS = [_varint((n << 3) | _WIRE_LEN) for n in range(1, 2048)]


def _packed(field_number: int, raw: bytes) -> bytes:
    if not raw:
        return b""
    tag = _TAGS[field_number - 1] if field_number < 2048 else _varint((field_number << 3) | _WIRE_LEN)
    return tag + _varint(len(raw)) + raw


def _strings(field_number: int, values: np.ndarray) -> bytes:
    tag = _varint((field_number << 3) | _WIRE_LEN)
    parts = []
    for v in values:
        b = ("" if v is None else str(v)).encode("utf-8")
        parts.append(tag + _varint(len(b)) + b)
    return b"".join(parts)


def block_columns(table: Table) -> list[BlockColumn]:
    taken: set[str] = set()
    cols = []
    for s in table.channels.values():
        kind = "f64" if s.values.dtype.kind == "f" else "i64" if s.values.dtype.kind in "iub" else "str"
        cols.append(
            BlockColumn(
                proto_identifier(s.name, taken),
                s.name,
                kind,
                s.unit,
                s.source_column,
                s.source_unit,
                s.canonical,
            )
        )
    return cols


class _BlockEncoder:
    """Encodes rows [a, b) of one table as its block message."""

    def __init__(self, table: Table, columns: list[BlockColumn]) -> None:
        self.time = np.ascontiguousarray(table.time_ns, dtype="<i8")
        self.arrays: list[tuple[int, str, np.ndarray]] = []
        for i, c in enumerate(columns):
            v = table.channels[c.name].values
            if c.kind == "f64":
                v = np.ascontiguousarray(v, dtype="<f8")
            elif c.kind == "i64":
                v = np.ascontiguousarray(v, dtype="<i8")
            self.arrays.append((i + 2, c.kind, v))

    def encode(self, a: int, b: int) -> bytes:
        parts = [_packed(1, self.time[a:b].tobytes())]
        for number, kind, v in self.arrays:
            if kind == "str":
                parts.append(_strings(number, v[a:b]))
            else:
                parts.append(_packed(number, v[a:b].tobytes()))
        return b"".join(parts)


class McapRunWriter:
    """Streams a run's tables into MCAP: :meth:`add` each chunk (a Recording
    whose tables continue the previous chunk's), then :meth:`finish`.

    ``block_s`` [s] is the span of one block message (0 = one message per
    sample).

    Examples
    --------
    >>> with open("recording.mcap", "wb") as f:  # doctest: +SKIP
    ...     w = McapRunWriter(f)
    ...     w.add(recording)
    ...     w.finish({"run_id": "r1"}, [], channel_map_text)
    """

    def __init__(self, out: BinaryIO, *, block_s: float = DEFAULT_BLOCK_S, chunk_size: int = 4 << 20) -> None:
        from mcap.writer import CompressionType, Writer

        if not block_s >= 0:
            raise ParameterError(f"block_s must be >= 0 s, found {block_s}")
        self.block_s = block_s
        self.block_ns = max(1, round(block_s * 1e9))
        self.w = Writer(out, chunk_size=chunk_size, compression=CompressionType.ZSTD)
        self.w.start(profile="", library=f"trackforce {TRACKFORCE_VERSION}")
        self.channels: dict[
            str, tuple[int, list[BlockColumn], int, int]
        ] = {}  # table -> (channel id, columns, t0, block ns)
        self.seq: dict[int, int] = {}
        self.counts: dict[str, int] = {}
        self.gnss: tuple[int, type, str] | None = None

    def _block_ns(self, table: Table) -> int:
        """``block_s``, stretched for slow tables so that a block holds at
        least MIN_BLOCK_SAMPLES samples (GNSS at 10 Hz: 10 s blocks, not 1-sample messages)."""
        if table.time_ns.size < 2:
            return self.block_ns
        dt = int(np.median(np.diff(table.time_ns)))
        need = dt * MIN_BLOCK_SAMPLES
        if need <= self.block_ns:
            return self.block_ns
        return -(-need // self.block_ns) * self.block_ns

    def _channel(self, name: str, table: Table) -> tuple[int, list[BlockColumn], int, int]:
        if name not in self.channels:
            cols = block_columns(table)
            fd = block_file_descriptor(name, cols)
            sid = self.w.register_schema(f"{PACKAGE}.{message_name(name)}", "protobuf", block_schema_data(fd))
            cid = self.w.register_channel(
                TOPIC_PREFIX + name,
                "protobuf",
                sid,
                metadata={
                    META_TABLE: name,
                    META_COLUMNS: columns_to_meta(cols),
                    "trackforce.time_source": table.time_source,
                    "trackforce.mcap_schema_version": MCAP_SCHEMA_VERSION,
                    "trackforce.block_s": repr(
                        self.block_s if self.block_s == 0 else self._block_ns(table) / 1e9
                    ),
                },
            )
            self.channels[name] = (cid, cols, int(table.time_ns[0]), self._block_ns(table))
            self.seq[cid] = 0
            self.counts[TOPIC_PREFIX + name] = 0
        return self.channels[name]

    def _gnss_channel(self, table: Table) -> tuple[int, type, str]:
        if self.gnss is None:
            fix_cls, fds = location_fix_descriptor_set()
            gsid = self.w.register_schema("foxglove.LocationFix", "protobuf", fds)
            gcid = self.w.register_channel(GNSS_TOPIC, "protobuf", gsid, metadata={META_TABLE: table.name})
            self.gnss = (gcid, fix_cls, table.name)
            self.seq[gcid] = 0
            self.counts[GNSS_TOPIC] = 0
        return self.gnss

    def add(self, recording: Recording, progress: Any = None) -> None:
        """Write every table of ``recording`` (one chunk), all topics merged in log-time order."""
        plans = []  # (log times, channel id, encoder, edges, topic)
        for name, table in recording.tables.items():
            cid, cols, t0, block_ns = self._channel(name, table)
            t = table.time_ns
            if self.block_s == 0:
                edges = np.arange(t.size + 1, dtype=np.int64)
            else:
                blocks = (t - t0) // block_ns
                edges = np.concatenate([[0], np.flatnonzero(np.diff(blocks)) + 1, [t.size]]).astype(np.int64)
            plans.append((t[edges[:-1]], cid, _BlockEncoder(table, cols), edges, TOPIC_PREFIX + name))
        gnss = _gnss_table(recording)
        fix = None
        if gnss is not None:
            gcid, fix_cls, _ = self._gnss_channel(gnss)
            fix = _FixEncoder(gnss, fix_cls)
        all_t = np.concatenate([p[0] for p in plans] + ([gnss.time_ns] if gnss is not None else []))
        which = np.concatenate(
            [np.full(p[0].size, i, dtype=np.int32) for i, p in enumerate(plans)]
            + ([np.full(len(gnss), -1, dtype=np.int32)] if gnss is not None else [])
        )
        index = np.concatenate(
            [np.arange(p[0].size) for p in plans] + ([np.arange(len(gnss))] if gnss is not None else [])
        )
        order = np.lexsort((which, all_t))
        w = self.w
        for j in order.tolist():
            k = int(which[j])
            i = int(index[j])
            tns = int(all_t[j])
            if k < 0:
                assert fix is not None
                w.add_message(
                    gcid,
                    log_time=tns,
                    data=fix.encode(i),
                    publish_time=tns,
                    sequence=self.seq[gcid],
                )
                self.seq[gcid] += 1
            else:
                _, cid, enc, edges, _ = plans[k]
                w.add_message(
                    cid,
                    log_time=tns,
                    data=enc.encode(int(edges[i]), int(edges[i + 1])),
                    publish_time=tns,
                    sequence=self.seq[cid],
                )
                self.seq[cid] += 1
        for p in plans:
            self.counts[p[4]] += int(p[0].size)
        if gnss is not None:
            self.counts[GNSS_TOPIC] += len(gnss)

    def finish(
        self, run_meta: dict[str, Any], provenance: list[dict[str, Any]], channel_map_text: str | None = None
    ) -> dict[str, int]:
        """Metadata records, summary, footer; returns the messages per topic."""
        self.w.add_metadata(
            "trackforce.run",
            {"run": json.dumps(run_meta, sort_keys=True), "provenance": json.dumps(provenance)},
        )
        if channel_map_text is not None:  # a run folder stores it once, beside (channels.toml)
            self.w.add_metadata("trackforce.channel_map", {"text": channel_map_text})
        self.w.finish()
        return dict(self.counts)


def _gnss_table(recording: Recording) -> Table | None:
    for t in recording.tables.values():
        if "lat" in t.channels and "lon" in t.channels:
            return t
    return None


class _FixEncoder:
    def __init__(self, table: Table, cls: type) -> None:
        self.cls = cls
        self.t = table.time_ns
        self.lat = table.channels["lat"].values.astype(np.float64)
        self.lon = table.channels["lon"].values.astype(np.float64)
        alt = table.channels.get("altitude") or table.channels.get("alt")
        self.alt = (
            alt.values.astype(np.float64) if alt is not None and alt.values.dtype.kind in "iuf" else None
        )

    def encode(self, i: int) -> bytes:
        t = int(self.t[i])
        m = self.cls(frame_id="gnss", latitude=float(self.lat[i]), longitude=float(self.lon[i]))
        m.timestamp.seconds = t // 1_000_000_000
        m.timestamp.nanos = t % 1_000_000_000
        if self.alt is not None:
            m.altitude = float(self.alt[i])
        return m.SerializeToString()
