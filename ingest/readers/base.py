"""What every format reader shares: the raw, unscaled columns it hands back
(grouped as the file groups them, plus the file's own clock where it has
one), the reader protocol with its capabilities, and the helpers more than
one reader uses (Arrow -> numpy, delimited text through Arrow's C++ parser,
the retype signal of a column whose inferred type did not hold)."""

from __future__ import annotations

import csv as pycsv
import re
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np
import pyarrow as pa
import pyarrow.csv as pacsv

from ingest.channel_map import ChannelMap
from schemas.errors import InputFileError, excerpt


@dataclass
class RawGroup:
    """Columns that live together in the file (a CSV, a TDMS group, an MDF
    channel group, an MCAP topic).  ``clock_ns``: the format's own time of
    each row (MDF master channel, MCAP log time), int64, or None."""

    name: str
    columns: dict[str, np.ndarray]
    clock_ns: np.ndarray | None = None
    units: dict[str, str] = field(default_factory=dict)
    first_line: int = 0  # CSV: file line of row 0, so errors can name the line
    # columns the reader already turned into exact int64 ns (decimal time
    # strings, TDMS/MDF timestamps): their unit overrides [source] time.unit
    time_unit: dict[str, str] = field(default_factory=dict)
    # integer time columns with empty cells: True where the row has a time
    present: dict[str, np.ndarray] = field(default_factory=dict)
    # what ``clock_ns`` was built from, for run.json (None: "<format> clock")
    clock_source: str | None = None
    # the unit the format states for ``clock_ns`` before the reader made it ns
    # (MDF4 master channel: its unit, s by the standard; MCAP log time: ns;
    # TDMS waveform increment: s), checked against ``time = { unit = ... }``
    clock_unit: str | None = None


@dataclass
class RawSource:
    path: Path
    format: str
    groups: dict[str, RawGroup]
    warnings: list[str] = field(default_factory=list)
    # file-level metadata worth keeping (TDMS root properties, MDF header,
    # MCAP metadata records); JSON-serialisable, lands in run.json
    attributes: dict[str, object] = field(default_factory=dict)
    # data the file holds that the reader could not read, one line each
    # (group, expected and found counts): the caller refuses the file, or
    # with best effort asked for, ingests the rest and keeps them as warnings
    losses: list[str] = field(default_factory=list)
    # columns the damage took entirely (no sample before a cut), by group: with best
    # effort the channels mapped to them are left out of the run, each said in a loss
    lost: dict[str, list[str]] = field(default_factory=dict)


class Reader(Protocol):
    """What every module in :mod:`ingest.readers` provides.

    Capabilities are attributes of the reader, so that callers ask the
    reader what it can do instead of testing its name.
    """

    name: str
    # iter_read accepts ``type_hints`` (column -> Arrow type): a reader that
    # infers column types (CSV, JSON in MCAP) raises RetypeNeeded when a
    # later chunk contradicts an inferred type, and is called again with it
    retypes: bool

    def detect(self, head: bytes, path: Path) -> bool:
        """True if ``head`` (the first 4 KiB) is this format."""
        ...

    def iter_read(
        self, path: Path, cmap: ChannelMap, chunk_rows: int | None = None
    ) -> Iterator[tuple[RawSource, float]]:
        """(chunk, fraction of the file done) pairs; chunks hold about
        ``chunk_rows`` rows of the largest group, one chunk if None.  Every
        chunk has the same groups and columns; raw groups' rows continue
        the previous chunk's."""
        ...

    def read(self, path: Path, cmap: ChannelMap) -> RawSource:
        """The whole file as one chunk."""
        ...


DEFAULT_CHUNK_ROWS = 1 << 19  # rows of the largest group per chunk (~4 MB per float column)


