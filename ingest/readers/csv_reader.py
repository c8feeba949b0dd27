"""Delimited text files (CSV, ';'-separated with decimal comma, ...), read with
pyarrow's C++ CSV parser."""

from __future__ import annotations

import csv as pycsv
import re
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.csv as pacsv

from ingest.channel_map import ChannelMap
from ingest.readers.base import RawGroup, RawSource
from schemas.errors import InputFileError

name = "csv"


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


def _first_bad_line(path: Path, delimiter: str) -> tuple[int, int, int] | None:
    """(line number, fields found, fields expected) of the first ragged row."""
    with path.open(newline="", encoding="utf-8", errors="replace") as f:
        reader = pycsv.reader(f, delimiter=delimiter)
        expected = None
        for row in reader:
            if expected is None:
                expected = len(row)
                continue
            if row and len(row) != expected:
                return reader.line_num, len(row), expected
    return None


def _numeric_columns(cmap: ChannelMap) -> dict[str, pa.DataType]:
    types: dict[str, pa.DataType] = {}
    for spec in cmap.channels.values():
        if spec.name != "tacho":
            types[spec.column] = pa.float64()
        if spec.time_column:
            types[spec.time_column] = pa.int64() if cmap.time.unit == "ns" else pa.float64()
    if cmap.time.column:
        types[cmap.time.column] = pa.int64() if cmap.time.unit == "ns" else pa.float64()
    return types


def read_text_table(
    path: Path, *, delimiter: str, decimal: str, column_types: dict[str, pa.DataType], who: dict[str, str]
) -> pa.Table:
    """Read a delimited file into Arrow; errors name the file, column and line.

    ``who`` maps a column to the channel that uses it, for the messages.
    """
    if path.stat().st_size == 0:
        raise InputFileError("file is empty", file=path)
    try:
        table = pacsv.read_csv(
            path,
            read_options=pacsv.ReadOptions(block_size=1 << 24),
            parse_options=pacsv.ParseOptions(delimiter=delimiter),
            convert_options=pacsv.ConvertOptions(
                column_types=column_types,
                decimal_point=decimal,
                null_values=["", "NaN", "nan", "NA", "null"],
                strings_can_be_null=True,
            ),
        )
    except pa.ArrowInvalid as exc:
        msg = str(exc)
        if "Empty CSV file" in msg:
            raise InputFileError("file is empty", file=path) from None
        m = re.search(r"In CSV column #(\d+): CSV conversion error to \w+: invalid value '([^']*)'", msg)
        if m:
            header = _header(path, delimiter)
            idx = int(m.group(1))
            col = header[idx] if idx < len(header) else f"#{idx}"
            hint = ""
            if "," in m.group(2) and decimal == ".":
                hint = " (decimal comma? set decimal = \",\" in [source])"
            elif "." in m.group(2) and decimal == ",":
                hint = " (decimal point? remove decimal = \",\" from [source])"
            raise InputFileError(
                f"column '{col}': value '{m.group(2)}' is not a number{hint}",
                file=path,
                channel=who.get(col),
            ) from None
        if "Expected" in msg and "columns" in msg:
            bad = _first_bad_line(path, delimiter)
            if bad:
                line, got, expected = bad
                raise InputFileError(
                    f"line {line}: {got} fields, the header has {expected} (truncated row or wrong delimiter?)",
                    file=path,
                ) from None
        raise InputFileError(f"not a readable delimited file: {msg.splitlines()[0]}", file=path) from None
    except UnicodeDecodeError:
        raise InputFileError("not a UTF-8 text file", file=path) from None
    if table.num_rows == 0:
        raise InputFileError("has a header but no data rows", file=path)
    return table


def _header(path: Path, delimiter: str) -> list[str]:
    with path.open(newline="", encoding="utf-8", errors="replace") as f:
        return next(pycsv.reader(f, delimiter=delimiter), [])


def arrow_to_numpy(column: pa.ChunkedArray) -> np.ndarray:
    """Arrow column -> numpy: floats with NaN for nulls, ints kept as ints
    when they have no null, everything else as str objects."""
    t = column.type
    if pa.types.is_floating(t):
        return column.to_numpy().astype(np.float64, copy=False)
    if pa.types.is_integer(t):
        if column.null_count:
            return column.cast(pa.float64()).to_numpy()
        return column.to_numpy().astype(np.int64, copy=False)
    if pa.types.is_null(t):
        return np.full(len(column), np.nan)
    if pa.types.is_boolean(t):
        return column.cast(pa.int8()).to_numpy(zero_copy_only=False)
    return np.asarray(column.cast(pa.string()).to_pylist(), dtype=object)


def read(path: Path, cmap: ChannelMap) -> RawSource:
    who = {spec.column: spec.name for spec in cmap.channels.values()}
    table = read_text_table(
        path,
        delimiter=cmap.delimiter,
        decimal=cmap.decimal,
        column_types=_numeric_columns(cmap),
        who=who,
    )
    columns = {name: arrow_to_numpy(table.column(name)) for name in table.column_names}
    units = {}
    for col in table.column_names:
        m = re.search(r"\[([^\]]+)\]\s*$", col)
        if m:
            units[col] = m.group(1).strip()
    group = RawGroup(name="", columns=columns, units=units, first_line=2)
    return RawSource(path=path, format=name, groups={"": group})
