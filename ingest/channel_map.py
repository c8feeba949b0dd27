"""The channel map: a campaign's TOML description of its DAQ's files.

The map is validated completely before any data is read: unknown keys,
unknown units and units of the wrong kind are errors that name the map file
and the channel.  See DESIGN.md for the format.  This module holds what a
map is (the dataclasses, the canonical channels) and parses each table; the
checks of single values (types, limits, names) are
:mod:`ingest.channel_map_checks`.
"""

from __future__ import annotations

import codecs
import difflib
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from ingest.channel_map_checks import (
    check_each_column_once,
    check_keys,
    check_name,
    delimiters,
    number,
    optional_text,
    show,
    table,
    text,
    text_encoding,
    text_value,
)
from ingest.units import Quantity, Unit, lookup, require
from schemas.errors import ChannelMapError

Format = Literal["csv", "tdms", "mdf4", "mcap"]
FORMATS: tuple[str, ...] = ("csv", "tdms", "mdf4", "mcap")

FORCE_CHANNELS = ("Q_fR", "Q_fL", "Q_rR", "Q_rL")
# canonical channel -> the quantity its unit must measure
CANONICAL: dict[str, Quantity] = {
    **{name: Quantity.FORCE for name in FORCE_CHANNELS},
    "speed": Quantity.SPEED,
    "tacho": Quantity.COUNT,
    "odometer": Quantity.LENGTH,
    "lat": Quantity.ANGLE,
    "lon": Quantity.ANGLE,
}
DEFAULT_UNIT = {Quantity.COUNT: "pulses", Quantity.ANGLE: "deg"}

_SOURCE_KEYS = {
    "format",
    "time",
    "delimiter",
    "decimal",
    "group",
    "topic",
    "rate_hz",
    "encoding",
    "strict_units",
    "skip_rows",
    "units_row",
}
_TIME_KEYS = {"column", "unit", "rate_hz"}
_CHANNEL_KEYS = {
    "column",
    "unit",
    "group",
    "topic",
    "time",
    "pulses_per_rev",
    "wheel_diameter_m",
    "wrap",
    "clock_offset_s",
}
_RUN_KEYS = {
    "line",
    "track",
    "direction",
    "start_chainage_m",
    "iws_offset_m",
    "date",
    "vehicle",
    "operator",
    "notes",
}
_REFERENCE_KEYS = {"file", "format", "chainage", "left", "right", "delimiter", "decimal", "encoding"}
_TOP_KEYS = {"source", "channels", "run", "reference"}

# A DAQ's map is a few KiB with tens of channels; the limits keep a runaway
# map (a 20 MB comment, 100 000 channels) from costing gigabytes downstream.
MAX_MAP_BYTES = 256 << 10
MAX_CHANNELS = 1000


@dataclass(frozen=True)
class TimeSpec:
    """Where a table's time comes from: a column in ``unit``, a fixed rate, or the
    format's own clock (both None).  ``clock_unit``: the unit the user says the
    format's own clock is in (``time = { unit = "s" }`` with no column),
    checked against what the file states."""

    column: str | None = None
    unit: str = "s"
    rate_hz: float | None = None
    clock_unit: str | None = None


@dataclass(frozen=True)
class ChannelSpec:
    """One mapped channel.  ``unit`` None: the map gives none, so the unit the
    file declares for the column is used (resolved by :mod:`ingest.channel_units`),
    else the channel's default (pulses, deg)."""

    name: str
    column: str
    unit: Unit | None
    group: str | None = None  # TDMS group / MDF channel group
    topic: str | None = None  # MCAP topic
    time_column: str | None = None  # its own time column, same unit as the source time
    pulses_per_rev: float | None = None
    wheel_diameter_m: float | None = None
    wrap: float | None = None  # tacho: the count at which the counter wraps to 0 (e.g. 65536)
    # this channel's clock minus the force clock [s] (a GNSS on GPS time, a vehicle bus
    # on its own clock): subtracted from its table's times to put them on the force clock
    clock_offset_s: float | None = None


@dataclass(frozen=True)
class ColumnRef:
    column: str
    unit: Unit


@dataclass(frozen=True)
class ReferenceSpec:
    file: str | None
    format: str
    chainage: ColumnRef
    left: ColumnRef
    right: ColumnRef
    delimiter: str = ","
    decimal: str = "."
    encoding: str = "utf-8"  # text encoding of the reference file