def concat_chunks(chunks: list[RawSource]) -> RawSource:
    """One RawSource from the chunks a reader's ``iter_read`` yielded."""
    if len(chunks) == 1:
        return chunks[0]
    first = chunks[0]
    groups: dict[str, RawGroup] = {}
    for name in dict.fromkeys(g for c in chunks for g in c.groups):
        parts = [c.groups[name] for c in chunks if name in c.groups]
        g0 = parts[0]
        cols = {k: np.concatenate([p.columns[k] for p in parts]) for k in g0.columns}
        clock = None if g0.clock_ns is None else np.concatenate([p.clock_ns for p in parts])  # type: ignore[misc]
        present = {k: np.concatenate([p.present[k] for p in parts]) for k in g0.present}
        groups[name] = RawGroup(
            name,
            cols,
            clock,
            dict(g0.units),
            g0.first_line,
            dict(g0.time_unit),
            present,
            g0.clock_source,
            g0.clock_unit,
        )
    warnings = list(dict.fromkeys(w for c in chunks for w in c.warnings))
    losses = list(dict.fromkeys(w for c in chunks for w in c.losses))
    return RawSource(
        first.path, first.format, groups, warnings, dict(chunks[-1].attributes), losses, dict(first.lost)
    )


def _first_bad_line(
    path: Path, delimiter: str, skip_rows: int = 0, skip_after: int = 0
) -> tuple[int, int, int] | None:
    """(line number, fields found, fields expected) of the first ragged row
    (``skip_rows`` rows before the header, ``skip_after`` after it, not counted)."""
    with path.open(newline="", encoding="utf-8", errors="replace") as f:
        reader = pycsv.reader(f, delimiter=delimiter)
        expected = None
        for i, row in enumerate(reader):
            if i < skip_rows or skip_rows < i <= skip_rows + skip_after:
                continue
            if expected is None:
                expected = len(row)
                continue
            if row and len(row) != expected:
                return reader.line_num, len(row), expected
    return None


def _preamble_rows(path: Path, delimiter: str, most: int = 100) -> int | None:
    """How many lines come before the header when the first lines hold fewer
    fields than the table under them (a DAQ's preamble), or None: the first
    line (of the first ``most``) from which every row of the file's first
    2000 has the same count of fields, more than one."""
    with path.open(newline="", encoding="utf-8", errors="replace") as f:
        rows = [len(r) for _, r in zip(range(2000), pycsv.reader(f, delimiter=delimiter), strict=False) if r]
    for start in range(1, min(most, len(rows) - 1)):
        tail = rows[start:]
        if tail[0] > 1 and all(n == tail[0] for n in tail):
            return start
    return None


class RetypeNeeded(Exception):
    """A column's type, inferred from the first rows, does not fit a later
    row.  Not a user error: the caller reads again with ``column`` as ``type``
    (int/null -> float64 -> string, never lossy)."""

    def __init__(self, column: str, type_: pa.DataType) -> None:
        super().__init__(f"column {column!r} needs type {type_}")
        self.column = column
        self.type = type_


def text_options(
    delimiter: str,
    decimal: str,
    column_types: dict[str, pa.DataType],
    block_size: int,
    encoding: str = "utf-8",
    skip_rows: int = 0,
    skip_after: int = 0,
) -> tuple:
    # Arrow's readers read ahead on its own threads.  Those threads must never
    # call back into Python: one that waits for the GIL while the interpreter
    # exits (a failed ingest exiting with readahead still in flight) is ended
    # with pthread_exit inside C++ code, and the process aborts with
    # "terminate called without an active exception" (exit 134).  So the
    # callers hand Arrow a native file (a path or pa.OSFile, never a Python
    # file object), and a non-UTF-8 encoding, transcoded by a Python codec,
    # is read without threads.
    native = encoding.lower().replace("_", "-") in ("utf-8", "utf8")
    return (
        pacsv.ReadOptions(
            block_size=block_size,
            encoding=encoding,
            use_threads=native,
            skip_rows=skip_rows,
            skip_rows_after_names=skip_after,
        ),
        pacsv.ParseOptions(delimiter=delimiter),
        pacsv.ConvertOptions(
            column_types=column_types,
            decimal_point=decimal,
            null_values=["", "NaN", "nan", "NA", "null"],
            strings_can_be_null=True,
        ),
    )


def _widen(value: str, decimal: str) -> pa.DataType:
    try:
        float(value.replace(",", ".") if decimal == "," else value)
        return pa.float64()
    except ValueError:
        return pa.string()


