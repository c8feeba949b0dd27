"""MCAP recordings (Foxglove, ROS 2 tools, trackforce itself).

Each topic becomes a :class:`RawGroup`: the message fields are its columns
(nested fields flattened as ``a.b``, fixed-length arrays as ``a[i]``), the
message log time is its clock.  Encodings: ``json`` (parsed in bulk by
Arrow's JSON reader; ``null`` is a dropout -> NaN) and ``protobuf``.  Block
messages written by trackforce (``trackforce.mcap.*Block``, see
:mod:`schemas.mcap_schemas`) are expanded back to one row per sample with
their own ``time_ns``.  The file is read in one pass with the stream reader,
so a truncated file yields every complete message before the damage; the
cut is a loss (:attr:`RawSource.losses`: refused without ``--best-effort``)
naming each topic's messages kept and their log-time span, and what the file
still says of what was lost (the cut chunk's time span; none lost when the
data section ended before the cut).  Damage inside the file is read past
(:mod:`ingest.readers.mcap_resync`); where the summary is whole, every chunk
it indexes is checked to have been read (a chunk whose opcode is overwritten
is read past by the stream reader unnoticed).  Topics in other encodings are listed
in the warnings and not decoded.  This module reads the file's records and
gathers each topic into a group; decoding the messages of a topic is
:mod:`ingest.readers.mcap_decode`.
"""

from __future__ import annotations

import io
import mmap
import struct
import zlib
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa

from ingest.channel_map import ChannelMap
from ingest.readers.base import RawGroup, RawSource, arrow_to_numpy
from ingest.readers.mcap_decode import (
    BATCH,
    Topic,
    add_block,
    decoder_for,
    flatten_arrow,
    flatten_proto,
    flush_json,
    rows_to_arrow,
)
from ingest.readers.mcap_resync import (
    ChunkRead,
    Damage,
    chunk_key,
    count_loss,
    damage_loss,
    next_chunk,
    read_summary,
    unread_chunks,
)
from schemas.errors import InputFileError
from schemas.mcap_schemas import TIME_FIELD

name = "mcap"
retypes = (
    True  # iter_read takes type_hints: an inferred column type a later chunk contradicts is read again wider
)
MAGIC = b"\x89MCAP0\r\n"


def detect(head: bytes, path: Path) -> bool:
    return head[:8] == MAGIC


_INT64_MAX = 2**63 - 1


def _take_groups(
    topics: dict[int, Topic], path: Path, warnings: list[str], floats: frozenset[str] = frozenset()
) -> dict[str, RawGroup]:
    """The messages accumulated so far, as raw groups; the accumulators are
    emptied.  Columns in ``floats`` are float64 in every chunk (integer fields
    that have dropouts somewhere in the file)."""
    groups: dict[str, RawGroup] = {}
    for tp in topics.values():
        if not tp.times:
            continue
        clock = np.asarray(tp.times, dtype=np.uint64)  # MCAP log times are unsigned 64-bit ns
        if clock.size and int(clock.max()) > _INT64_MAX:
            i = int(np.argmax(clock > _INT64_MAX))
            raise InputFileError(
                f"topic '{tp.topic}': message log time {int(clock[i])} ns is after 2262-04-11, "
                "beyond int64 nanoseconds",
                file=path,
                channel=tp.topic,
            )
        clock = clock.astype(np.int64)
        if tp.block_meta is not None:
            cols = {k: np.concatenate(v) for k, v in tp.block_columns.items()}
            time_ns = cols.pop(TIME_FIELD)
            units = {c.name: c.unit for c in tp.block_meta}
            groups[tp.topic] = RawGroup(tp.topic, cols, clock_ns=time_ns, units=units, clock_unit="ns")
            continue
        if tp.encoding == "json":
            flush_json(tp, path)
            try:
                table = pa.concat_tables(tp.tables, promote_options="permissive")
            except (pa.ArrowInvalid, pa.ArrowTypeError) as exc:
                raise InputFileError(
                    f"topic '{tp.topic}': field types change between messages: {exc}", file=path
                ) from None
        else:
            table = rows_to_arrow(tp.rows)
        table = flatten_arrow(table)
        cols = {nm: arrow_to_numpy(table.column(nm)) for nm in table.column_names}
        for nm in floats & cols.keys():
            if cols[nm].dtype.kind in "iu":
                cols[nm] = cols[nm].astype(np.float64)
        if not np.all(clock[1:] >= clock[:-1]):  # MCAP allows any order; rows follow their log time
            order = np.argsort(clock, kind="stable")
            clock = clock[order]
            cols = {k: v[order] for k, v in cols.items()}
            warnings.append(f"topic '{tp.topic}': messages were not in log-time order; sorted by log time")
        groups[tp.topic] = RawGroup(tp.topic, cols, clock_ns=clock, clock_unit="ns")
    for tp in topics.values():
        tp.times, tp.pending, tp.tables, tp.block_columns, tp.rows = [], [], [], {}, []
    return groups