@dataclass(frozen=True)
class RunInfo:
    line: str = ""
    track: str = ""
    direction: Literal["increasing", "decreasing"] = "increasing"
    start_chainage_m: float = 0.0
    iws_offset_m: float = 0.0
    extra: dict[str, str] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        return {
            "line": self.line,
            "track": self.track,
            "direction": self.direction,
            "start_chainage_m": self.start_chainage_m,
            "iws_offset_m": self.iws_offset_m,
            **self.extra,
        }


@dataclass(frozen=True)
class ChannelMap:
    path: str
    text: str
    format: str | None  # None: detect from the file
    time: TimeSpec
    channels: dict[str, ChannelSpec]
    run: RunInfo
    reference: ReferenceSpec | None
    delimiter: str = ","
    decimal: str = "."
    group: str | None = None
    topic: str | None = None
    encoding: str = "utf-8"  # text encoding of a CSV source
    skip_rows: int = 0  # CSV: lines before the header (a DAQ's preamble)
    units_row: bool = False  # CSV: the line after the header holds each column's unit
    # a unit the file declares that contradicts the map's: an error (True) or a warning
    strict_units: bool = False


def _parse_time(spec: Any, rate_hz: Any, path: str) -> TimeSpec:
    if spec is None:
        if rate_hz is not None:
            return TimeSpec(rate_hz=number(rate_hz, "[source] rate_hz", path, positive=True, limit="rate_hz"))
        return TimeSpec()
    if not isinstance(spec, dict):
        raise ChannelMapError(f"[source] time must be a table, found {show(spec)}", file=path)
    if rate_hz is not None:
        raise ChannelMapError("[source] has both time and rate_hz: give one", file=path)
    check_keys(spec, _TIME_KEYS, "[source] time", path)
    if "rate_hz" in spec:
        return TimeSpec(
            rate_hz=number(spec["rate_hz"], "[source] time.rate_hz", path, positive=True, limit="rate_hz")
        )
    unit = lookup(
        text(spec.get("unit", "s"), "[source] time.unit", path),
        channel="time",
        file=path,
        quantity=Quantity.TIME,
    )
    require(unit, Quantity.TIME, channel="time", file=path)
    if "column" not in spec:  # the format's own clock (MDF4 master, MCAP log time), in this unit
        return TimeSpec(unit=unit.symbol, clock_unit=unit.symbol if "unit" in spec else None)
    column = text(spec.get("column"), "[source] time.column", path)
    return TimeSpec(column=column, unit=unit.symbol)


def _check_not_a_misspelt_canonical(name: str, path: str) -> None:
    """``Q_fl`` or ``speeed`` would be kept as extra channels and the estimate would
    then miss them: a name close to a canonical one is almost surely a typo."""
    if name in CANONICAL:
        return
    close = [c for c in CANONICAL if c.lower() == name.lower()]
    close = close or difflib.get_close_matches(name, list(CANONICAL), n=1, cutoff=0.8)
    if close:
        raise ChannelMapError(
            f"unknown channel name; did you mean '{close[0]}'? (canonical: {', '.join(CANONICAL)}; "
            "other names are kept as extra channels)",
            file=path,
            channel=name,
        )


def _parse_channel(name: str, spec: Any, path: str) -> ChannelSpec:
    check_name(name, path)
    _check_not_a_misspelt_canonical(name, path)
    if not isinstance(spec, dict):
        raise ChannelMapError(
            f'must be a table like {{ column = "X", unit = "kN" }}, found {show(spec)}',
            file=path,
            channel=name,
        )
    unknown = sorted(set(spec) - _CHANNEL_KEYS)
    if unknown:
        raise ChannelMapError(
            f"unknown key(s) {unknown} (allowed: {sorted(_CHANNEL_KEYS)})", file=path, channel=name
        )
    column = text(spec.get("column"), "column", path, name)
    quantity = CANONICAL.get(name)
    unit = None  # the file's, at assembly
    if "unit" in spec:
        unit = lookup(text(spec["unit"], "unit", path, name), channel=name, file=path, quantity=quantity)
        if quantity is not None:
            require(unit, quantity, channel=name, file=path)
    ppr = wheel = wrap = None
    if "wrap" in spec:
        if name != "tacho":
            raise ChannelMapError("wrap belongs to the tacho channel only", file=path, channel=name)
        wrap = number(spec["wrap"], "wrap", path, name, positive=True, limit="wrap")
    if name == "tacho":
        if "pulses_per_rev" not in spec or "wheel_diameter_m" not in spec:
            raise ChannelMapError("tacho needs pulses_per_rev and wheel_diameter_m", file=path, channel=name)
        ppr = number(
            spec["pulses_per_rev"], "pulses_per_rev", path, name, positive=True, limit="pulses_per_rev"
        )
        wheel = number(
            spec["wheel_diameter_m"], "wheel_diameter_m", path, name, positive=True, limit="wheel_diameter_m"
        )
    elif "pulses_per_rev" in spec or "wheel_diameter_m" in spec:
        raise ChannelMapError(
            "pulses_per_rev / wheel_diameter_m belong to the tacho channel only",
            file=path,
            channel=name,
        )
    time_column = spec.get("time")
    if time_column is not None:
        time_column = text(time_column, "time", path, name)
    offset = None
    if "clock_offset_s" in spec:
        offset = number(spec["clock_offset_s"], "clock_offset_s", path, name, limit="clock_offset_s")
    return ChannelSpec(
        name=name,
        column=column,
        unit=unit,
        group=optional_text(spec.get("group"), "group", path, name),
        topic=optional_text(spec.get("topic"), "topic", path, name),
        time_column=time_column,
        pulses_per_rev=ppr,
        wheel_diameter_m=wheel,
        wrap=wrap,
        clock_offset_s=offset,
    )


