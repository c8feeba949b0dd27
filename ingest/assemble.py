"""Raw columns + channel map -> canonical :class:`~ingest.recording.Recording`.

Format readers only deliver raw columns; this module, shared by all of them,
applies the channel map: finds each mapped column, builds each table's time
base in integer nanoseconds, converts mapped channels to SI through the unit
table, and keeps every unmapped column untouched.  Nothing is dropped and
nothing is resampled: channels with their own time column get their own
table.
"""

from __future__ import annotations

import re
from dataclasses import replace
from pathlib import Path

import numpy as np

from ingest.channel_map import CANONICAL, ChannelMap, ChannelSpec, default_unit
from ingest.readers.base import RawGroup, RawSource
from ingest.recording import MAIN_TABLE, Recording, Series, SourceInfo, Table
from ingest.units import NS_PER_UNIT, Unit, lookup, normalise, require
from schemas.errors import ChannelMapError, InputFileError, excerpt_list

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


# what files write for "no unit" (dimensionless, not set)
_NO_UNIT = {"", "-", "1", "none", "n/a", "na", "--", "?"}


def _declared(group: RawGroup, column: str) -> str | None:
    """The unit the file declares for ``column`` (MDF4 channel unit, TDMS
    ``unit_string``, a CSV header's ``[unit]``), None if it declares none."""
    u = str(group.units.get(column, "") or "").strip()
    return None if u.casefold() in _NO_UNIT else u


def _unit_conflict(declared: str, unit: Unit, what: str, column: str) -> str | None:
    """None if ``declared`` (the file's spelling) names ``unit``; else what differs."""
    file_unit = normalise(declared)
    if file_unit is not None and file_unit.symbol == unit.symbol:
        return None
    if file_unit is not None and file_unit.quantity is unit.quantity:
        ratio = max(file_unit.to_si, unit.to_si) / min(file_unit.to_si, unit.to_si)
        apart = f"{ratio:.4g}x apart"
    elif file_unit is not None:
        apart = f"a {file_unit.quantity.value}, not a {unit.quantity.value}"
    else:
        apart = "a unit trackforce's table does not know"
    return (
        f"the map says {what} '{unit.symbol}', the file declares '{declared}' for column '{column}' ({apart})"
    )


def _conflict(msg: str, cmap: ChannelMap, raw: RawSource, channel: str, warnings: list[str]) -> None:
    """A map unit the file contradicts: an error with strict units, else a warning."""
    if cmap.strict_units:
        raise InputFileError(
            f"{msg}; correct the map's unit, or leave it out to take the file's (strict units)",
            file=raw.path,
            channel=channel,
        )
    w = f"channel '{channel}': {msg}; the map's unit was used (--strict-units makes this an error)"
    if w not in warnings:
        warnings.append(w)


def _resolve_unit(
    spec: ChannelSpec, group: RawGroup, raw: RawSource, cmap: ChannelMap, warnings: list[str]
) -> ChannelSpec:
    """``spec`` with its unit settled: the map's (checked against the file's
    declaration), else the file's, else the channel's default."""
    declared = _declared(group, spec.column)
    if spec.unit is not None:
        if declared is not None:
            msg = _unit_conflict(declared, spec.unit, "unit", spec.column)
            if msg is not None:
                _conflict(msg, cmap, raw, spec.name, warnings)
        return spec
    if declared is None:
        unit = default_unit(spec.name)
        if unit is None:
            raise ChannelMapError(
                f"missing 'unit', and the file declares none for column '{spec.column}'",
                file=cmap.path,
                channel=spec.name,
            )
        return replace(spec, unit=unit)
    unit = normalise(declared)
    if unit is None:
        raise InputFileError(
            f"the map gives no unit and the file declares '{declared}' for column '{spec.column}', "
            "which trackforce's unit table does not know; set 'unit' in the map",
            file=raw.path,
            channel=spec.name,
        )
    quantity = CANONICAL.get(spec.name)
    if quantity is not None:
        require(unit, quantity, channel=spec.name, file=str(raw.path))
    return replace(spec, unit=unit)


def _check_time_unit(
    group: RawGroup, column: str, raw: RawSource, cmap: ChannelMap, warnings: list[str]
) -> None:
    """A time column whose declared unit contradicts the map's time unit."""
    if column in group.time_unit:  # the reader made it exact ns itself (timestamps, decimal text)
        return
    declared = _declared(group, column)
    if declared is None:
        return
    msg = _unit_conflict(declared, lookup(cmap.time.unit, channel="time"), "time unit", column)
    if msg is not None:
        _conflict(msg, cmap, raw, column, warnings)