class _Msg:
    """A message record from inside a chunk: just what the reader uses."""

    __slots__ = ("channel_id", "log_time", "data")

    def __init__(self, channel_id: int, log_time: int, data: bytes) -> None:
        self.channel_id = channel_id
        self.log_time = log_time
        self.data = data


_MSG_HEAD = struct.Struct("<HIQQ")  # channel id, sequence, log time, publish time
_LEN = struct.Struct("<Q")


def _records(
    stream: Iterator[Any], f: Any, read: list[ChunkRead], chunk_ends: frozenset[int]
) -> Iterator[Any]:
    """The stream's records with chunks broken up here: the mcap library's
    pure-Python record parser costs ~20 us per message, this loop ~1 us.  Each
    chunk read whole goes in ``read`` (the bytes of ``f`` it was read from, which
    hold it and any record of an unknown type skipped before it, and its sizes and
    span); a record of another type that ends where a chunk the summary indexes
    ends (``chunk_ends``) is that chunk with its opcode overwritten, misread: left
    out (a garbage message, channel or metadata), the chunk counted as lost."""
    from mcap.data_stream import ReadDataStream
    from mcap.exceptions import McapError
    from mcap.records import Channel, Chunk, Schema

    while True:
        pos = f.tell()
        try:
            rec = next(stream)
        except StopIteration:
            return
        if not isinstance(rec, Chunk):
            if not chunk_ends or f.tell() not in chunk_ends:
                yield rec
            continue
        if rec.compression == "zstd":
            import zstandard

            data = zstandard.decompress(rec.data, rec.uncompressed_size)
        elif rec.compression == "lz4":
            import lz4.frame

            data = lz4.frame.decompress(rec.data)
        elif rec.compression == "":
            data = rec.data
        else:
            raise McapError(f"unsupported chunk compression {rec.compression!r}")
        if rec.uncompressed_crc != 0 and zlib.crc32(data) != rec.uncompressed_crc:
            raise McapError("chunk CRC mismatch")
        n = len(data)
        i = 0
        inner: list[Any] = []
        while i < n:
            if n - i < 9:
                raise McapError(f"record cut at chunk byte {i}")
            op = data[i]
            (length,) = _LEN.unpack_from(data, i + 1)
            j = i + 9
            end = j + length
            if end > n:
                raise McapError(f"record at chunk byte {i} runs past the chunk")
            if op == 0x05:
                if length < 22:
                    raise McapError(f"message record at chunk byte {i} is too short")
                cid, _seq, log_time, _pub = _MSG_HEAD.unpack_from(data, j)
                inner.append(_Msg(cid, log_time, data[j + 22 : end]))
            elif op == 0x03:
                inner.append(Schema.read(ReadDataStream(io.BytesIO(data[j:end]))))
            elif op == 0x04:
                inner.append(Channel.read(ReadDataStream(io.BytesIO(data[j:end]))))
            i = end
        read.append(ChunkRead(pos, f.tell(), chunk_key(rec, len(rec.data))))
        yield from inner  # a chunk is read whole or not at all: its damage keeps none of its records


def _kept(topics: dict[int, Topic], t0: int | None = None) -> str:
    """Each topic's messages read: how many, their log-time span from the file's
    first message (``t0``, if not the first read)."""
    if t0 is None:
        t0 = min(t.first for t in topics.values() if t.count)
    return ", ".join(
        f"'{t.topic}' {t.count} messages ({(t.first - t0) / 1e9:.3f}-{(t.last - t0) / 1e9:.3f} s)"
        for t in topics.values()
        if t.count
    )


