"""Several consecutive files of one run, joined chunk by chunk (:class:`FileJoin`):
time order checked across files, a repeated boundary sample dropped once, a
restarted tacho counter offset so that the count goes on rising."""

from __future__ import annotations

from dataclasses import replace
from typing import Any

import numpy as np

from ingest.recording import Recording, SourceInfo
from schemas.errors import InputFileError


class FileJoin:
    """Several consecutive files of one run, joined chunk by chunk: at each
    file's first chunk, every table's first time must come after the previous
    file's last (else refused, naming both files and times), except that a
    first sample equal to the previous file's last one, same time and same
    values (a DAQ that repeats the boundary sample in both files), is dropped
    once; the same time with other values is refused.  A ``tacho`` counter
    whose first value is below the previous file's last count (the DAQ
    restarted it) is offset by that count from then on, so the count goes on
    rising; a counter that continues is left as it is."""

    def __init__(self, sources: list[SourceInfo]) -> None:
        self.sources = sources
        self.part = 0
        self.tacho_offset = 0.0
        self.last_tacho: float | None = None
        self.last_rows: dict[str, dict[str, Any]] = {}  # table -> channel -> its last value so far
        self.deduplicated: list[str] = []  # what was dropped, for the ingest's warnings

    def add(self, rec: Recording, part: int, stats: dict[str, Any]) -> Recording:
        first_chunk = part != self.part
        if first_chunk:
            self.part = part
            self._restart_tacho(rec)
        tables = rec.tables
        if self.tacho_offset:
            tables = {
                name: _offset_tacho(t, self.tacho_offset) if "tacho" in t.channels else t
                for name, t in tables.items()
            }
        if first_chunk:
            tables = self._check_order(tables, stats)
        if tables is not rec.tables:
            rec = replace(rec, tables=tables)
        for name, t in tables.items():
            if len(t):
                self.last_rows[name] = {c: s.values[-1] for c, s in t.channels.items()}
            if "tacho" in t.channels:
                v = np.asarray(t.channels["tacho"].values, dtype=float)
                ok = v[np.isfinite(v)]
                if ok.size:
                    self.last_tacho = float(ok[-1])
        return rec

    def _check_order(self, tables: dict[str, Any], stats: dict[str, Any]) -> dict[str, Any]:
        prev, this = self.sources[self.part - 1], self.sources[self.part]
        out = dict(tables)
        for name, t in tables.items():
            st = stats.get(name)
            if st is None or not len(t.time_ns) or int(t.time_ns[0]) > st.end_ns:
                continue
            where = f"{this.name} starts at {_seconds(int(t.time_ns[0]))} but {prev.name} ends at {_seconds(st.end_ns)}"
            if int(t.time_ns[0]) == st.end_ns:
                last = self.last_rows.get(name, {})
                differ = [
                    c for c, s in t.channels.items() if c not in last or not _same_value(s.values[0], last[c])
                ]
                if differ:
                    raise InputFileError(
                        f"{this.name} starts with the sample at {_seconds(st.end_ns)} that {prev.name} ends with, "
                        f"but with other values ({', '.join(differ)}; table '{name}'): a repeated boundary sample "
                        "must repeat the values too",
                        file=this.name,
                        channel=t.channels[differ[0]].source_column or None,
                    )
                self.deduplicated.append(
                    f"{this.name}: its first sample (table '{name}', {_seconds(st.end_ns)}) repeats "
                    f"{prev.name}'s last, dropped once"
                )
                if len(t) == 1:
                    del out[name]
                    continue
                out[name] = replace(
                    t,
                    time_ns=t.time_ns[1:],
                    channels={c: replace(s, values=s.values[1:]) for c, s in t.channels.items()},
                    row_offset=t.row_offset + 1,
                )
                continue
            raise InputFileError(
                f"{where} (table '{name}'): the files of one run must follow each other in time, "
                "given in their order",
                file=this.name,
                channel=t.time_source or None,
            )
        return out

    def _restart_tacho(self, rec: Recording) -> None:
        if self.last_tacho is None:
            return
        for t in rec.tables.values():
            if "tacho" not in t.channels:
                continue
            v = np.asarray(t.channels["tacho"].values, dtype=float) + self.tacho_offset
            ok = v[np.isfinite(v)]
            if ok.size and ok[0] < self.last_tacho:
                self.tacho_offset += self.last_tacho
            return


def _same_value(a: Any, b: Any) -> bool:
    """Equal, a NaN (a dropout) equal to a NaN."""
    if a == b:
        return True
    try:
        return bool(np.isnan(a) and np.isnan(b))
    except TypeError:
        return False


def _seconds(ns: int) -> str:
    return f"{ns / 1e9:.6f} s"


def _offset_tacho(t: Any, offset: float) -> Any:
    s = t.channels["tacho"]
    values = s.values + (int(offset) if s.values.dtype.kind in "iu" else offset)
    return replace(t, channels=t.channels | {"tacho": replace(s, values=values)})