def _group_for(spec: ChannelSpec, raw: RawSource, cmap: ChannelMap) -> RawGroup:
    wanted = spec.group or spec.topic or cmap.group or cmap.topic
    if wanted is None:
        if len(raw.groups) == 1:
            return next(iter(raw.groups.values()))
        # the column decides: it must live in exactly one group
        holders = [g for g in raw.groups.values() if spec.column in g.columns]
        if len(holders) == 1:
            return holders[0]
        where = "several groups" if holders else "no group"
        raise ChannelMapError(
            f"column '{spec.column}' is in {where} of {sorted(raw.groups)}; set group/topic",
            file=cmap.path,
            channel=spec.name,
        )
    if wanted not in raw.groups:
        cut = (
            " - the file is truncated and holds no sample of it"
            if any("truncated" in w for w in raw.warnings)
            else ""
        )
        raise InputFileError(
            f"group/topic '{wanted}' not found (found: {excerpt_list(sorted(raw.groups))}){cut}",
            file=raw.path,
            channel=spec.name,
        )
    return raw.groups[wanted]


def _column(group: RawGroup, column: str, raw: RawSource, channel: str) -> np.ndarray:
    if column not in group.columns and raw.format == "csv" and len(group.columns) == 1:
        raise InputFileError(  # not the table the map describes: quote nothing of it
            f"mapped column '{column}' not found: the first line holds no delimiter "
            "(not a delimited text file, or another [source] delimiter?)",
            file=raw.path,
            channel=channel,
        )
    if column not in group.columns:
        found = excerpt_list(sorted(map(str, group.columns)), 20)
        where = f" in group '{group.name}'" if group.name else ""
        raise InputFileError(
            f"mapped column '{column}' not found{where} (found: {found})",
            file=raw.path,
            channel=channel,
        )
    return group.columns[column]


def _table_name(specs: list[ChannelSpec], group: RawGroup, time_column: str) -> str:
    if any(s.name in ("lat", "lon") for s in specs):
        return "gnss"
    base = group.name or time_column
    return re.sub(r"[^0-9a-zA-Z_]+", "_", base).strip("_").lower() or "table"


def _unit(spec: ChannelSpec) -> Unit:
    """The unit of a spec :func:`_resolve_unit` has settled."""
    if spec.unit is None:  # pragma: no cover - every spec is resolved before use
        raise ChannelMapError("unit not resolved", channel=spec.name)
    return spec.unit


def _scale(values: np.ndarray, spec: ChannelSpec, raw: RawSource, first_sample: int = 0) -> np.ndarray:
    """``values`` in SI; ``first_sample``: the table's sample number of ``values[0]``
    (a chunk's position), so that an error names the sample of the whole source."""
    if values.dtype.kind not in "iuf":
        raise InputFileError("mapped column is not numeric", file=raw.path, channel=spec.name)
    if spec.name == "tacho" and values.dtype.kind in "iu":
        return values.astype(np.int64)
    unit = _unit(spec)
    if unit.to_si == 1.0:
        return values.astype(np.float64)
    # one pass: cast to float64 and scale (the same IEEE result as cast, then multiply)
    with np.errstate(over="ignore"):
        out = np.multiply(values, unit.to_si, dtype=np.float64)
    if unit.to_si > 1.0:
        inf = np.isinf(out)
        if inf.any():
            bad = np.flatnonzero(inf & np.isfinite(values))
            if bad.size:
                i = int(bad[0])
                raise InputFileError(
                    f"sample {first_sample + i}: {values[i].item()!r} {unit.symbol} "
                    f"overflows float64 in {unit.si_symbol}",
                    file=raw.path,
                    channel=spec.name,
                )
    return out


def _check_not_empty(values: np.ndarray, spec: ChannelSpec, raw: RawSource) -> None:
    if values.dtype.kind == "f" and values.size and np.isnan(values).all():
        raise InputFileError(
            f"column '{spec.column}' is empty: all {values.size} samples are NaN",
            file=raw.path,
            channel=spec.name,
        )