def _parse_run(table: dict[str, Any], path: str) -> RunInfo:
    check_keys(table, _RUN_KEYS, "[run]", path)
    direction = table.get("direction", "increasing")
    if direction not in ("increasing", "decreasing"):
        raise ChannelMapError(
            f"[run] direction must be 'increasing' or 'decreasing', found {show(direction)}", file=path
        )
    extra: dict[str, str] = {
        k: text_value(table[k], f"[run] {k}", path)
        for k in ("date", "vehicle", "operator", "notes")
        if k in table
    }
    return RunInfo(
        line=text_value(table.get("line", ""), "[run] line", path),
        track=text_value(table.get("track", ""), "[run] track", path),
        direction=direction,
        start_chainage_m=number(
            table.get("start_chainage_m", 0.0), "[run] start_chainage_m", path, limit="start_chainage_m"
        ),
        iws_offset_m=number(table.get("iws_offset_m", 0.0), "[run] iws_offset_m", path, limit="iws_offset_m"),
        extra=extra,
    )


def _column_ref(spec: Any, what: str, quantity: Quantity, path: str) -> ColumnRef:
    if not isinstance(spec, dict):
        raise ChannelMapError(
            f"[reference] {what} must be a table {{ column = ..., unit = ... }}, found {show(spec)}",
            file=path,
        )
    check_keys(spec, {"column", "unit"}, f"[reference] {what}", path)
    column = text(spec.get("column"), f"[reference] {what}.column", path)
    unit = lookup(
        text(spec.get("unit", "m" if quantity is Quantity.LENGTH else ""), "unit", path),
        channel=f"reference {what}",
        file=path,
        quantity=quantity,
    )
    require(unit, quantity, channel=f"reference {what}", file=path)
    return ColumnRef(column, unit)


def parse_reference_spec(table: dict[str, Any], path: str) -> ReferenceSpec | None:
    if not table:
        return None
    check_keys(table, _REFERENCE_KEYS, "[reference]", path)
    fmt = table.get("format", "csv")
    if fmt != "csv":
        raise ChannelMapError(
            f"[reference] format {show(fmt)} is not supported (supported: 'csv')", file=path
        )
    for key in ("chainage", "left", "right"):
        if key not in table:
            raise ChannelMapError(f"[reference] needs '{key}'", file=path)
    delimiter, decimal = delimiters(table, "[reference]", path)
    return ReferenceSpec(
        file=optional_text(table.get("file"), "[reference] file", path),
        format=fmt,
        chainage=_column_ref(table["chainage"], "chainage", Quantity.LENGTH, path),
        left=_column_ref(table["left"], "left", Quantity.LENGTH, path),
        right=_column_ref(table["right"], "right", Quantity.LENGTH, path),
        delimiter=delimiter,
        decimal=decimal,
        encoding=text_encoding(table, "[reference]", path),
    )


