"""Time bases in integer nanoseconds: a time column in its unit, a fixed
rate, a format's own clock (MDF4 master channel, MCAP log time, TDMS
waveform clock), and the ``clock_offset_s`` that puts another clock's table
onto the force clock."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ingest.channel_map import ChannelMap, ChannelSpec
from ingest.readers.base import RawGroup, RawSource
from ingest.recording import MAIN_TABLE
from ingest.units import NS_PER_UNIT, lookup
from schemas.errors import ChannelMapError, InputFileError

_INT64_MAX = float(np.iinfo(np.int64).max)


def time_to_ns(values: np.ndarray, unit: str, *, file: Path | str, column: str) -> np.ndarray:
    """Time column in ``unit`` -> int64 ns, shape (n,).

    Integers and datetime64 convert exactly; floats are rounded to the
    nearest ns (exact for relative times up to ~10^6 s; readers parse
    decimal time strings exactly before they get here).
    """
    factor = NS_PER_UNIT[unit]
    if values.dtype.kind == "M":
        out = values.astype("datetime64[ns]").astype(np.int64)
        if np.isnat(values).any():
            i = int(np.flatnonzero(np.isnat(values))[0])
            raise InputFileError(f"empty timestamp at sample {i}", file=file, channel=column)
        return out
    if values.dtype.kind in "iu":
        v = values.astype(np.int64)
        if (
            factor != 1
            and v.size
            and max(abs(int(v.max())), abs(int(v.min()))) > np.iinfo(np.int64).max // factor
        ):
            raise InputFileError(f"time values overflow int64 ns in unit '{unit}'", file=file, channel=column)
        return v * factor
    if values.dtype.kind != "f":
        raise InputFileError(f"time column is not numeric (found {values.dtype})", file=file, channel=column)
    bad = ~np.isfinite(values)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise InputFileError(f"empty or non-finite time cell at sample {i}", file=file, channel=column)
    scaled = values.astype(np.float64) * factor
    if scaled.size and np.abs(scaled).max() >= _INT64_MAX:
        raise InputFileError(f"time values overflow int64 ns in unit '{unit}'", file=file, channel=column)
    return np.rint(scaled).astype(np.int64)


def rate_to_ns(n: int, rate_hz: float) -> np.ndarray:
    return np.rint(np.arange(n, dtype=np.float64) * (1e9 / rate_hz)).astype(np.int64)


_CLOCK_NAME = {"mdf4": "master channel", "mcap": "message log time", "tdms": "waveform clock"}


def format_clock(group: RawGroup, raw: RawSource, cmap: ChannelMap) -> np.ndarray:
    """The group's own clock [ns]; the unit the map gives for it must be the one the file states."""
    said, states = cmap.time.clock_unit, group.clock_unit
    if said is not None and states is not None:
        try:
            states_sym = lookup(states, channel="time").symbol
        except ChannelMapError:
            states_sym = states
        if states_sym != said:
            what = _CLOCK_NAME.get(raw.format, "clock")
            raise ChannelMapError(
                f'time = {{ unit = "{said}" }} contradicts the file: the {raw.format} {what} of group '
                f"'{group.name or raw.path.name}' is in {states!r}; write unit = \"{states_sym}\" or leave the unit out",
                file=cmap.path,
                channel="time",
            )
    assert group.clock_ns is not None
    return group.clock_ns


SOURCE_TIME = "source_time_ns"  # a table's own times, where clock_offset_s moved it onto the force clock


def clock_offset_ns(specs: list[ChannelSpec], table: str, cmap: ChannelMap) -> int:
    """The ``clock_offset_s`` of one table's channels [ns], 0 if none gives it.

    The offset belongs to a clock, so every mapped channel of the table must
    give the same one; the force table's clock is the reference and takes none."""
    given = {s.name: s.clock_offset_s for s in specs}
    values = {v for v in given.values() if v is not None}
    if not values:
        return 0
    if table == MAIN_TABLE:
        name = next(n for n, v in given.items() if v is not None)
        raise ChannelMapError(
            "clock_offset_s is for a channel on another clock than the forces (another group, "
            "topic or time column); this one is on the force clock itself",
            file=cmap.path,
            channel=name,
        )
    if len(values) > 1 or None in given.values():
        said = ", ".join(f"{n} {'none' if v is None else f'{v:g} s'}" for n, v in given.items())
        raise ChannelMapError(
            f"the channels of table '{table}' share one clock but give different clock_offset_s "
            f"({said}): give the same on each",
            file=cmap.path,
        )
    return int(round(values.pop() * 1e9))


def shift(time_ns: np.ndarray, offset_ns: int, table: str, raw: RawSource) -> np.ndarray:
    """``time_ns - offset_ns``, refused where it would leave int64 ns or go before 1970."""
    t = time_ns.astype(np.int64)
    if t.size:
        lo, hi = int(t.min()) - offset_ns, int(t.max()) - offset_ns
        if lo < 0 or hi > np.iinfo(np.int64).max:
            raise InputFileError(
                f"table '{table}': clock_offset_s {offset_ns / 1e9:.9g} puts its times at "
                f"{lo / 1e9:.6g}..{hi / 1e9:.6g} s, outside 1970..2262 (the offset's sign? it is "
                "this clock minus the force clock)",
                file=raw.path,
            )
    return t - offset_ns
