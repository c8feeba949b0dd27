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

import numpy as np

from ingest.channel_map import ChannelMap, ChannelSpec
from ingest.channel_units import check_time_unit, resolve_unit, scale, unit_of
from ingest.readers.base import RawGroup, RawSource, delimiter_hint
from ingest.recording import MAIN_TABLE, Recording, Series, SourceInfo, Table
from ingest.time_base import SOURCE_TIME, clock_offset_ns, format_clock, rate_to_ns, shift, time_to_ns
from schemas.errors import ChannelMapError, InputFileError, excerpt_list


def _group_for(spec: ChannelSpec, raw: RawSource, cmap: ChannelMap) -> RawGroup:
    wanted = spec.group or spec.topic or cmap.group or cmap.topic
    if wanted is None:
        if len(raw.groups) == 1:
            return next(iter(raw.groups.values()))
        # the column decides: it must live in exactly one group
        holders = [g for g in raw.groups.values() if spec.column in g.columns]
        if len(holders) == 1:
            return holders[0]
        kind = "topic" if raw.format == "mcap" else "group"
        if holders:
            names = sorted(g.name for g in holders)
            raise ChannelMapError(
                f"column '{spec.column}' is in several {kind}s ({', '.join(names)}): say which with "
                f'{kind} = "{names[0]}" on the channel (or in [source])',
                file=cmap.path,
                channel=spec.name,
            )
        hint = next((h for h in (_closest(spec.column, g) for g in raw.groups.values()) if h), "")
        columns = excerpt_list(sorted({str(c) for g in raw.groups.values() for c in g.columns}), 20)
        raise InputFileError(
            f"mapped column '{spec.column}' not found in any {kind} ({', '.join(sorted(raw.groups))}){hint} "
            f"(found: {columns})",
            file=raw.path,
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
        hint = delimiter_hint(str(next(iter(group.columns))), "[source]")
        raise InputFileError(  # not the table the map describes: quote nothing of it
            f"mapped column '{column}' not found: the first line holds no delimiter "
            f"(not a delimited text file, or another [source] delimiter?){hint}",
            file=raw.path,
            channel=channel,
        )
    if column not in group.columns:
        found = excerpt_list(sorted(map(str, group.columns)), 20)
        where = f" in group '{group.name}'" if group.name else ""
        raise InputFileError(
            f"mapped column '{column}' not found{where}{_closest(column, group)} (found: {found})",
            file=raw.path,
            channel=channel,
        )
    return group.columns[column]


_UNIT_SUFFIX = re.compile(r"\s*(\[[^\]]*\]|\([^)]*\))\s*$")


def _bare(name: str) -> str:
    """A column name without a unit in brackets at its end and without a
    prefix (``IWS.Q1``, ``/iws/Q1``, ``Group:Q1``), in lower case."""
    return re.split(r"[./:\\]", _UNIT_SUFFIX.sub("", name).strip())[-1].strip().casefold()


def _closest(column: str, group: RawGroup) -> str:
    """A column that is the one asked for but for a unit in its name
    ("Q1 [kN]" for "Q1": a CSV header's unit is part of the column's name),
    a prefix ("IWS.Q1") or letter case: named, so that the map can be corrected."""
    want = column.strip().casefold()
    same = [str(c) for c in group.columns if _bare(str(c)) == want or str(c).strip().casefold() == want]
    if len(same) != 1:
        return ""
    return f"; the file has '{same[0]}': write column = \"{same[0]}\" in the map"


def _table_name(specs: list[ChannelSpec], group: RawGroup, time_column: str) -> str:
    if any(s.name in ("lat", "lon") for s in specs):
        return "gnss"
    base = group.name or time_column
    return re.sub(r"[^0-9a-zA-Z_]+", "_", base).strip("_").lower() or "table"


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
        check_time_unit(group, cmap.time.column, raw, cmap, warnings)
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
        return format_clock(group, raw, cmap), group.clock_source or f"{raw.format} clock"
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
        spec = resolve_unit(spec, group, raw, cmap, warnings)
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
            check_time_unit(group, own_time, raw, cmap, warnings)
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
        offset_ns = clock_offset_ns(specs, name, cmap)
        if offset_ns:
            # the table's times on the force clock; the file's own times kept beside them
            channels[SOURCE_TIME] = Series(SOURCE_TIME, time_ns, "ns", time_source, "ns", False)
            time_ns = shift(time_ns, offset_ns, name, raw)
            time_source = f"{time_source} - clock_offset_s {offset_ns / 1e9:.9g} (on the force clock)"
        for spec in specs:
            values = _column(group, spec.column, raw, spec.name)[rows]
            if not chunked:
                _check_not_empty(values, spec, raw)
            channels[spec.name] = Series(
                name=spec.name,
                values=scale(values, spec, raw, offsets.get(name, 0)),
                unit=unit_of(spec).si_symbol,
                source_column=spec.column,
                source_unit=unit_of(spec).symbol,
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
            time_ns, src = format_clock(group, raw, cmap), group.clock_source or f"{raw.format} clock"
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
