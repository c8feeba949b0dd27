"""NI TDMS files (LabVIEW, NI DAQs), read with npTDMS.

Each TDMS group becomes a :class:`RawGroup`.  Channels of one group that
differ in length (a group that mixes rates) are split into one raw group per
length, named ``GROUP[n=LEN]``, so that nothing is cut or resampled.  A group
whose channels carry ``wf_increment`` gets a clock from ``wf_start_time`` /
``wf_start_offset`` / ``wf_increment`` (used when the map names no time
column).  Timestamp channels become exact int64 ns.  A truncated file (last
segment incomplete, which npTDMS reports and reads up to the end) is damaged:
a loss (refused unless best effort), which keeps the samples every channel of
a group that has any holds; channels the cut left empty (a single-segment file
holds its channels one after the other) are lost, and said so.
"""

from __future__ import annotations

import logging
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from ingest.channel_map import ChannelMap
from ingest.readers.base import RawGroup, RawSource
from schemas.errors import InputFileError

name = "tdms"
retypes = False  # column types come from the file, never inferred
MAGIC = b"TDSm"


def detect(head: bytes, path: Path) -> bool:
    return head[:4] == MAGIC


class _Collect(logging.Handler):
    def __init__(self) -> None:
        super().__init__(logging.WARNING)
        self.messages: list[str] = []

    def emit(self, record: logging.LogRecord) -> None:
        self.messages.append(record.getMessage())


def _jsonable(v: object) -> object:
    if hasattr(v, "as_datetime64"):
        v = v.as_datetime64("ns")  # type: ignore[union-attr]
    if isinstance(v, np.datetime64):
        return str(v.astype("datetime64[ns]"))
    if isinstance(v, np.generic):
        return v.item()
    if isinstance(v, int | float | str | bool) or v is None:
        return v
    return str(v)


_TDMS_EPOCH_S = 2_082_844_800  # 1904-01-01 -> 1970-01-01
# int64 ns holds 1677-09-21 .. 2262-04-11; a whole second short of either end
_NS_LIMIT_S = 9_223_372_035
_NS_LIMIT = 2**63 - 1


def _tick_to_ns(ts: Any, *, since_1904: bool = False) -> int:
    """One TDMS timestamp (seconds since 1904 + 2^-64 s fraction) -> ns, rounded:
    Unix ns, or ns since 1904-01-01 (``since_1904``: a relative time).  A Python
    int: the caller checks that it fits int64."""
    secs = int(ts.seconds) - (0 if since_1904 else _TDMS_EPOCH_S)
    return secs * 1_000_000_000 + ((int(ts.second_fractions) * 10**9 + 2**63) >> 64)


def _ticks_to_ns(arr: Any, *, file: Path, channel: str) -> np.ndarray:
    """A TimestampArray -> int64 Unix ns, rounded to the nearest ns (npTDMS's
    own as_datetime64 truncates: a microsecond stamp comes back as ...999 ns).
    A stamp int64 ns cannot hold (after 2262, before 1677) is refused."""
    secs = np.asarray(arr["seconds"], dtype=np.int64) - _TDMS_EPOCH_S
    if secs.size:
        out_of_range = (secs > _NS_LIMIT_S) | (secs < -_NS_LIMIT_S)
        if out_of_range.any():
            i = int(np.flatnonzero(out_of_range)[0])
            raise InputFileError(
                f"timestamp at sample {i} is {int(secs[i]) / 31_556_952 + 1970:.0f}: outside "
                "1677..2262, the range of int64 nanoseconds",
                file=file,
                channel=channel,
            )
    frac53 = (np.asarray(arr["second_fractions"], dtype=np.uint64) >> np.uint64(11)).astype(np.float64)
    return secs * 1_000_000_000 + np.rint(frac53 * (1e9 / 2.0**53)).astype(np.int64)


def _stamp_ns(value: object, *, since_1904: bool = False) -> int | None:
    """A timestamp property (TdmsTimestamp or datetime64) -> ns, None if it is none."""
    if hasattr(value, "second_fractions"):
        return _tick_to_ns(value, since_1904=since_1904)
    if isinstance(value, np.datetime64) and not np.isnat(value):
        ns = int(value.astype("datetime64[ns]").astype(np.int64))
        return ns + _TDMS_EPOCH_S * 10**9 if since_1904 else ns
    return None