def raise_for_text_error(
    exc: Exception,
    path: Path,
    delimiter: str,
    decimal: str,
    column_types: dict[str, pa.DataType],
    who: dict[str, str],
    encoding: str = "utf-8",
    skip_rows: int = 0,
    skip_after: int = 0,
) -> None:
    """Turn a pyarrow CSV error into InputFileError (or RetypeNeeded for a
    column whose type was only inferred); ``skip_rows`` / ``skip_after``: the
    map's lines before / after the header (CSV ``skip_rows``, ``units_row``)."""
    if isinstance(exc, UnicodeError):
        enc = "UTF-8" if encoding.lower().replace("_", "-") in ("utf-8", "utf8") else encoding
        raise InputFileError(f"not a {enc} text file (set [source] encoding?)", file=path) from None
    msg = str(exc)
    if "Empty CSV file" in msg:
        raise InputFileError("file is empty", file=path) from None
    # Arrow names the row too ("Row #1002: ") when it parses on one thread, e.g. under
    # OMP_NUM_THREADS=1, which the trackforce command sets (trackforce/threads.py)
    m = re.search(
        r"In CSV column #(\d+): (?:Row #\d+: )?CSV conversion error to (\w+): invalid value '([^']*)'", msg
    )
    if m:
        header = _header(path, delimiter, skip_rows)
        idx = int(m.group(1))
        col = header[idx] if idx < len(header) else f"#{idx}"
        value = m.group(3)
        if col not in column_types:  # inferred, not promised: widen and read again
            current = m.group(2)
            new = pa.string() if current in ("double", "float") else _widen(value, decimal)
            raise RetypeNeeded(col, new) from None
        hint = ""
        if "," in value and decimal == ".":
            hint = ' (decimal comma? set decimal = "," in [source])'
        elif "." in value and decimal == ",":
            hint = ' (decimal point? remove decimal = "," from [source])'
        elif value.strip() and _is_unit(value) and not skip_after:
            hint = " (a line of units under the header? set units_row = true in [source])"
        raise InputFileError(
            f"column '{excerpt(col)}': value '{excerpt(value)}' is not a number{hint}",
            file=path,
            channel=who.get(col),
        ) from None
    if "Expected" in msg and "columns" in msg:
        bad = _first_bad_line(path, delimiter, skip_rows, skip_after)
        if bad:
            line, got, expected = bad
            # a header of one field: another delimiter, or a preamble above the header
            other = (
                delimiter_hint(_text_line(path, skip_rows), "[source]", delimiter) if expected == 1 else ""
            )
            preamble = _preamble_rows(path, delimiter) if got > expected and not other else None
            if preamble:
                why = f"{preamble} line(s) before the header? set skip_rows = {skip_rows + preamble} in [source]"
            elif other:
                why = f"wrong delimiter? the header {other.removeprefix('; it ')}"
            else:
                why = "truncated row or wrong delimiter?"
            raise InputFileError(
                f"line {line}: {got} fields, the header has {expected} ({why})",
                file=path,
            ) from None
    raise InputFileError(
        f"not a readable delimited file: {excerpt(msg.splitlines()[0], 100) if msg else type(exc).__name__}",
        file=path,
    ) from None


def check_header(names_of: Any, path: Path, encoding: str = "utf-8", where: str = "[source]") -> list[str]:
    """The header's column names, each once; ``encoding`` the one they were
    read in, ``where`` the map's table that sets it (for the message)."""
    try:
        names = list(names_of())  # header cells are not UTF-8-checked by the parser
    except UnicodeError:
        raise InputFileError(
            f'header row is not {encoding} text: another encoding? set encoding = "latin-1" '
            f"(or the one the file is written in) in the map's {where}; else not a text file",
            file=path,
        ) from None
    if len(set(names)) != len(names):
        dup = next(n for n in names if names.count(n) > 1)
        raise InputFileError(f"header names column '{excerpt(dup)}' twice", file=path)
    return names


