"""What a format reader hands back: raw, unscaled columns grouped as the file
groups them, plus the file's own clock where it has one."""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol

import numpy as np

from ingest.channel_map import ChannelMap


@dataclass
class RawGroup:
    """Columns that live together in the file (a CSV, a TDMS group, an MDF
    channel group, an MCAP topic).  ``clock_ns``: the format's own time of
    each row (MDF master channel, MCAP log time), int64, or None."""

    name: str
    columns: dict[str, np.ndarray]
    clock_ns: np.ndarray | None = None
    units: dict[str, str] = field(default_factory=dict)
    first_line: int = 0  # CSV: file line of row 0, so errors can name the line
    # columns the reader already turned into exact int64 ns (decimal time
    # strings, TDMS/MDF timestamps): their unit overrides [source] time.unit
    time_unit: dict[str, str] = field(default_factory=dict)
    # integer time columns with empty cells: True where the row has a time
    present: dict[str, np.ndarray] = field(default_factory=dict)
    # what ``clock_ns`` was built from, for run.json (None: "<format> clock")
    clock_source: str | None = None


@dataclass
class RawSource:
    path: Path
    format: str
    groups: dict[str, RawGroup]
    warnings: list[str] = field(default_factory=list)
    # file-level metadata worth keeping (TDMS root properties, MDF header,
    # MCAP metadata records); JSON-serialisable, lands in run.json
    attributes: dict[str, object] = field(default_factory=dict)


class Reader(Protocol):
    """What every module in :mod:`ingest.readers` provides."""

    name: str

    def detect(self, head: bytes, path: Path) -> bool:
        """True if ``head`` (the first 4 KiB) is this format."""
        ...

    def iter_read(
        self, path: Path, cmap: ChannelMap, chunk_rows: int | None = None
    ) -> Iterator[tuple[RawSource, float]]:
        """(chunk, fraction of the file done) pairs; chunks hold about
        ``chunk_rows`` rows of the largest group, one chunk if None.  Every
        chunk has the same groups and columns; raw groups' rows continue
        the previous chunk's."""
        ...

    def read(self, path: Path, cmap: ChannelMap) -> RawSource:
        """The whole file as one chunk."""
        ...


DEFAULT_CHUNK_ROWS = 1 << 19  # rows of the largest group per chunk (~4 MB per float column)


def concat_chunks(chunks: list[RawSource]) -> RawSource:
    """One RawSource from the chunks a reader's ``iter_read`` yielded."""
    if len(chunks) == 1:
        return chunks[0]
    first = chunks[0]
    groups: dict[str, RawGroup] = {}
    for name in dict.fromkeys(g for c in chunks for g in c.groups):
        parts = [c.groups[name] for c in chunks if name in c.groups]
        g0 = parts[0]
        cols = {k: np.concatenate([p.columns[k] for p in parts]) for k in g0.columns}
        clock = None if g0.clock_ns is None else np.concatenate([p.clock_ns for p in parts])  # type: ignore[misc]
        present = {k: np.concatenate([p.present[k] for p in parts]) for k in g0.present}
        groups[name] = RawGroup(
            name, cols, clock, dict(g0.units), g0.first_line, dict(g0.time_unit), present, g0.clock_source
        )
    warnings = list(dict.fromkeys(w for c in chunks for w in c.warnings))
    return RawSource(first.path, first.format, groups, warnings, dict(chunks[-1].attributes))
