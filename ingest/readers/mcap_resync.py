"""Reading an MCAP file on past damage, for :mod:`ingest.readers.mcap_reader`.

A record the stream reader cannot read (a bad CRC, a flipped length, bytes
overwritten) need not end the file: the chunks after it are still whole.
:func:`next_chunk` finds the next one by its opcode and a header whose lengths
agree with each other and with the file (the reader then checks its CRC: a
candidate that fails is skipped in turn).  What the damage took is said per
topic from the file's summary where it is whole (:func:`read_summary`: the
chunk indexes say which chunks lay in the damaged bytes, the message index
records after each chunk how many messages of each channel it held and their
log times); else from the messages on either side of the damage (the span
between each topic's last message before it and its first after it).

Damage the stream reader does not notice is found against the summary too:
:func:`unread_chunks` turns every indexed chunk the reader did not read (its
opcode overwritten, it is read past as a record of another or unknown type)
into a damaged span, and :func:`count_loss` compares each channel's messages
read with the summary's statistics where nothing else was found lost.
"""

from __future__ import annotations

import struct
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

CHUNK_OP = 0x06
MESSAGE_INDEX_OP = 0x07
_COMPRESSIONS = (b"", b"zstd", b"lz4")
_CHUNK_FIXED = 8 + 8 + 8 + 4 + 4  # start / end time, uncompressed size, crc, compression length
_U64 = struct.Struct("<Q")
_OPCODES = {
    0x01: "header",
    0x02: "footer",
    0x03: "schema",
    0x04: "channel",
    0x05: "message",
    0x06: "chunk",
    0x07: "message index",
    0x08: "chunk index",
    0x09: "attachment",
    0x0A: "attachment index",
    0x0B: "statistics",
    0x0C: "metadata",
    0x0D: "metadata index",
    0x0E: "summary offset",
    0x0F: "data end",
}


def chunk_header_ok(buf: Any, i: int, size: int) -> bool:
    """Whether the bytes at ``i`` of ``buf`` (``size`` long) begin a chunk record
    whose header holds together: opcode 0x06, the record within the file, a
    known compression, start <= end time, and a records length that fills the
    record exactly (the uncompressed size too, when not compressed)."""
    if i + 9 + _CHUNK_FIXED + 8 > size or buf[i] != CHUNK_OP:
        return False
    (length,) = _U64.unpack_from(buf, i + 1)
    if length < _CHUNK_FIXED + 8 or i + 9 + length > size:
        return False
    t_start, t_end, usize, _crc, clen = struct.unpack_from("<QQQII", buf, i + 9)
    if t_start > t_end or clen > 4 or i + 9 + _CHUNK_FIXED + clen + 8 > size:
        return False
    comp = bytes(buf[i + 9 + _CHUNK_FIXED : i + 9 + _CHUNK_FIXED + clen])
    if comp not in _COMPRESSIONS:
        return False
    (rlen,) = _U64.unpack_from(buf, i + 9 + _CHUNK_FIXED + clen)
    return _CHUNK_FIXED + clen + 8 + rlen == length and (comp != b"" or usize == rlen)


def next_chunk(buf: Any, start: int, size: int) -> int | None:
    """The byte of the first chunk record at or after ``start`` whose header
    holds together (:func:`chunk_header_ok`), None if there is none."""
    i = start
    while True:
        i = buf.find(bytes([CHUNK_OP]), i)
        if i < 0:
            return None
        if chunk_header_ok(buf, i, size):
            return i
        i += 1


@dataclass
class Summary:
    """What a whole summary section says: the chunk indexes (in file order), the
    channels and schemas by id, each channel's message count and the first
    message's log time (the statistics record's; empty and None where it has none),
    and where the summary starts (the data section ends before it)."""

    chunks: list[Any]
    channels: dict[int, Any]
    schemas: dict[int, Any]
    start: int
    counts: dict[int, int] = field(default_factory=dict)
    first: int | None = None


_FOOTER = struct.Struct("<BQQQI")  # opcode, length, summary start, summary offset start, summary CRC


