"""Delimited text files (CSV, ';'-separated with decimal comma, ...), read with
pyarrow's C++ CSV parser."""

from __future__ import annotations

import re
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.csv as pacsv

from ingest.channel_map import ChannelMap
from ingest.readers.base import (
    RawGroup,
    RawSource,
    RetypeNeeded,
    arrow_to_numpy,
    check_header,
    header_and_units,
    raise_for_text_error,
    read_text_table,
    text_options,
)
from schemas.errors import InputFileError, excerpt

name = "csv"
retypes = (
    True  # iter_read takes type_hints: an inferred column type a later chunk contradicts is read again wider
)


def detect(head: bytes, path: Path) -> bool:
    if path.suffix.lower() in (".csv", ".txt", ".tsv"):
        return True
    if not head or b"\x00" in head:
        return False
    try:
        head.decode("utf-8")
    except UnicodeDecodeError as exc:
        if exc.start < len(head) - 3:  # not just a character cut at the end of the head
            return False
    return b"\n" in head


def _time_columns(cmap: ChannelMap) -> list[str]:
    cols = [spec.time_column for spec in cmap.channels.values() if spec.time_column]
    if cmap.time.column:
        cols.append(cmap.time.column)
    return list(dict.fromkeys(cols))


def _numeric_columns(cmap: ChannelMap) -> dict[str, pa.DataType]:
    types: dict[str, pa.DataType] = {}
    for spec in cmap.channels.values():
        if spec.name != "tacho":
            types[spec.column] = pa.float64()
    for col in _time_columns(cmap):
        types[col] = pa.string()  # parsed exactly to int ns below, not through a float
    return types


_DECIMAL = r"^\s*(?P<sign>[+-]?)(?P<int>[0-9]{1,18})(?:\.(?P<frac>[0-9]*))?\s*$"


def decimal_to_ns(column: pa.ChunkedArray | pa.Array, unit: str, decimal: str) -> np.ndarray | None:
    """Decimal time strings in ``unit`` -> exact int64 ns (half-up below 1 ns).

    Nulls come back as 0 (the caller masks them).  None when a value is not a
    plain decimal (exponent notation, ISO dates...): the caller falls back.
    """
    import pyarrow.compute as pc

    from ingest.units import NS_PER_UNIT

    factor = NS_PER_UNIT[unit]
    digits = len(str(factor)) - 1
    col = pc.replace_substring(column, ",", ".") if decimal == "," else column
    parts = pc.extract_regex(col, _DECIMAL)
    if parts.null_count != pc.sum(pc.is_null(column)).as_py():
        return None
    sign = pc.equal(pc.struct_field(parts, "sign"), "-").fill_null(False).to_numpy(zero_copy_only=False)
    whole = pc.cast(pc.struct_field(parts, "int"), pa.int64()).fill_null(0).to_numpy(zero_copy_only=False)
    frac = pc.struct_field(parts, "frac")
    frac = pc.utf8_rpad(pc.if_else(pc.is_null(frac), "", frac), digits + 1, "0")
    if whole.size and int(whole.max()) > np.iinfo(np.int64).max // factor - 1:
        return None  # beyond int64 ns: the float path reports the overflow
    ns = whole.astype(np.int64) * factor
    if digits:
        ns = ns + pc.cast(pc.utf8_slice_codeunits(frac, 0, digits), pa.int64()).to_numpy(zero_copy_only=False)
    ns = ns + (
        pc.cast(pc.utf8_slice_codeunits(frac, digits, digits + 1), pa.int64()).to_numpy(zero_copy_only=False)
        >= 5
    )
    ns = np.where(sign, -ns, ns)
    nulls = np.asarray(pc.is_null(column).to_numpy(zero_copy_only=False), dtype=bool)
    ns[nulls] = 0
    return ns.astype(np.int64)