def _iso(ns: int) -> str:
    return str(np.datetime64(ns, "ns"))


def _truthy(value: object) -> bool:
    if isinstance(value, str):
        return value.strip().lower() in ("true", "1", "yes")
    return bool(value) if isinstance(value, bool | int | np.bool_ | np.integer) else False


def _clock_ns(
    props: dict[str, object], n: int, outer: list[dict[str, object]], *, file: Path, channel: str
) -> tuple[np.ndarray, str] | None:
    """The waveform clock of a channel [ns] and what it was built from.

    Absolute waveform: ``wf_start_time + wf_start_offset + i * wf_increment``.
    A relative waveform (LabVIEW's ``NI_ExpIsRelativeTime = True`` or
    ``wf_time_pref = "relative"``, or a ``wf_start_time`` before 1970, which
    is how LabVIEW stores a relative t0: seconds after 1904-01-01) counts
    from the experiment's start, ``NI_ExpStartTimeStamp`` (looked up on the
    channel, then its group, then the file), where the file has one; from
    0 ns otherwise.  ``outer``: the group's and the file's properties.
    """
    inc = props.get("wf_increment")
    if inc is None:
        return None
    try:
        inc_s = float(inc)  # type: ignore[arg-type]
        offset_s = float(props.get("wf_start_offset", 0.0))  # type: ignore[arg-type]
    except (TypeError, ValueError):
        return None
    if not inc_s > 0 or not np.isfinite(inc_s) or not np.isfinite(offset_s):
        return None
    start = props.get("wf_start_time")
    start_abs = _stamp_ns(start)
    flagged = _truthy(props.get("NI_ExpIsRelativeTime")) or (
        str(props.get("wf_time_pref", "")).strip().lower() == "relative"
    )
    if start_abs is not None and start_abs >= 0 and not flagged:
        start_ns = start_abs
        how = "wf_start_time + wf_start_offset + i * wf_increment"
    elif start_abs is None and not flagged:
        start_ns = 0
        how = "wf_start_offset + i * wf_increment (no wf_start_time)"
    else:
        rel_ns = _stamp_ns(start, since_1904=True) or 0
        why = (
            "NI_ExpIsRelativeTime"
            if _truthy(props.get("NI_ExpIsRelativeTime"))
            else "wf_time_pref = relative"
            if flagged
            else "wf_start_time before 1970"
        )
        exp = next(
            (
                ns
                for ns in (_stamp_ns(p.get("NI_ExpStartTimeStamp")) for p in (props, *outer))
                if ns is not None and ns >= 0
            ),
            None,
        )
        if exp is not None:
            start_ns = exp + rel_ns
            how = f"relative waveform ({why}) from NI_ExpStartTimeStamp {_iso(exp)}"
        else:
            start_ns = rel_ns
            how = f"relative waveform ({why}), the file has no NI_ExpStartTimeStamp: time from 0"
    offset_ns = int(round(offset_s * 1e9))
    inc_ns = inc_s * 1e9
    first = start_ns + offset_ns
    last = first + (n - 1) * inc_ns
    if not (-_NS_LIMIT <= first and last <= _NS_LIMIT):
        raise InputFileError(
            f"waveform clock ({how}) runs outside 1677..2262, the range of int64 nanoseconds",
            file=file,
            channel=channel,
        )
    what = f"tdms clock: {how} (channel '{channel}')"
    if abs(inc_ns - round(inc_ns)) < 1e-6:  # integer-ns step: exact integer arithmetic
        return first + np.arange(n, dtype=np.int64) * int(round(inc_ns)), what
    return first + np.rint(np.arange(n, dtype=np.float64) * inc_ns).astype(np.int64), what


