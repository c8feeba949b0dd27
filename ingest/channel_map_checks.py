"""The checks of single values of a channel map (:mod:`ingest.channel_map`):
a TOML table and its allowed keys, a string, a number within limits, a
delimiter, a channel name, one column per channel.  Each raises one
:class:`~schemas.errors.ChannelMapError` naming the map file, the key and,
where there is one, the channel.
"""

from __future__ import annotations

import codecs
import datetime
import math
from typing import TYPE_CHECKING, Any

from schemas.errors import ChannelMapError

if TYPE_CHECKING:
    from ingest.channel_map import ChannelSpec

# the widest values a real DAQ or line can have; beyond them a value is a typo
# or a unit mix-up (a diameter in mm, a chainage in the wrong unit) and the
# estimate would be nonsense, so the map is refused with the limit
LIMITS: dict[str, tuple[float, float]] = {
    "pulses_per_rev": (1.0, 1e6),
    "wheel_diameter_m": (0.1, 3.0),
    "wrap": (2.0, 2.0**64),
    "start_chainage_m": (-1e7, 1e7),  # 10 000 km
    "iws_offset_m": (-1000.0, 1000.0),  # a train length
    "rate_hz": (1e-6, 1e9),
    "clock_offset_s": (-1e10, 1e10),  # ~300 years: an epoch against a relative clock fits
}


def table(doc: dict[str, Any], key: str, path: str, *, required: bool = False) -> dict[str, Any]:
    value = doc.get(key)
    if value is None:
        if required:
            raise ChannelMapError(f"missing [{key}] table", file=path)
        return {}
    if not isinstance(value, dict):
        raise ChannelMapError(f"'{key}' must be a table, found {type(value).__name__}", file=path)
    return value


def check_keys(table: dict[str, Any], allowed: set[str], where: str, path: str) -> None:
    unknown = sorted(set(table) - allowed)
    if unknown:
        raise ChannelMapError(f"unknown key(s) {unknown} in {where} (allowed: {sorted(allowed)})", file=path)


def text(value: Any, what: str, path: str, channel: str | None = None) -> str:
    if not isinstance(value, str) or not value:
        raise ChannelMapError(
            f"{what} must be a non-empty string, found {show(value)}", file=path, channel=channel
        )
    return value


def optional_text(value: Any, what: str, path: str, channel: str | None = None) -> str | None:
    return None if value is None else text(value, what, path, channel)


def number(
    value: Any,
    what: str,
    path: str,
    channel: str | None = None,
    positive: bool = False,
    limit: str | None = None,
) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ChannelMapError(f"{what} must be a number, found {show(value)}", file=path, channel=channel)
    if not math.isfinite(value):
        raise ChannelMapError(f"{what} must be a finite number, found {value!r}", file=path, channel=channel)
    if positive and not value > 0:
        raise ChannelMapError(f"{what} must be > 0, found {value!r}", file=path, channel=channel)
    if limit is not None:
        lo, hi = LIMITS[limit]
        if not lo <= value <= hi:
            raise ChannelMapError(
                f"{what} = {value!r} is outside the plausible range {lo:g}..{hi:g}",
                file=path,
                channel=channel,
            )
    return float(value)


def show(value: Any) -> str:
    """A short repr of a map value for a message (a 20 MB string is not quoted whole)."""
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


def text_value(value: Any, what: str, path: str) -> str:
    """Free-text metadata ([run] line, track, ...): a string, or an integer / date written bare."""
    if isinstance(value, bool) or not isinstance(
        value, str | int | datetime.date | datetime.time | datetime.datetime
    ):
        raise ChannelMapError(f"{what} must be a string, found {show(value)}", file=path)
    return str(value)


def delimiters(table: dict[str, Any], where: str, path: str) -> tuple[str, str]:
    delimiter = table.get("delimiter", ",")
    decimal = table.get("decimal", ".")
    if decimal == "," and "delimiter" not in table:
        raise ChannelMapError(
            f'{where} decimal = "," needs a delimiter other than the default ","; '
            'set delimiter = ";" (or "\\t", the one the file uses)',
            file=path,
        )
    if not isinstance(delimiter, str) or len(delimiter) != 1 or delimiter in '\r\n"':
        raise ChannelMapError(
            f"{where} delimiter must be one character (not a quote or line break), found {show(delimiter)}",
            file=path,
        )
    if decimal not in (".", ","):
        raise ChannelMapError(f"{where} decimal must be '.' or ',', found {show(decimal)}", file=path)
    if decimal == delimiter:
        raise ChannelMapError(f"{where} decimal and delimiter are the same character", file=path)
    return delimiter, decimal


def text_encoding(table: dict[str, Any], where: str, path: str) -> str:
    """A text file's ``encoding`` (default utf-8), checked to be a known text codec."""
    encoding = table.get("encoding", "utf-8")
    try:
        codec = codecs.lookup(encoding)
        known = getattr(codec, "_is_text_encoding", True)  # rot13, base64...: str<->str or bytes<->bytes
    except (LookupError, TypeError):
        known = False
    if not known:
        raise ChannelMapError(
            f"{where} encoding {show(encoding)} is not a known text encoding (e.g. 'utf-8', 'latin-1')",
            file=path,
        ) from None
    return str(encoding)


MAX_NAME_CHARS = 128  # a channel name becomes a Parquet column and an MCAP field


def check_name(name: str, path: str) -> None:
    """A channel name is a column name: printable text of at most MAX_NAME_CHARS."""
    if not name or len(name) > MAX_NAME_CHARS or not name.isprintable():
        what = (
            "is empty"
            if not name
            else f"is {len(name)} characters (the limit is {MAX_NAME_CHARS})"
            if len(name) > MAX_NAME_CHARS
            else "holds a control or non-printable character"
        )
        raise ChannelMapError(
            f"channel name {show(name)} {what}: a name becomes a column of the run's tables",
            file=path,
        )


def check_each_column_once(channels: dict[str, ChannelSpec], path: str) -> None:
    """A column is read into one channel: the same column mapped twice is a
    copy-paste slip, and mapped a thousand times it would cost a thousand
    copies of it in memory and on disk."""
    seen: dict[tuple[str | None, str | None, str, str | None], str] = {}
    for spec in channels.values():
        key = (spec.group, spec.topic, spec.column, spec.time_column)
        if key in seen:
            raise ChannelMapError(
                f"channels '{seen[key]}' and '{spec.name}' both read column {show(spec.column)}: "
                "map each column once",
                file=path,
                channel=spec.name,
            )
        seen[key] = spec.name