def _time_column(
    table: pa.Table, col: str, cmap: ChannelMap, path: Path, first_line: int
) -> tuple[np.ndarray, str, np.ndarray | None]:
    """(values, unit, present-mask or None) of a time column read as text."""
    import pyarrow.compute as pc

    from ingest.units import NS_PER_UNIT

    raw = table.column(col)
    present = ~np.asarray(pc.is_null(raw).to_numpy(zero_copy_only=False), dtype=bool)
    if cmap.time.unit == "ns":
        try:
            ints = pc.cast(pc.utf8_trim_whitespace(raw), pa.int64())
        except pa.ArrowInvalid:
            ints = None
        if ints is not None:
            return ints.fill_null(0).to_numpy(), "ns", present
    text = pc.replace_substring(raw, ",", ".") if cmap.decimal == "," else raw
    # fast path: below 2^51 ns (26 days) the float64 nearest to a decimal with
    # at most ns resolution, times the unit, rounds back to that exact integer
    try:
        floats = pc.cast(text, pa.float64()).to_numpy(zero_copy_only=False)
    except pa.ArrowInvalid:
        floats = None
    if floats is not None:
        finite = floats[np.isfinite(floats)]
        if not finite.size or float(np.abs(finite).max()) * NS_PER_UNIT[cmap.time.unit] < 2.0**51:
            return floats.astype(np.float64), cmap.time.unit, None
    exact = decimal_to_ns(raw, cmap.time.unit, cmap.decimal)
    if exact is not None:
        return exact, "ns", present
    try:
        floats = pc.cast(pc.utf8_trim_whitespace(text), pa.float64())
        return floats.to_numpy(zero_copy_only=False).astype(np.float64), cmap.time.unit, None
    except pa.ArrowInvalid:
        pass
    try:  # ISO 8601 date-times: absolute, UTC unless they say otherwise
        stamps = pc.cast(pc.utf8_trim_whitespace(raw), pa.timestamp("ns"))
        return stamps.cast(pa.int64()).fill_null(0).to_numpy(), "ns", present
    except (pa.ArrowInvalid, pa.ArrowNotImplementedError):
        pass
    values = raw.to_pylist()
    for i, v in enumerate(values):
        if v is None:
            continue
        try:
            float(v.replace(",", ".") if cmap.decimal == "," else v)
        except ValueError:
            raise InputFileError(
                f"line {first_line + i}: time value '{excerpt(v)}' is neither a number nor an ISO date-time",
                file=path,
                channel=col,
            ) from None
    raise InputFileError("time column is not readable", file=path, channel=col)


STREAM_BLOCK_BYTES = (
    1 << 22
)  # bytes of text per parsed block in chunked mode (the streaming reader reads many blocks ahead: peak RSS scales with it)


def _to_source(
    table: pa.Table, cmap: ChannelMap, path: Path, row_offset: int, row_units: dict[str, str]
) -> RawSource:
    time_cols = [c for c in _time_columns(cmap) if c in table.column_names]
    first_line = 2 + cmap.skip_rows + int(cmap.units_row) + row_offset
    columns = {}
    for col in table.column_names:
        if col in time_cols:
            continue
        try:
            columns[col] = arrow_to_numpy(table.column(col))
        except (pa.ArrowInvalid, UnicodeError):
            raise InputFileError(
                f"column '{col}' is not valid {cmap.encoding} text (set [source] encoding?)",
                file=path,
            ) from None

    time_unit: dict[str, str] = {}
    present: dict[str, np.ndarray] = {}
    for col in time_cols:
        values, unit, mask = _time_column(table, col, cmap, path, first_line)
        columns[col] = values
        if unit != cmap.time.unit or mask is not None:
            time_unit[col] = unit
        if mask is not None:
            present[col] = mask
    columns = {c: columns[c] for c in table.column_names}  # the file's column order
    units = {}
    for col in table.column_names:
        m = re.search(r"\[([^\]]+)\]\s*$", col)
        if col in row_units:  # the units row under the header
            units[col] = row_units[col]
        elif m:
            units[col] = m.group(1).strip()
    group = RawGroup(
        name="",
        columns=columns,
        units=units,
        first_line=first_line,
        time_unit=time_unit,
        present=present,
    )
    return RawSource(path=path, format=name, groups={"": group})


def _steady(src: RawSource, kinds: dict[str, str], promised: dict[str, pa.DataType]) -> RawSource:
    """Keep an inferred column's numpy type the same in every chunk: an
    integer column that gets an empty cell after the first chunk becomes
    float (NaN) there, so the file is read again with it as float64 from the
    start, as a one-piece read would have it."""
    for col, values in src.groups[""].columns.items():
        if col in promised:
            continue
        kind = values.dtype.kind
        first = kinds.setdefault(col, kind)
        if first in "iu" and kind == "f":
            raise RetypeNeeded(col, pa.float64())
    return src


def _units_row(path: Path, cmap: ChannelMap) -> dict[str, str]:
    """Column -> the unit the line under the header gives it (``units_row = true``);
    an empty cell or a bracketed "[kN]" as the bare unit."""
    names, units = header_and_units(path, cmap.delimiter, cmap.skip_rows, cmap.encoding)
    if len(units) != len(names):
        raise InputFileError(
            f"line {cmap.skip_rows + 2}: the units row has {len(units)} fields, the header {len(names)}",
            file=path,
        )
    out = {}
    for col, unit in zip(names, units, strict=True):
        bare = unit.strip().strip("[]()").strip()
        if bare:
            out[col] = bare
    return out


def _native_source(path: Path, cut: tuple[int, str] | None) -> Any:
    """The file as a native Arrow stream (never a Python file object: see
    :func:`ingest.readers.base.text_options`), ending before a cut last line."""
    if cut is None:
        return pa.OSFile(str(path), "rb")
    mm = pa.memory_map(str(path), "r")
    return pa.BufferReader(mm.read_buffer(cut[0]))


def _lost(src: RawSource, cut: tuple[int, str] | None) -> RawSource:
    if cut is not None and cut[1] not in src.losses:
        src.losses.append(cut[1])
    return src