def _cut_loss(
    path: Path, size: int, good_end: int, why: str, data_ended: bool, topics: dict[int, Topic]
) -> str:
    """One line on a cut (or damaged) file: each topic's messages kept (log-time
    span, seconds from the file's first message), and what was lost, as far as the
    file says: nothing when its data section had ended (the cut is in the summary
    or footer), else the time span the cut chunk's header states (its messages,
    and all after it, are lost; how many, the lost summary would have said).  A
    record that is whole but unreadable (a bit flip, a bad CRC) is damage, not a cut."""
    t0 = min(t.first for t in topics.values() if t.count)
    kept = _kept(topics)
    with path.open("rb") as f:
        f.seek(good_end)
        head = f.read(9 + 16)
    length = _LEN.unpack_from(head, 1)[0] if len(head) >= 9 else None
    whole = length is not None and good_end + 9 + length <= size
    where = (
        f"file damaged in the record at byte {good_end} ({why}): kept the complete messages before it: {kept}"
        if whole
        else f"file truncated at byte {size} ({why}): kept the complete messages before the cut: {kept}"
    )
    if data_ended:
        return where + "; no message lost (the damage is after the data, in the summary or footer)"
    if len(head) == 25 and head[0] == 0x06:  # a chunk record: length, message start / end time
        a, b = struct.unpack_from("<QQ", head, 9)
        what = "the chunk" if whole else f"the chunk cut at byte {size - good_end - 9} of its {length}"
        return where + (
            f"; lost: {what} (messages logged {(a - t0) / 1e9:.3f}-{(b - t0) / 1e9:.3f} s) and whatever followed it"
        )
    kind = "a chunk cut in its header" if head[:1] == b"\x06" else "a cut record"
    if whole:
        kind = f"a record of opcode 0x{head[0]:02x}"
    return (
        where
        + f"; lost: the {size - good_end} bytes from byte {good_end} ({kind}) and whatever followed them"
    )