def read_summary(path: Path, buf: Any) -> Summary | None:
    """The file's summary section (``buf``: the file's bytes), None where it has
    none, it does not read, or its CRC (the footer's, where not 0) does not match."""
    from mcap.reader import SeekingReader

    size = len(buf)
    if size < 8 + _FOOTER.size:
        return None
    op, _len, start, _offsets, crc = _FOOTER.unpack_from(buf, size - 8 - _FOOTER.size)
    if op != 0x02 or not 0 < start <= size - 8 - _FOOTER.size:
        return None
    if crc and zlib.crc32(buf[start : size - 8 - 4]) != crc:
        return None  # a damaged summary: its indexes would misplace chunks
    try:
        with path.open("rb") as f:
            s = SeekingReader(f).get_summary()
    except Exception:  # a cut or damaged summary or footer: McapError, EOFError, struct.error, ...
        return None
    if s is None:
        return None
    chunks = sorted(s.chunk_indexes, key=lambda c: c.chunk_start_offset)
    st = s.statistics
    counts = dict(st.channel_message_counts) if st is not None else {}
    first = st.message_start_time if st is not None and st.message_count else None
    return Summary(chunks, dict(s.channels), dict(s.schemas), start, counts, first)


def chunk_contents(buf: Any, index: Any, size: int) -> dict[int, tuple[int, int, int]] | None:
    """Per channel id, (messages, first, last log time [ns]) of the chunk ``index``
    (a chunk index record) holds, from the message index records after it; None
    if one of them does not read (they carry no CRC: their lengths are checked)."""
    out: dict[int, tuple[int, int, int]] = {}
    for cid, off in index.message_index_offsets.items():
        if off + 15 > size or buf[off] != MESSAGE_INDEX_OP:
            return None
        (length,) = _U64.unpack_from(buf, off + 1)
        ch, alen = struct.unpack_from("<HI", buf, off + 9)
        if ch != cid or alen % 16 or length != 6 + alen or off + 9 + length > size:
            return None
        times = np.frombuffer(buf, dtype="<u8", count=alen // 8, offset=off + 15)[0::2]
        if times.size:
            out[cid] = (int(times.size), int(times.min()), int(times.max()))
    return out


@dataclass
class Damage:
    """An unreadable span of the file: from ``start`` (the first byte of the record
    that failed) to ``resume`` (the next whole chunk, read on from there)."""

    start: int
    resume: int
    why: str
    before: dict[int, tuple[int, int, int]]  # channel id -> (messages, first, last log time) before it
    after: dict[int, int] = field(default_factory=dict)  # channel id -> first log time after it
    unread: dict[int, int] = field(default_factory=dict)  # channel id -> messages after it, channel unknown
    opcode: int | None = None  # an indexed chunk read past unnoticed: the opcode its record has
    tail: bool = False  # no whole chunk after it: it runs to the end of the data section


def chunk_key(rec: Any, compressed_size: int) -> tuple[int, int, int, int, str]:
    """What a chunk record and its chunk index both say of it: its messages' log-time
    span, its uncompressed and compressed sizes, its compression."""
    return (
        rec.message_start_time,
        rec.message_end_time,
        rec.uncompressed_size,
        compressed_size,
        rec.compression,
    )


@dataclass
class ChunkRead:
    """A chunk record the reader read whole: from the bytes ``start``-``end`` of the
    file (the chunk and the records of unknown types skipped before it)."""

    start: int
    end: int
    key: tuple[int, int, int, int, str]


def unread_chunks(
    summary: Summary, read: list[ChunkRead], damages: list[Damage], buf: Any, limit: int
) -> None:
    """Every chunk the summary indexes (ending by byte ``limit``) that the reader did
    not read (no chunk read from bytes that hold the index's offset has the sizes and
    log-time span the index gives) and no damaged span holds, as a damaged span in
    ``damages`` (kept in file order):
    a span that begins inside the chunk or where it ends is widened to it; any other
    is a span of its own with the opcode the chunk's record has (overwritten, it is
    read past as a record of an unknown type, or misread as another record)."""
    spans: dict[tuple[int, int, int, int, str], list[ChunkRead]] = {}
    for r in read:
        spans.setdefault(r.key, []).append(r)
    for c in summary.chunks:
        a, b = c.chunk_start_offset, c.chunk_start_offset + c.chunk_length
        if any(r.start <= a < r.end for r in spans.get(chunk_key(c, c.compressed_size), [])):
            continue
        if b > limit or any(d.start <= a < d.resume for d in damages):
            continue
        near = [d for d in damages if a < d.start <= b]
        if near:
            near[0].start = a
            continue
        damages.append(Damage(a, b, "", {}, opcode=buf[a] if a < len(buf) else None))
    damages.sort(key=lambda d: d.start)


def count_loss(summary: Summary, read: dict[int, int], names: dict[int, str]) -> str | None:
    """One line on the channels of which fewer messages were read (``read``: channel
    id -> messages) than the summary's statistics count, None if none (or the
    statistics count none)."""
    short = [(cid, n, read.get(cid, 0)) for cid, n in sorted(summary.counts.items()) if read.get(cid, 0) < n]
    if not short:
        return None
    what = ", ".join(
        f"'{names.get(cid, f'channel {cid}')}' {n - got} of its {n} messages (read {got})"
        for cid, n, got in short
    )
    return (
        f"file damaged: fewer messages read than the summary's statistics count, "
        f"the records that held them read past unnoticed (where, the file does not say): lost {what}"
    )


def _s(t_ns: int, t0: int) -> str:
    return f"{(t_ns - t0) / 1e9:.3f}"


def damage_loss(
    d: Damage,
    names: dict[int, str],
    summary: Summary | None,
    buf: Any,
    size: int,
    t0: int,
) -> str:
    """One line on a damaged span the reader read past: where, why, and what was
    lost per topic (``names``: channel id -> topic), from the summary's chunk
    indexes where it has them, else from the messages either side of the span
    (and the messages after it whose channel record was lost with it)."""
    head = (
        f"file damaged at bytes {d.start}-{d.resume} ({d.why}): read on from the next whole chunk "
        f"at byte {d.resume}, the messages on both sides kept"
    )
    if d.tail:
        head = f"file damaged at bytes {d.start}-{d.resume} ({d.why}): no whole chunk after it, the messages before it kept"
    if d.opcode is not None:
        kind = "a record of an unknown type" if d.opcode not in _OPCODES else f"a {_OPCODES[d.opcode]} record"
        head = (
            f"file damaged at byte {d.start}: the chunk the summary's chunk index puts there "
            f"({d.resume - d.start} bytes) was not read ("
            + (
                f"its record has opcode 0x{d.opcode:02x}, not a chunk's 0x06: read past as {kind}"
                if d.opcode != CHUNK_OP
                else "the record before it ran over it"
            )
            + "), the messages on both sides kept"
        )
    lost_chunks = [
        c for c in (summary.chunks if summary else []) if d.start <= c.chunk_start_offset < d.resume
    ]
    if summary is not None and summary.chunks:
        if not lost_chunks:
            return (
                head + "; no message lost (the damaged bytes held no chunk, the summary's chunk indexes say)"
            )
        per: dict[int, tuple[int, int, int]] = {}
        whole = True
        for c in lost_chunks:
            got = chunk_contents(buf, c, size)
            if got is None:
                whole = False
                break
            for cid, (n, a, b) in got.items():
                m, a0, b0 = per.get(cid, (0, a, b))
                per[cid] = (m + n, min(a0, a), max(b0, b))
        if whole:
            what = ", ".join(
                f"'{names.get(cid, f'channel {cid}')}' {n} messages ({_s(a, t0)}-{_s(b, t0)} s)"
                for cid, (n, a, b) in sorted(per.items(), key=lambda kv: names.get(kv[0], ""))
            )
            return head + f"; lost, as the summary's chunk and message indexes say: {what}"
        a = min(c.message_start_time for c in lost_chunks)
        b = max(c.message_end_time for c in lost_chunks)
        return head + (
            f"; lost: {len(lost_chunks)} chunk(s), messages logged {_s(a, t0)}-{_s(b, t0)} s "
            "(the summary's chunk indexes; how many of each topic, their damaged message indexes do not say)"
        )
    parts = []
    for cid, (n, first, last) in sorted(d.before.items(), key=lambda kv: names.get(kv[0], "")):
        topic = names.get(cid, f"channel {cid}")
        nxt = d.after.get(cid)
        if nxt is None:
            parts.append(f"'{topic}' every message after {_s(last, t0)} s (none read after the damage)")
            continue
        gap = f"'{topic}' the messages logged between {_s(last, t0)} and {_s(nxt, t0)} s"
        if n >= 2 and last > first:
            dt = (last - first) / (n - 1)
            gap += f" (about {max(round((nxt - last) / dt) - 1, 0)} at its mean interval before)"
        parts.append(gap)
    for cid, n in d.unread.items():
        parts.append(f"{n} later messages of channel {cid}, whose channel record was in the damage")
    lost = "; ".join(parts) if parts else "what the damaged bytes held"
    return head + f"; lost (the file has no readable summary to count them): {lost}"