def _cut_last_line(path: Path, cmap: ChannelMap) -> tuple[int, str] | None:
    """``(bytes before it, what was lost)`` when the file's last line is cut
    short (no line end and fewer fields than the header: a DAQ stopped
    mid-write, a copy cut off), else None.  A last line without a line end
    but with every field is a whole row: many writers end so."""
    import csv as pycsv

    size = path.stat().st_size
    with path.open("rb") as f:
        f.seek(max(0, size - (1 << 16)))
        tail = f.read()
    if not tail or tail.endswith((b"\n", b"\r")):
        return None
    start = tail.rfind(b"\n") + 1
    if start == 0 and size > len(tail):
        return None  # a last line over 64 KiB: not a row of a DAQ table
    last = tail[start:].decode(cmap.encoding, errors="replace")
    fields = next(pycsv.reader([last], delimiter=cmap.delimiter), [])
    names, _ = header_and_units(path, cmap.delimiter, cmap.skip_rows, cmap.encoding)
    if len(fields) >= len(names):
        return None
    keep = size - (len(tail) - start)
    with path.open("rb") as f:
        line = sum(block.count(b"\n") for block in iter(lambda: f.read(1 << 24), b"")) + 1
    lost = f"the last line (line {line}), cut short ({len(fields)} of {len(names)} fields, no line end), is not read"
    return keep, lost


def iter_read(
    path: Path,
    cmap: ChannelMap,
    chunk_rows: int | None = None,
    type_hints: dict[str, pa.DataType] | None = None,
) -> Iterator[tuple[RawSource, float]]:
    """Yield (chunk, fraction of the file done); one chunk if ``chunk_rows`` is None.

    In chunked mode a column whose inferred type a later block contradicts
    raises :class:`RetypeNeeded` after earlier chunks were yielded: the
    caller starts over with ``type_hints`` extended.
    """
    who = {spec.column: spec.name for spec in cmap.channels.values()}
    promised = _numeric_columns(cmap)
    types = promised | (type_hints or {})
    skip, after = cmap.skip_rows, int(cmap.units_row)
    row_units = _units_row(path, cmap) if cmap.units_row else {}
    cut = _cut_last_line(path, cmap) if path.is_file() else None
    if cut is not None and chunk_rows is None:
        chunk_rows = 1 << 62  # read through the stream below, which stops before the cut line
    if chunk_rows is None:
        table = read_text_table(
            path,
            delimiter=cmap.delimiter,
            decimal=cmap.decimal,
            column_types=types,
            who=who,
            encoding=cmap.encoding,
            skip_rows=skip,
            skip_after=after,
        )
        yield _to_source(table, cmap, path, 0, row_units), 1.0
        return
    size = path.stat().st_size
    if size == 0:
        raise InputFileError("file is empty", file=path)
    # progress from rows, not f.tell(): Arrow reads many blocks ahead
    with path.open("rb") as f:
        head = f.read(1 << 20)
    est_rows = max(1.0, size * max(head.count(b"\n"), 1) / max(len(head), 1))
    with _native_source(path, cut) as f:  # native: see text_options on Arrow's threads
        try:
            reader = pacsv.open_csv(
                f,
                *text_options(
                    cmap.delimiter, cmap.decimal, types, STREAM_BLOCK_BYTES, cmap.encoding, skip, after
                ),
            )
        except (pa.ArrowInvalid, UnicodeError) as exc:
            raise_for_text_error(
                exc, path, cmap.delimiter, cmap.decimal, promised, who, cmap.encoding, skip, after
            )
        names = check_header(lambda: reader.schema.names, path, cmap.encoding)
        offset = 0
        kinds: dict[str, str] = {}
        pending: list[pa.RecordBatch] = []
        rows = 0
        while True:
            try:
                batch = reader.read_next_batch()
            except StopIteration:
                break
            except (pa.ArrowInvalid, UnicodeError) as exc:
                raise_for_text_error(
                    exc, path, cmap.delimiter, cmap.decimal, promised, who, cmap.encoding, skip, after
                )
            pending.append(batch)
            rows += batch.num_rows
            if rows >= chunk_rows:
                yield (
                    _steady(
                        _lost(_to_source(pa.Table.from_batches(pending), cmap, path, offset, row_units), cut),
                        kinds,
                        promised,
                    ),
                    min(0.999, (offset + rows) / est_rows),
                )
                offset += rows
                pending, rows = [], 0
        if rows or offset == 0:
            if offset == 0 and rows == 0:
                raise InputFileError("has a header but no data rows", file=path)
            table = pa.Table.from_batches(pending, schema=reader.schema) if pending else None
            if table is not None:
                yield (
                    _steady(_lost(_to_source(table, cmap, path, offset, row_units), cut), kinds, promised),
                    1.0,
                )
    del names


def read(path: Path, cmap: ChannelMap) -> RawSource:
    """The whole file as one RawSource."""
    return next(iter_read(path, cmap, None))[0]