def iter_read(
    path: Path,
    cmap: ChannelMap,
    chunk_rows: int | None = None,
    type_hints: dict[str, Any] | None = None,
) -> Iterator[tuple[RawSource, float]]:
    """Yield (chunk, fraction done); a chunk holds about ``chunk_rows``
    messages' rows (all of them if None)."""
    from mcap.records import Channel, DataEnd, Header, Message, Metadata, Schema
    from mcap.stream_reader import StreamReader

    size = path.stat().st_size
    if size == 0:
        raise InputFileError("file is empty", file=path)
    schemas: dict[int, Any] = {}
    topics: dict[int, Topic] = {}
    undecoded: dict[str, str] = {}
    warnings: list[str] = []
    attrs: dict[str, Any] = {"mcap_metadata": {}}
    truncated = None
    good_end = 0  # the end of the last whole record read
    data_ended = False
    losses: list[str] = []
    floats = frozenset(type_hints or {})
    held = 0
    yielded = False
    damages: list[Damage] = []  # spans read past (resynchronised at the next whole chunk)
    read: list[ChunkRead] = []  # each chunk read whole
    orphans: dict[int, int] = {}  # channel id -> messages whose channel no record declares (no damage before)

    def add_channel(rec: Any) -> None:
        if rec.id in topics:
            return  # the summary section repeats every channel
        sch = schemas.get(rec.schema_id)
        tname = rec.topic
        if any(t.topic == tname for t in topics.values()):
            tname = f"{rec.topic}#{rec.id}"
        if rec.message_encoding not in ("json", "protobuf"):
            # kept, not decoded: one row per message, its payload as hex text
            undecoded[tname] = rec.message_encoding
            topics[rec.id] = Topic(tname, "raw", sch)
            return
        tp = Topic(tname, rec.message_encoding, sch)
        decoder_for(tp, sch, rec, path)
        topics[rec.id] = tp

    with path.open("rb") as f, mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ) as buf:
        # the summary (where whole): its channels from the start (a damaged chunk may
        # hold their records), its chunk indexes to check every chunk was read
        summary = read_summary(path, buf)
        if summary is not None:
            schemas.update(summary.schemas)
            for ch in summary.channels.values():
                add_channel(ch)
        chunk_ends = (
            frozenset(c.chunk_start_offset + c.chunk_length for c in summary.chunks)
            if summary
            else frozenset()
        )
        records = _records(StreamReader(f, validate_crcs=True, emit_chunks=True).records, f, read, chunk_ends)
        while True:
            # only the container is allowed to fail here (a cut or damaged
            # file); decoding errors of complete messages are bad input below
            try:
                rec = next(records)
            except StopIteration:
                break
            except Exception as exc:  # McapError, EOFError, struct, zlib, zstd, lz4 errors (no common base)
                why = f"{type(exc).__name__}: {exc}" if str(exc) else type(exc).__name__
                data_end = summary.start if summary is not None else size
                resume = None if data_ended else next_chunk(buf, good_end + 1, data_end)
                if resume is None and summary is None:  # a cut, or nothing whole after the damage
                    truncated = why
                    break
                # with a whole summary the file is not cut: damage with no whole chunk after it runs to its data's end
                span_end = max(data_end, good_end) if resume is None else resume
                if damages and damages[-1].resume == good_end:  # nothing read since: the same span
                    damages[-1].resume = span_end
                else:
                    before = {cid: (t.count, t.first, t.last) for cid, t in topics.items() if t.count}
                    damages.append(Damage(good_end, span_end, why, before))
                if resume is None:
                    damages[-1].tail = True
                    break
                f.seek(resume)
                good_end = resume
                records = _records(
                    StreamReader(f, skip_magic=True, validate_crcs=True, emit_chunks=True).records,
                    f,
                    read,
                    chunk_ends,
                )
                continue
            good_end = f.tell()
            if isinstance(rec, _Msg | Message):
                tp = topics.get(rec.channel_id)
                if damages and rec.channel_id not in damages[-1].after:
                    damages[-1].after[rec.channel_id] = rec.log_time
                if tp is None:
                    lost = damages[-1].unread if damages else orphans
                    lost[rec.channel_id] = lost.get(rec.channel_id, 0) + 1
                    continue
                tp.times.append(rec.log_time)
                tp.first = rec.log_time if not tp.count else min(tp.first, rec.log_time)
                tp.last = max(tp.last, rec.log_time)
                if tp.block_meta is not None:
                    add_block(tp, rec.data, path)
                elif tp.encoding == "json":
                    tp.pending.append(rec.data)
                    if len(tp.pending) >= BATCH:
                        flush_json(tp, path)
                elif tp.encoding == "raw":
                    tp.rows.append({"data": rec.data.hex()})
                else:
                    row: dict[str, Any] = {}
                    try:
                        flatten_proto(tp.decoder(rec.data), "", row)
                    except Exception as exc:  # google.protobuf.message.DecodeError and friends
                        raise InputFileError(
                            f"topic '{tp.topic}': message {tp.count} is not a valid protobuf message: {exc}",
                            file=path,
                        ) from None
                    tp.rows.append(row)
                tp.count += 1
                if tp.block_meta is not None:
                    held += len(tp.block_columns[TIME_FIELD][-1])
                else:
                    held += 1
                if chunk_rows is not None and held >= chunk_rows:
                    chunk = _take_groups(topics, path, warnings, floats)
                    held = 0
                    yielded = True
                    yield (
                        RawSource(
                            path=path,
                            format=name,
                            groups=chunk,
                            warnings=warnings,
                            attributes=attrs,
                            losses=losses,
                        ),
                        min(1.0, f.tell() / size),
                    )
            elif isinstance(rec, Schema):
                schemas[rec.id] = rec
            elif isinstance(rec, Channel):
                add_channel(rec)
            elif isinstance(rec, Header):
                attrs["mcap_profile"] = rec.profile
                attrs["mcap_library"] = rec.library
            elif isinstance(rec, Metadata):
                attrs["mcap_metadata"][rec.name] = dict(rec.metadata)
            elif isinstance(rec, DataEnd):
                data_ended = True
        if summary is not None:  # chunks read past unnoticed (before a cut, where there is one)
            unread_chunks(summary, read, damages, buf, good_end if truncated is not None else size)
        names = {cid: t.topic for cid, t in topics.items()}
        firsts = [t.first for t in topics.values() if t.count]
        if summary is not None and summary.first is not None:
            firsts.append(summary.first)
        t0 = min(firsts, default=0)  # the file's first message (the summary's, where it says)
        if orphans:
            losses.append(
                "file damaged: "
                + ", ".join(f"{n} messages of channel {cid}" for cid, n in sorted(orphans.items()))
                + " not read: no channel record in the file declares it (lost with a damaged record?)"
            )
        if damages:
            losses.extend(damage_loss(d, names, summary, buf, size, t0) for d in damages)
        elif summary is not None and truncated is None and not losses:
            short = count_loss(summary, {cid: t.count for cid, t in topics.items()}, names)
            losses.extend([short] if short else [])
    if truncated is not None:
        if not any(t.count for t in topics.values()):
            raise InputFileError(
                f"not a readable MCAP file: truncated or damaged before the first complete message ({truncated})",
                file=path,
            )
        losses.append(_cut_loss(path, size, good_end, truncated, data_ended, topics))
    elif losses and any(t.count for t in topics.values()):
        losses[-1] += "; kept in all: " + _kept(topics, t0)
    for topic, enc in undecoded.items():
        warnings.append(
            f"topic '{topic}' has message encoding '{enc}': kept undecoded, one row per message, payload as hex in column 'data' (decoded: json, protobuf)"
        )

    groups = _take_groups(topics, path, warnings, floats)
    if not groups and not yielded:
        why = f"{losses[0]}; no message left to read" if losses else "MCAP file holds no decodable messages"
        raise InputFileError(why, file=path)
    if groups:
        yield (
            RawSource(
                path=path, format=name, groups=groups, warnings=warnings, attributes=attrs, losses=losses
            ),
            1.0,
        )


def read(path: Path, cmap: ChannelMap) -> RawSource:
    """The whole file as one RawSource."""
    return next(iter_read(path, cmap, None))[0]