def read_text_table(
    path: Path,
    *,
    delimiter: str,
    decimal: str,
    column_types: dict[str, pa.DataType],
    who: dict[str, str],
    encoding: str = "utf-8",
    where: str = "[source]",
    skip_rows: int = 0,
    skip_after: int = 0,
) -> pa.Table:
    """Read a whole delimited file into Arrow; errors name the file, column and line.

    ``who`` maps a column to the channel that uses it, for the messages.
    Columns not in ``column_types`` are inferred; one inferred from the first
    block that a later row contradicts is widened and the file read again.
    """
    if path.stat().st_size == 0:
        raise InputFileError("file is empty", file=path)
    types = dict(column_types)
    inferred: dict[str, pa.DataType] = {}
    for _ in range(64):
        try:
            try:
                table = pacsv.read_csv(
                    path,
                    *text_options(
                        delimiter, decimal, types | inferred, 1 << 24, encoding, skip_rows, skip_after
                    ),
                )
            except (pa.ArrowInvalid, UnicodeError) as exc:
                raise_for_text_error(
                    exc, path, delimiter, decimal, types, who, encoding, skip_rows, skip_after
                )
        except RetypeNeeded as r:
            inferred[r.column] = r.type
            continue
        break
    else:  # pragma: no cover - 64 widenings cannot happen with 3 types per column
        raise InputFileError("column types do not settle", file=path)
    check_header(lambda: table.column_names, path, encoding, where)
    if table.num_rows == 0:
        raise InputFileError("has a header but no data rows", file=path)
    return table


def _header(path: Path, delimiter: str, skip_rows: int = 0) -> list[str]:
    with path.open(newline="", encoding="utf-8", errors="replace") as f:
        rows = pycsv.reader(f, delimiter=delimiter)
        for _ in range(skip_rows):
            next(rows, None)
        return next(rows, [])


def _text_line(path: Path, skip_rows: int) -> str:
    """Line ``skip_rows + 1`` of a text file (as read for a hint only)."""
    with path.open(newline="", encoding="utf-8", errors="replace") as f:
        for i, line in enumerate(f):
            if i == skip_rows:
                return line
    return ""


def header_and_units(
    path: Path, delimiter: str, skip_rows: int, encoding: str
) -> tuple[list[str], list[str]]:
    """The header's names and the row of units under it (CSV ``units_row``)."""
    utf8 = encoding.lower().replace("_", "-") in ("utf-8", "utf8")
    with path.open(newline="", encoding="utf-8-sig" if utf8 else encoding, errors="replace") as f:
        rows = pycsv.reader(f, delimiter=delimiter)
        for _ in range(skip_rows):
            next(rows, None)
        return next(rows, []), next(rows, [])


#: the first bytes of the compressed files a DAQ export may come as
_COMPRESSED = {
    b"\x1f\x8b": ("gzip", "gunzip"),
    b"PK\x03\x04": ("zip", "unzip"),
    b"\x28\xb5\x2f\xfd": ("zstd", "unzstd"),
    b"\xfd7zXZ\x00": ("xz", "unxz"),
}


def refuse_compressed(head: bytes, path: Path) -> None:
    """A compressed file (gzip, zip, zstd, xz) is refused as such,
    instead of with a parse error about the delimiters found in its bytes."""
    for magic, (kind, tool) in _COMPRESSED.items():
        if head.startswith(magic):
            raise InputFileError(
                f"is a {kind}-compressed file: decompress it first ({tool} FILE) and ingest that",
                file=path,
            )


def delimiter_hint(first_line: str, where: str, current: str = "") -> str:
    """What to set when a delimited file's first line holds no configured
    delimiter but another one: ``set delimiter = "\\t" in [source]``, else ''."""
    counts = {d: first_line.count(d) for d in (",", ";", "\t", "|") if d != current}
    found, n = max(counts.items(), key=lambda kv: kv[1])
    if n == 0:
        return ""
    shown = "\\t" if found == "\t" else found
    return f'; it holds {n} {found!r}: set delimiter = "{shown}" in {where}'


def _is_unit(value: str) -> bool:
    from ingest.units import normalise

    v = value.strip().strip("[]()")
    return normalise(v) is not None or v in ("-", "1", "%", "degC", "°C")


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