def parse_channel_map(text: str, path: str = "<channel map>") -> ChannelMap:
    """Parse and validate a channel map given as TOML text.

    Examples
    --------
    >>> m = parse_channel_map('[source]\\ntime = {column="t", unit="ms"}\\n'
    ...                       '[channels]\\nspeed = {column="V", unit="km/h"}')
    >>> m.channels["speed"].unit.to_si
    0.2777777777777778
    """
    if len(text) > MAX_MAP_BYTES:
        raise ChannelMapError(
            f"channel map is {len(text)} characters; the limit is {MAX_MAP_BYTES}", file=path
        )
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ChannelMapError(f"not valid TOML: {exc}", file=path) from None
    except RecursionError:
        raise ChannelMapError("not a channel map: arrays or tables nested too deeply", file=path) from None
    check_keys(doc, _TOP_KEYS, "the top level", path)
    source = table(doc, "source", path)
    check_keys(source, _SOURCE_KEYS, "[source]", path)
    fmt = source.get("format")
    if fmt is not None and (not isinstance(fmt, str) or fmt not in FORMATS):
        raise ChannelMapError(f"[source] format {show(fmt)} unknown (known: {', '.join(FORMATS)})", file=path)
    channels_table = table(doc, "channels", path, required=True)
    if not channels_table:
        raise ChannelMapError("[channels] maps no channel", file=path)
    if len(channels_table) > MAX_CHANNELS:
        raise ChannelMapError(
            f"[channels] maps {len(channels_table)} channels; the limit is {MAX_CHANNELS}", file=path
        )
    channels = {name: _parse_channel(name, spec, path) for name, spec in channels_table.items()}
    check_each_column_once(channels, path)
    delimiter, decimal = delimiters(source, "[source]", path)
    encoding = text_encoding(source, "[source]", path)
    strict_units = source.get("strict_units", False)
    if not isinstance(strict_units, bool):
        raise ChannelMapError(
            f"[source] strict_units must be true or false, found {strict_units!r}", file=path
        )
    skip_rows, units_row = _text_layout(source, fmt, path)
    return ChannelMap(
        path=path,
        text=text,
        format=fmt,
        time=_parse_time(source.get("time"), source.get("rate_hz"), path),
        channels=channels,
        run=_parse_run(table(doc, "run", path), path),
        reference=parse_reference_spec(table(doc, "reference", path), path),
        delimiter=delimiter,
        decimal=decimal,
        group=optional_text(source.get("group"), "[source] group", path),
        topic=optional_text(source.get("topic"), "[source] topic", path),
        encoding=encoding,
        strict_units=strict_units,
        skip_rows=skip_rows,
        units_row=units_row,
    )


#: a preamble longer than this is not a preamble (and Arrow would scan it per block)
MAX_SKIP_ROWS = 10_000


def _text_layout(source: dict[str, Any], fmt: str | None, path: str) -> tuple[int, bool]:
    """``[source] skip_rows`` (lines before the header) and ``units_row`` (a line
    of units under the header), for CSV only."""
    skip, units = source.get("skip_rows", 0), source.get("units_row", False)
    if isinstance(skip, bool) or not isinstance(skip, int) or not 0 <= skip <= MAX_SKIP_ROWS:
        raise ChannelMapError(
            f"[source] skip_rows must be a whole number of lines 0..{MAX_SKIP_ROWS}, found {show(skip)}",
            file=path,
        )
    if not isinstance(units, bool):
        raise ChannelMapError(f"[source] units_row must be true or false, found {show(units)}", file=path)
    if (skip or units) and fmt not in (None, "csv"):
        raise ChannelMapError(
            f"[source] skip_rows / units_row are for CSV files, not format = {show(fmt)}", file=path
        )
    return skip, units


def default_unit(name: str) -> Unit | None:
    """The unit a channel has when neither the map nor the file gives one."""
    quantity = CANONICAL.get(name)
    symbol = DEFAULT_UNIT.get(quantity) if quantity is not None else None
    return None if symbol is None else lookup(symbol, channel=name)


def load_channel_map(path: Path) -> ChannelMap:
    """Read and validate the channel map at ``path`` (a regular file of at most
    :data:`MAX_MAP_BYTES`, UTF-8 TOML)."""
    from ingest.files import regular_file

    size = regular_file(path, "channel map", ChannelMapError)
    if size > MAX_MAP_BYTES:
        raise ChannelMapError(
            f"channel map is {size} bytes; the limit is {MAX_MAP_BYTES} ({MAX_MAP_BYTES >> 10} KiB)",
            file=path,
        )
    try:
        with path.open("rb") as f:
            data = f.read(MAX_MAP_BYTES + 1)
    except OSError as exc:
        raise ChannelMapError(f"cannot read channel map: {exc.strerror}", file=path) from None
    if len(data) > MAX_MAP_BYTES:  # grew while we looked
        raise ChannelMapError(f"channel map is over the limit of {MAX_MAP_BYTES} bytes", file=path)
    if data.startswith(codecs.BOM_UTF8):  # a byte-order mark some Windows editors write
        data = data[len(codecs.BOM_UTF8) :]
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ChannelMapError(
            f"channel map is not UTF-8 text (byte 0x{data[exc.start]:02x} at offset {exc.start}); TOML is UTF-8",
            file=path,
        ) from None
    return parse_channel_map(text, str(path))
