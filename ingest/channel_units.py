"""A mapped channel's unit, settled, and its values in SI.

The map's unit is checked against the one the file declares (MDF4 channel
unit, TDMS ``unit_string``, a CSV header's ``[unit]``): a contradiction is a
warning, or an error with strict units; where the map gives none, the
file's is taken, else the channel's default.  :func:`scale` converts the
values through the unit table (:mod:`ingest.units`).
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from ingest.channel_map import CANONICAL, ChannelMap, ChannelSpec, default_unit
from ingest.readers.base import RawGroup, RawSource
from ingest.units import Unit, lookup, normalise, require
from schemas.errors import ChannelMapError, InputFileError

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


def resolve_unit(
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


def check_time_unit(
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


def unit_of(spec: ChannelSpec) -> Unit:
    """The unit of a spec :func:`resolve_unit` has settled."""
    if spec.unit is None:  # pragma: no cover - every spec is resolved before use
        raise ChannelMapError("unit not resolved", channel=spec.name)
    return spec.unit


def scale(values: np.ndarray, spec: ChannelSpec, raw: RawSource, first_sample: int = 0) -> np.ndarray:
    """``values`` in SI; ``first_sample``: the table's sample number of ``values[0]``
    (a chunk's position), so that an error names the sample of the whole source."""
    if values.dtype.kind not in "iuf":
        raise InputFileError("mapped column is not numeric", file=raw.path, channel=spec.name)
    if spec.name == "tacho" and values.dtype.kind in "iu":
        return values.astype(np.int64)
    unit = unit_of(spec)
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
