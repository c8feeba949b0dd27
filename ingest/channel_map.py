"""The channel map: a campaign's TOML description of its DAQ's files.

The map is validated completely before any data is read: unknown keys,
unknown units and units of the wrong kind are errors that name the map file
and the channel.  See DESIGN.md for the format.
"""

from __future__ import annotations

import difflib
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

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
}
_TIME_KEYS = {"column", "unit", "rate_hz"}
_CHANNEL_KEYS = {"column", "unit", "group", "topic", "time", "pulses_per_rev", "wheel_diameter_m"}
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
_REFERENCE_KEYS = {"file", "format", "chainage", "left", "right", "delimiter", "decimal"}
_TOP_KEYS = {"source", "channels", "run", "reference"}


@dataclass(frozen=True)
class TimeSpec:
    """Where a table's time comes from: a column in ``unit``, a fixed rate, or the
    format's own clock (both None)."""

    column: str | None = None
    unit: str = "s"
    rate_hz: float | None = None


@dataclass(frozen=True)
class ChannelSpec:
    """One mapped channel.  ``unit`` None: the map gives none, so the unit the
    file declares for the column is used (resolved by :mod:`ingest.assemble`),
    else the channel's default (pulses, deg)."""

    name: str
    column: str
    unit: Unit | None
    group: str | None = None  # TDMS group / MDF channel group
    topic: str | None = None  # MCAP topic
    time_column: str | None = None  # its own time column, same unit as the source time
    pulses_per_rev: float | None = None
    wheel_diameter_m: float | None = None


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
    # a unit the file declares that contradicts the map's: an error (True) or a warning
    strict_units: bool = False


def _table(doc: dict[str, Any], key: str, path: str, *, required: bool = False) -> dict[str, Any]:
    value = doc.get(key)
    if value is None:
        if required:
            raise ChannelMapError(f"missing [{key}] table", file=path)
        return {}
    if not isinstance(value, dict):
        raise ChannelMapError(f"'{key}' must be a table, found {type(value).__name__}", file=path)
    return value


def _check_keys(table: dict[str, Any], allowed: set[str], where: str, path: str) -> None:
    unknown = sorted(set(table) - allowed)
    if unknown:
        raise ChannelMapError(f"unknown key(s) {unknown} in {where} (allowed: {sorted(allowed)})", file=path)


def _str(value: Any, what: str, path: str, channel: str | None = None) -> str:
    if not isinstance(value, str) or not value:
        raise ChannelMapError(
            f"{what} must be a non-empty string, found {value!r}", file=path, channel=channel
        )
    return value