def _convert(data: Any, ch: Any, path: Path) -> tuple[np.ndarray, str | None]:
    """Channel data as numpy; timestamps -> int64 ns (unit 'ns')."""
    if hasattr(data, "as_datetime64"):  # npTDMS TimestampArray (raw_timestamps=True)
        return _ticks_to_ns(data, file=path, channel=ch.name), "ns"
    if isinstance(data, np.ndarray) and data.dtype.kind == "M":
        return data.astype("datetime64[ns]").astype(np.int64), "ns"
    data = np.asarray(data)
    if data.dtype.kind in "US":
        return data.astype(str).astype(object), None
    if data.dtype.kind == "O":
        return np.asarray([str(x) for x in data], dtype=object), None
    if data.dtype.kind == "c":
        raise InputFileError("complex-valued channel is not supported", file=path, channel=ch.name)
    if data.dtype.kind == "b":
        return data.astype(np.int8), None
    return data, None


def iter_read(
    path: Path, cmap: ChannelMap, chunk_rows: int | None = None
) -> Iterator[tuple[RawSource, float]]:
    """Yield (chunk, fraction done): every raw group's rows in ``K`` aligned
    slices (one slice if ``chunk_rows`` is None).  The file's data is held in
    its native dtypes (its own size); conversions happen per slice."""
    from nptdms import TdmsFile

    if path.stat().st_size == 0:
        raise InputFileError("file is empty", file=path)
    log = logging.getLogger("nptdms")
    collect = _Collect()
    log.addHandler(collect)
    # npTDMS prints its warnings to stderr itself; they land in run.json instead
    from nptdms.log import log_manager

    console_level = log_manager.console_handler.level
    log_manager.console_handler.setLevel(logging.CRITICAL + 1)
    try:
        try:
            # read(), not open(): npTDMS's streaming reader re-reads a whole
            # segment per read_data() call, and DAQs write few, huge segments;
            # the file's own data (native dtypes) fits, the chunks below are views
            tdms = TdmsFile.read(path, raw_timestamps=True)  # 2^-64 s ticks, not datetime64[us]
        except (
            ValueError,
            KeyError,
            IndexError,
            EOFError,
            OSError,
            UnicodeDecodeError,
            OverflowError,
            MemoryError,
        ) as exc:
            raise InputFileError(
                f"not a readable TDMS file: {type(exc).__name__}: {exc}", file=path
            ) from None
        except Exception as exc:  # npTDMS raises bare Exceptions on bad tags / versions
            raise InputFileError(f"not a readable TDMS file: {exc}", file=path) from None
        truncated = any("less data than expected" in m or "not a multiple" in m for m in collect.messages)
        warnings = [f"npTDMS: {m}" for m in collect.messages]
        losses: list[str] = []
        lost: dict[str, list[str]] = {}
        plans = _plan(tdms, truncated, losses, lost, path)
        if not plans:
            raise InputFileError(
                "TDMS file holds no channel data" + (" (truncated)" if truncated else ""), file=path
            )
        attrs = {
            "tdms_properties": {k: _jsonable(v) for k, v in tdms.properties.items()},
            "tdms_groups": {
                g.name: {k: _jsonable(v) for k, v in g.properties.items()} for g in tdms.groups()
            },
        }
        biggest = max(n for _, _, n, _ in plans)
        k_chunks = 1 if chunk_rows is None else max(1, -(-biggest // chunk_rows))
        for k in range(k_chunks):
            groups: dict[str, RawGroup] = {}
            for gname, chans, n, clock in plans:
                a, b = n * k // k_chunks, n * (k + 1) // k_chunks
                cols: dict[str, np.ndarray] = {}
                tunits: dict[str, str] = {}
                for ch in chans:
                    try:
                        data = ch[:][a:b]
                    except Exception as exc:  # noqa: BLE001 - npTDMS has no error hierarchy
                        raise InputFileError(
                            f"group '{gname}': samples {a}..{b} unreadable (damaged file?): {type(exc).__name__}: {exc}",
                            file=path,
                            channel=ch.name,
                        ) from None
                    values, unit = _convert(data, ch, path)
                    if len(values) != b - a:
                        raise InputFileError(
                            f"group '{gname}': read {len(values)} of samples {a}..{b} (damaged file?)",
                            file=path,
                            channel=ch.name,
                        )
                    cols[ch.name] = values
                    if unit:
                        tunits[ch.name] = unit
                groups[gname] = RawGroup(
                    name=gname,
                    columns=cols,
                    clock_ns=None if clock is None else clock[0][a:b],
                    clock_source=None if clock is None else clock[1],
                    clock_unit=None if clock is None else "s",  # wf_increment is in seconds
                    units={ch.name: str(ch.properties.get("unit_string", "")) for ch in chans},
                    time_unit=tunits,
                )
            yield (
                RawSource(
                    path=path,
                    format=name,
                    groups=groups,
                    warnings=warnings,
                    attributes=attrs,
                    losses=losses,
                    lost=lost,
                ),
                (k + 1) / k_chunks,
            )
    finally:
        log.removeHandler(collect)
        log_manager.console_handler.setLevel(console_level)


def _seconds(chans: list, n: int) -> str:
    """``n`` samples of a group as seconds, where its channels carry ``wf_increment``."""
    for ch in chans:
        try:
            inc = float(ch.properties.get("wf_increment", "nan"))
        except (TypeError, ValueError):
            continue
        if np.isfinite(inc) and inc > 0:
            return f" ({n * inc:.3f} s)"
    return ""


def _truncated_group(g: Any, chans: list, losses: list[str], lost: dict[str, list[str]]) -> int:
    """The samples per channel a group of a truncated file keeps: the length every
    channel that has any holds.  Channels with none (a single-segment file is laid
    out channel after channel: a cut leaves the last ones empty) are lost entirely;
    what is lost is said in ``losses`` (group, channels, samples and seconds)."""
    lengths = {ch.name: len(ch) for ch in chans}
    held = [ch for ch in chans if len(ch) > 0]
    gone = [ch.name for ch in chans if len(ch) == 0]
    if not held:
        lost[g.name] = gone
        losses.append(
            f"file truncated: group '{g.name}' has no sample before the cut (lost: {', '.join(gone)})"
        )
        return 0
    cut, longest = min(len(ch) for ch in held), max(lengths.values())
    if gone or cut < longest:
        lost[g.name] = gone
        short = [f"{n}={k}" for n, k in lengths.items() if 0 < k < longest]
        losses.append(
            f"file truncated: group '{g.name}' kept {cut} samples per channel{_seconds(chans, cut)} of the "
            f"{longest}{_seconds(chans, longest)} its longest channel holds"
            + (f"; cut short: {', '.join(short)}" if short else "")
            + (f"; lost entirely: {', '.join(gone)}" if gone else "")
        )
    return cut


def _plan(
    tdms: Any, truncated: bool, losses: list[str], lost: dict[str, list[str]], path: Path
) -> list[tuple[str, list, int, tuple[np.ndarray, str] | None]]:
    """(raw group name, channels, rows, (clock, what it is) or None) for every raw group;
    of a truncated file, the samples every channel with any has (:func:`_truncated_group`)."""
    plans = []
    for g in tdms.groups():
        outer = [dict(g.properties), dict(tdms.properties)]
        chans = g.channels()
        if not chans:
            continue
        by_len: dict[int, list] = {}
        if truncated:
            cut = _truncated_group(g, chans, losses, lost)
            by_len = {cut: [ch for ch in chans if len(ch) > 0]} if cut else {}
        else:
            for ch in chans:
                by_len.setdefault(len(ch), []).append(ch)
        # the largest set keeps the group's own name; others are named by length
        ordered = sorted(by_len.items(), key=lambda kv: (-len(kv[1]), -kv[0]))
        for k, (n, items) in enumerate(ordered):
            gname = g.name if k == 0 else f"{g.name}[n={n}]"
            if n == 0:
                continue
            clock = None
            for ch in items:
                clock = _clock_ns(dict(ch.properties), n, outer, file=path, channel=ch.name)
                if clock is not None:
                    break
            plans.append((gname, items, n, clock))
    return plans


def read(path: Path, cmap: ChannelMap) -> RawSource:
    """The whole file as one RawSource."""
    return next(iter_read(path, cmap, None))[0]