def _main_time(
    group: RawGroup, raw: RawSource, cmap: ChannelMap, warnings: list[str]
) -> tuple[np.ndarray, str]:
    n = len(next(iter(group.columns.values()))) if group.columns else 0
    if cmap.time.column:
        col = _column(group, cmap.time.column, raw, "time")
        _check_time_unit(group, cmap.time.column, raw, cmap, warnings)
        present = group.present.get(cmap.time.column)
        if present is not None and not present.all():
            i = int(np.flatnonzero(~present)[0])
            where = f"line {group.first_line + i}" if group.first_line else f"sample {i}"
            raise InputFileError(f"{where}: empty time cell", file=raw.path, channel=cmap.time.column)
        unit = group.time_unit.get(cmap.time.column, cmap.time.unit)
        return time_to_ns(col, unit, file=raw.path, column=cmap.time.column), cmap.time.column
    if cmap.time.rate_hz:
        return rate_to_ns(n, cmap.time.rate_hz), f"rate {cmap.time.rate_hz:g} Hz"
    if group.clock_ns is not None:
        return _format_clock(group, raw, cmap), group.clock_source or f"{raw.format} clock"
    if cmap.time.clock_unit is not None:
        raise ChannelMapError(
            f'time = {{ unit = "{cmap.time.clock_unit}" }} asks for the file\'s own clock, but '
            f"{raw.format} group '{group.name or raw.path.name}' has none: name the time column "
            f'(time = {{ column = "...", unit = "{cmap.time.clock_unit}" }}) or give rate_hz',
            file=cmap.path,
        )
    raise ChannelMapError(
        f"no time base for group '{group.name or raw.path.name}': set [source] time",
        file=cmap.path,
    )


_CLOCK_NAME = {"mdf4": "master channel", "mcap": "message log time", "tdms": "waveform clock"}


def _format_clock(group: RawGroup, raw: RawSource, cmap: ChannelMap) -> np.ndarray:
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


def _clock_offset_ns(specs: list[ChannelSpec], table: str, cmap: ChannelMap) -> int:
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


def _shift(time_ns: np.ndarray, offset_ns: int, table: str, raw: RawSource) -> np.ndarray:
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