def _number(value: Any, what: str, path: str, channel: str | None = None, positive: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ChannelMapError(f"{what} must be a number, found {value!r}", file=path, channel=channel)
    if positive and not value > 0:
        raise ChannelMapError(f"{what} must be > 0, found {value!r}", file=path, channel=channel)
    return float(value)


def _parse_time(spec: Any, rate_hz: Any, path: str) -> TimeSpec:
    if spec is None:
        if rate_hz is not None:
            return TimeSpec(rate_hz=_number(rate_hz, "[source] rate_hz", path, positive=True))
        return TimeSpec()
    if not isinstance(spec, dict):
        raise ChannelMapError(f"[source] time must be a table, found {spec!r}", file=path)
    _check_keys(spec, _TIME_KEYS, "[source] time", path)
    if "rate_hz" in spec:
        return TimeSpec(rate_hz=_number(spec["rate_hz"], "[source] time.rate_hz", path, positive=True))
    column = _str(spec.get("column"), "[source] time.column", path)
    unit = lookup(spec.get("unit", "s"), channel="time", file=path)
    require(unit, Quantity.TIME, channel="time", file=path)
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
    _check_not_a_misspelt_canonical(name, path)
    if not isinstance(spec, dict):
        raise ChannelMapError(
            f'must be a table like {{ column = "X", unit = "kN" }}, found {spec!r}',
            file=path,
            channel=name,
        )
    unknown = sorted(set(spec) - _CHANNEL_KEYS)
    if unknown:
        raise ChannelMapError(
            f"unknown key(s) {unknown} (allowed: {sorted(_CHANNEL_KEYS)})", file=path, channel=name
        )
    column = _str(spec.get("column"), "column", path, name)
    quantity = CANONICAL.get(name)
    unit = None  # the file's, at assembly
    if "unit" in spec:
        unit = lookup(_str(spec["unit"], "unit", path, name), channel=name, file=path)
        if quantity is not None:
            require(unit, quantity, channel=name, file=path)
    ppr = wheel = None
    if name == "tacho":
        if "pulses_per_rev" not in spec or "wheel_diameter_m" not in spec:
            raise ChannelMapError("tacho needs pulses_per_rev and wheel_diameter_m", file=path, channel=name)
        ppr = _number(spec["pulses_per_rev"], "pulses_per_rev", path, name, positive=True)
        wheel = _number(spec["wheel_diameter_m"], "wheel_diameter_m", path, name, positive=True)
    elif "pulses_per_rev" in spec or "wheel_diameter_m" in spec:
        raise ChannelMapError(
            "pulses_per_rev / wheel_diameter_m belong to the tacho channel only",
            file=path,
            channel=name,
        )
    time_column = spec.get("time")
    if time_column is not None:
        time_column = _str(time_column, "time", path, name)
    return ChannelSpec(
        name=name,
        column=column,
        unit=unit,
        group=spec.get("group"),
        topic=spec.get("topic"),
        time_column=time_column,
        pulses_per_rev=ppr,
        wheel_diameter_m=wheel,
    )


def _parse_run(table: dict[str, Any], path: str) -> RunInfo:
    _check_keys(table, _RUN_KEYS, "[run]", path)
    direction = table.get("direction", "increasing")
    if direction not in ("increasing", "decreasing"):
        raise ChannelMapError(
            f"[run] direction must be 'increasing' or 'decreasing', found {direction!r}", file=path
        )
    extra: dict[str, str] = {k: str(table[k]) for k in ("date", "vehicle", "operator", "notes") if k in table}
    return RunInfo(
        line=str(table.get("line", "")),
        track=str(table.get("track", "")),
        direction=direction,
        start_chainage_m=_number(table.get("start_chainage_m", 0.0), "[run] start_chainage_m", path),
        iws_offset_m=_number(table.get("iws_offset_m", 0.0), "[run] iws_offset_m", path),
        extra=extra,
    )


def _column_ref(spec: Any, what: str, quantity: Quantity, path: str) -> ColumnRef:
    if not isinstance(spec, dict):
        raise ChannelMapError(f"[reference] {what} must be a table {{ column = ..., unit = ... }}", file=path)
    _check_keys(spec, {"column", "unit"}, f"[reference] {what}", path)
    column = _str(spec.get("column"), f"[reference] {what}.column", path)
    unit = lookup(
        _str(spec.get("unit", "m" if quantity is Quantity.LENGTH else ""), "unit", path),
        channel=f"reference {what}",
        file=path,
    )
    require(unit, quantity, channel=f"reference {what}", file=path)
    return ColumnRef(column, unit)


def parse_reference_spec(table: dict[str, Any], path: str) -> ReferenceSpec | None:
    if not table:
        return None
    _check_keys(table, _REFERENCE_KEYS, "[reference]", path)
    fmt = table.get("format", "csv")
    if fmt != "csv":
        raise ChannelMapError(f"[reference] format {fmt!r} is not supported (supported: 'csv')", file=path)
    for key in ("chainage", "left", "right"):
        if key not in table:
            raise ChannelMapError(f"[reference] needs '{key}'", file=path)
    return ReferenceSpec(
        file=table.get("file"),
        format=fmt,
        chainage=_column_ref(table["chainage"], "chainage", Quantity.LENGTH, path),
        left=_column_ref(table["left"], "left", Quantity.LENGTH, path),
        right=_column_ref(table["right"], "right", Quantity.LENGTH, path),
        delimiter=table.get("delimiter", ","),
        decimal=table.get("decimal", "."),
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
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ChannelMapError(f"not valid TOML: {exc}", file=path) from None
    _check_keys(doc, _TOP_KEYS, "the top level", path)
    source = _table(doc, "source", path)
    _check_keys(source, _SOURCE_KEYS, "[source]", path)
    fmt = source.get("format")
    if fmt is not None and fmt not in FORMATS:
        raise ChannelMapError(f"[source] format {fmt!r} unknown (known: {', '.join(FORMATS)})", file=path)
    channels_table = _table(doc, "channels", path, required=True)
    if not channels_table:
        raise ChannelMapError("[channels] maps no channel", file=path)
    channels = {name: _parse_channel(name, spec, path) for name, spec in channels_table.items()}
    delimiter = source.get("delimiter", ",")
    decimal = source.get("decimal", ".")
    if not isinstance(delimiter, str) or len(delimiter) != 1:
        raise ChannelMapError(f"[source] delimiter must be one character, found {delimiter!r}", file=path)
    if decimal not in (".", ","):
        raise ChannelMapError(f"[source] decimal must be '.' or ',', found {decimal!r}", file=path)
    if decimal == delimiter:
        raise ChannelMapError("[source] decimal and delimiter are the same character", file=path)
    encoding = source.get("encoding", "utf-8")
    try:
        import codecs

        codecs.lookup(encoding)
    except (LookupError, TypeError):
        raise ChannelMapError(
            f"[source] encoding {encoding!r} is not a known text encoding (e.g. 'utf-8', 'latin-1')",
            file=path,
        ) from None
    strict_units = source.get("strict_units", False)
    if not isinstance(strict_units, bool):
        raise ChannelMapError(
            f"[source] strict_units must be true or false, found {strict_units!r}", file=path
        )
    return ChannelMap(
        path=path,
        text=text,
        format=fmt,
        time=_parse_time(source.get("time"), source.get("rate_hz"), path),
        channels=channels,
        run=_parse_run(_table(doc, "run", path), path),
        reference=parse_reference_spec(_table(doc, "reference", path), path),
        delimiter=delimiter,
        decimal=decimal,
        group=source.get("group"),
        topic=source.get("topic"),
        encoding=encoding,
        strict_units=strict_units,
    )


def default_unit(name: str) -> Unit | None:
    """The unit a channel has when neither the map nor the file gives one."""
    quantity = CANONICAL.get(name)
    symbol = DEFAULT_UNIT.get(quantity) if quantity is not None else None
    return None if symbol is None else lookup(symbol, channel=name)


def load_channel_map(path: Path) -> ChannelMap:
    """Read and validate the channel map at ``path``."""
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise ChannelMapError(f"cannot read channel map: {exc.strerror}", file=path) from None
    return parse_channel_map(text, str(path))
