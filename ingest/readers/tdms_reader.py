"""NI TDMS files (LabVIEW, NI DAQs), read with npTDMS.

Each TDMS group becomes a :class:`RawGroup`.  Channels of one group that
differ in length (a group that mixes rates) are split into one raw group per
length, named ``GROUP[n=LEN]``, so that nothing is cut or resampled.  A group
whose channels carry ``wf_increment`` gets a clock from ``wf_start_time`` /
``wf_start_offset`` / ``wf_increment`` (used when the map names no time
column).  Timestamp channels become exact int64 ns.  A truncated file (last
segment incomplete, which npTDMS reports and reads up to the end) is cut to
the samples every channel of a group has, and the cut is reported in the
run's warnings.
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np

from ingest.channel_map import ChannelMap
from ingest.readers.base import RawGroup, RawSource
from schemas.errors import InputFileError

name = "tdms"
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
    if isinstance(v, np.datetime64):
        return str(v.astype("datetime64[ns]"))
    if isinstance(v, np.generic):
        return v.item()
    if isinstance(v, int | float | str | bool) or v is None:
        return v
    return str(v)


def _clock_ns(props: dict[str, object], n: int) -> np.ndarray | None:
    """The waveform clock of a channel: start + offset + i * increment [ns]."""
    inc = props.get("wf_increment")
    if inc is None:
        return None
    inc_s = float(inc)  # type: ignore[arg-type]
    if not inc_s > 0:
        return None
    start = props.get("wf_start_time")
    start_ns = 0
    if isinstance(start, np.datetime64) and not np.isnat(start):
        start_ns = int(start.astype("datetime64[ns]").astype(np.int64))
    offset_ns = int(round(float(props.get("wf_start_offset", 0.0)) * 1e9))  # type: ignore[arg-type]
    inc_ns = inc_s * 1e9
    if abs(inc_ns - round(inc_ns)) < 1e-6:  # integer-ns step: exact integer arithmetic
        return start_ns + offset_ns + np.arange(n, dtype=np.int64) * int(round(inc_ns))
    return start_ns + offset_ns + np.rint(np.arange(n, dtype=np.float64) * inc_ns).astype(np.int64)


def _values(ch, path: Path) -> tuple[np.ndarray, str | None]:
    """Channel data as numpy; timestamps -> int64 ns (unit 'ns')."""
    data = ch[:]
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


def read(path: Path, cmap: ChannelMap) -> RawSource:
    from nptdms import TdmsFile

    if path.stat().st_size == 0:
        raise InputFileError("file is empty", file=path)
    log = logging.getLogger("nptdms")
    collect = _Collect()
    log.addHandler(collect)
    try:
        try:
            tdms = TdmsFile.read(path)
        except (ValueError, KeyError, IndexError, EOFError, OSError, UnicodeDecodeError, OverflowError, MemoryError) as exc:
            raise InputFileError(f"not a readable TDMS file: {type(exc).__name__}: {exc}", file=path) from None
        except Exception as exc:  # npTDMS raises bare Exceptions on bad tags / versions
            raise InputFileError(f"not a readable TDMS file: {exc}", file=path) from None
        truncated = any("less data than expected" in m or "not a multiple" in m for m in collect.messages)
        warnings = [f"npTDMS: {m}" for m in collect.messages]
        groups: dict[str, RawGroup] = {}
        for g in tdms.groups():
            chans = g.channels()
            if not chans:
                continue
            try:
                loaded = [(ch, *_values(ch, path)) for ch in chans]
            except (ValueError, TypeError, OSError) as exc:
                raise InputFileError(f"group '{g.name}': unreadable channel data: {exc}", file=path) from None
            lengths = {len(v) for _, v, _ in loaded}
            if truncated and len(lengths) > 1:
                n = min(lengths)
                warnings.append(
                    f"file truncated: group '{g.name}' kept {n} samples per channel (the length every channel has; "
                    + ", ".join(f"{ch.name}={len(v)}" for ch, v, _ in loaded)
                    + ")"
                )
                loaded = [(ch, v[:n], u) for ch, v, u in loaded]
                lengths = {n}
            by_len: dict[int, list] = {}
            for item in loaded:
                by_len.setdefault(len(item[1]), []).append(item)
            # the largest set keeps the group's own name; others are named by length
            ordered = sorted(by_len.items(), key=lambda kv: (-len(kv[1]), -kv[0]))
            for k, (n, items) in enumerate(ordered):
                gname = g.name if k == 0 else f"{g.name}[n={n}]"
                if n == 0:
                    if truncated:
                        warnings.append(f"file truncated: group '{g.name}' channels {[c.name for c, _, _ in items]} have no samples")
                    continue
                clock = None
                for ch, _, _ in items:
                    clock = _clock_ns(dict(ch.properties), n)
                    if clock is not None:
                        break
                groups[gname] = RawGroup(
                    name=gname,
                    columns={ch.name: v for ch, v, _ in items},
                    clock_ns=clock,
                    units={ch.name: str(ch.properties.get("unit_string", "")) for ch, _, _ in items},
                    time_unit={ch.name: u for ch, _, u in items if u},
                )
    finally:
        log.removeHandler(collect)
    if not groups:
        raise InputFileError("TDMS file holds no channel data" + (" (truncated)" if truncated else ""), file=path)
    attrs = {
        "tdms_properties": {k: _jsonable(v) for k, v in tdms.properties.items()},
        "tdms_groups": {g.name: {k: _jsonable(v) for k, v in g.properties.items()} for g in tdms.groups()},
    }
    return RawSource(path=path, format=name, groups=groups, warnings=warnings, attributes=attrs)