def assemble(
    raw: RawSource,
    cmap: ChannelMap,
    *,
    chunked: bool = False,
    row_offsets: dict[str, int] | None = None,
) -> Recording:
    """Apply ``cmap`` to ``raw``; see the module docstring.

    ``chunked``: ``raw`` is one chunk of a bigger source, so a group or a
    table may be absent or empty in it, and whole-source checks (a channel
    entirely NaN) are left to the caller; ``row_offsets`` [table -> row] put
    the chunk's position into error messages.
    """
    offsets = row_offsets or {}
    warnings = list(raw.warnings)
    # (group name, own time column or None) -> specs
    buckets: dict[tuple[str, str | None], list[ChannelSpec]] = {}
    groups: dict[str, RawGroup] = {}
    absent: set[str] = set()
    for spec in cmap.channels.values():
        wanted = spec.group or spec.topic or cmap.group or cmap.topic
        if chunked and wanted is not None and wanted not in raw.groups:
            absent.add(wanted)  # nothing of that group in this chunk
            buckets.setdefault((wanted, spec.time_column), []).append(spec)
            continue
        group = _group_for(spec, raw, cmap)
        _column(group, spec.column, raw, spec.name)
        spec = _resolve_unit(spec, group, raw, cmap, warnings)
        groups[group.name] = group
        buckets.setdefault((group.name, spec.time_column), []).append(spec)

    main_keys = [k for k in buckets if k[1] is None]
    if not main_keys:
        raise ChannelMapError(
            "every channel has its own time column; map at least one on the main time",
            file=cmap.path,
        )
    forces_key = next(
        (k for k in main_keys if any(s.name.startswith("Q_") for s in buckets[k])), main_keys[0]
    )

    tables: dict[str, Table] = {}
    used: dict[str, set[str]] = {}  # group -> columns consumed
    home_of_group: dict[str, str] = {}  # group -> table on that group's main clock
    for key, specs in buckets.items():
        gname, own_time = key
        if gname in absent:
            continue
        group = groups[gname]
        used.setdefault(gname, set()).update(s.column for s in specs)
        if own_time is None:
            time_ns, time_source = _main_time(group, raw, cmap, warnings)
            rows: slice | np.ndarray = slice(None)
            if cmap.time.column:
                used[gname].add(cmap.time.column)
            name = MAIN_TABLE if key == forces_key else _table_name(specs, group, gname)
            home_of_group.setdefault(gname, name)
        else:
            tcol = _column(group, own_time, raw, specs[0].name)
            _check_time_unit(group, own_time, raw, cmap, warnings)
            used[gname].add(own_time)
            if tcol.dtype.kind == "f":
                rows = np.flatnonzero(~np.isnan(tcol))  # rows without a time cell are not samples
                tcol = tcol[rows]
            elif own_time in group.present:
                rows = np.flatnonzero(group.present[own_time])
                tcol = tcol[rows]
            else:
                rows = slice(None)
            unit = group.time_unit.get(own_time, cmap.time.unit)
            time_ns = time_to_ns(tcol, unit, file=raw.path, column=own_time)
            time_source = own_time
            name = _table_name(specs, group, own_time)
        if chunked and len(time_ns) == 0:
            continue
        channels: dict[str, Series] = {}
        offset_ns = _clock_offset_ns(specs, name, cmap)
        if offset_ns:
            # the table's times on the force clock; the file's own times kept beside them
            channels[SOURCE_TIME] = Series(SOURCE_TIME, time_ns, "ns", time_source, "ns", False)
            time_ns = _shift(time_ns, offset_ns, name, raw)
            time_source = f"{time_source} - clock_offset_s {offset_ns / 1e9:.9g} (on the force clock)"
        for spec in specs:
            values = _column(group, spec.column, raw, spec.name)[rows]
            if not chunked:
                _check_not_empty(values, spec, raw)
            channels[spec.name] = Series(
                name=spec.name,
                values=_scale(values, spec, raw, offsets.get(name, 0)),
                unit=_unit(spec).si_symbol,
                source_column=spec.column,
                source_unit=_unit(spec).symbol,
                canonical=True,
            )
        if name in tables:
            raise ChannelMapError(f"two channel sets would both be stored as table '{name}'", file=cmap.path)
        tables[name] = Table(
            name,
            time_ns,
            channels,
            file=str(raw.path),
            time_source=time_source,
            row_offset=offsets.get(name, 0),
        )

    # every unmapped column is kept, untouched, beside the mapped channels that
    # share its group's main clock; a group with no mapped channel gets its own table
    for gname, group in raw.groups.items():
        rest = [c for c in group.columns if c not in used.get(gname, set()) and c != cmap.time.column]
        if not rest:
            continue
        extra = {
            col: Series(
                col,
                group.columns[col],
                group.units.get(col, ""),
                col,
                group.units.get(col, ""),
                False,
            )
            for col in rest
        }
        home = tables.get(home_of_group.get(gname, ""))
        if home is not None:
            for col in [c for c in extra if c in home.channels]:  # a mapped channel's name: kept renamed
                kept = f"{col}.unmapped"
                while kept in home.channels or kept in extra:
                    kept += "_"
                extra[kept] = replace(extra.pop(col), name=kept)
                w = (
                    f"column '{col}' of group '{gname or raw.path.name}' has the name of a mapped "
                    f"channel (or of {SOURCE_TIME}): kept as '{kept}'"
                )
                if w not in warnings:
                    warnings.append(w)
            merged = {**home.channels, **extra}
            tables[home.name] = Table(
                home.name,
                home.time_ns,
                merged,
                file=home.file,
                time_source=home.time_source,
                row_offset=home.row_offset,
            )
            continue
        if gname in home_of_group:
            continue  # its home table has no row in this chunk
        tname = re.sub(r"[^0-9a-zA-Z_]+", "_", gname).strip("_").lower() or "extra"
        while tname in tables:
            tname += "_extra"
        if cmap.time.column and cmap.time.column in group.columns:
            unit = group.time_unit.get(cmap.time.column, cmap.time.unit)
            time_ns = time_to_ns(
                group.columns[cmap.time.column], unit, file=raw.path, column=cmap.time.column
            )
            src = cmap.time.column
        elif group.clock_ns is not None:
            time_ns, src = _format_clock(group, raw, cmap), group.clock_source or f"{raw.format} clock"
        else:
            time_ns = np.arange(len(group.columns[rest[0]]), dtype=np.int64)
            src = "sample index (no time base in the file)"
            warnings.append(f"group '{gname}' has no time base: stored against its sample index")
        if chunked and len(time_ns) == 0:
            continue
        tables[tname] = Table(
            tname,
            time_ns,
            extra,
            file=str(raw.path),
            time_source=src,
            row_offset=offsets.get(tname, 0),
        )
    return Recording(
        tables=tables,
        run=cmap.run,
        sources=[] if chunked else [SourceInfo.of(raw.path)],  # sha256 once per file, by the caller
        channel_map_text=cmap.text,
        warnings=warnings,
        source_attributes=dict(raw.attributes),
    )
