"""The canonical recording: tables of channels that share one time base.

A :class:`Table` validates itself on construction (1-D columns of equal
length, strictly increasing integer-nanosecond time), so that nothing
downstream has to check again.  A :class:`Recording` is the set of tables of
one run plus its metadata and provenance.
"""

from __future__ import annotations

import hashlib
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ingest.channel_map import RunInfo
from schemas.errors import InputFileError

MAIN_TABLE = "recording"


def time_back(before_ns: int, after_ns: int) -> str:
    """How far a timestamp goes back, in seconds, for a message (empty for a repeat)."""
    back = before_ns - after_ns
    return f" (back by {back / 1e9:.9g} s)" if back > 0 else ""


@dataclass(frozen=True)
class Series:
    """One channel: values (shape (n,)) in ``unit`` and where they came from."""

    name: str
    values: np.ndarray
    unit: str
    source_column: str
    source_unit: str
    canonical: bool


@dataclass(frozen=True)
class Table:
    """Channels sampled on one clock; ``time_ns`` is int64 ns since 1970-01-01
    (or since the start of a relative clock), >= 0, strictly increasing, shape (n,)."""

    name: str
    time_ns: np.ndarray
    channels: dict[str, Series]
    file: str = ""
    time_source: str = ""
    row_offset: int = 0  # index of row 0 in the whole source (chunked reading), for messages

    def __post_init__(self) -> None:
        t = self.time_ns
        if t.ndim != 1 or t.dtype != np.int64:
            raise InputFileError(f"table '{self.name}': time must be 1-D int64 ns", file=self.file)
        if t.size == 0:
            raise InputFileError(f"table '{self.name}' has no samples", file=self.file)
        if t[0] < 0:  # MCAP log times are unsigned: every stored time is >= 1970-01-01
            raise InputFileError(
                f"table '{self.name}': time {int(t[0])} ns at sample {self.row_offset} is before "
                "1970-01-01 (a negative relative time?); trackforce stores times from 1970 on",
                file=self.file,
                channel=self.time_source or None,
            )
        bad = np.flatnonzero(np.diff(t) <= 0)
        if bad.size:
            i = int(bad[0]) + 1
            kind = "duplicate" if t[i] == t[i - 1] else "non-monotonic"
            raise InputFileError(
                f"{kind} timestamp at sample {i + self.row_offset}: {t[i]} ns after {t[i - 1]} ns"
                f"{time_back(int(t[i - 1]), int(t[i]))}",
                file=self.file,
                channel=self.time_source or None,
            )
        for s in self.channels.values():
            if s.values.ndim != 1 or s.values.shape[0] != t.shape[0]:
                raise InputFileError(
                    f"has {s.values.shape[0]} samples, its time base has {t.shape[0]}",
                    file=self.file,
                    channel=s.name,
                )

    def __len__(self) -> int:
        return int(self.time_ns.shape[0])

    def nan_counts(self) -> dict[str, int]:
        return {
            name: int(np.isnan(s.values).sum()) if s.values.dtype.kind == "f" else 0
            for name, s in self.channels.items()
        }


@dataclass(frozen=True)
class SourceInfo:
    name: str
    size_bytes: int
    sha256: str

    @staticmethod
    def of(path: Path) -> SourceInfo:
        h = hashlib.sha256()
        with path.open("rb") as f:
            try:
                for block in iter(lambda: f.read(1 << 20), b""):
                    h.update(block)
            except OSError as exc:  # a read error names no file (EIO: /proc/self/mem, a bad disk)
                if exc.filename is not None or exc.errno is None:
                    raise
                raise OSError(exc.errno, os.strerror(exc.errno), str(path)) from None
        return SourceInfo(path.name, path.stat().st_size, h.hexdigest())

    def to_dict(self) -> dict[str, Any]:
        return {"name": self.name, "size_bytes": self.size_bytes, "sha256": self.sha256}


@dataclass(frozen=True)
class Recording:
    tables: dict[str, Table]
    run: RunInfo
    sources: list[SourceInfo]
    channel_map_text: str
    warnings: list[str] = field(default_factory=list)
    source_attributes: dict[str, Any] = field(default_factory=dict)

    @property
    def main(self) -> Table:
        return self.tables[MAIN_TABLE]
