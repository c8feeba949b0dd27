"""The optical track-geometry reference: a distance-domain table of
longitudinal level, left and right rail, read from the TG system's export."""

from __future__ import annotations

import difflib
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa

from ingest.channel_map import ReferenceSpec
from ingest.readers.base import delimiter_hint, read_text_table
from schemas.errors import InputFileError, excerpt_list
from schemas.tables import REFERENCE_SCHEMA, schema_metadata


@dataclass(frozen=True)
class Reference:
    """chainage_m, left_mm, right_mm: shape (n,); chainage strictly monotonic."""

    chainage_m: np.ndarray
    left_mm: np.ndarray
    right_mm: np.ndarray
    file: str = ""

    def __post_init__(self) -> None:
        c = self.chainage_m
        if c.size < 2:
            raise InputFileError("reference has fewer than 2 rows", file=self.file)
        if np.isnan(c).any():
            i = int(np.flatnonzero(np.isnan(c))[0])
            raise InputFileError(f"empty chainage at row {i}", file=self.file, channel="chainage")
        d = np.diff(c)
        sign = 1.0 if d[0] > 0 else -1.0
        bad = np.flatnonzero(d * sign <= 0)
        if bad.size:
            i = int(bad[0]) + 1
            raise InputFileError(
                f"chainage not strictly monotonic at data row {i + 1}: {float(c[i]):.3f} m after {float(c[i - 1]):.3f} m",
                file=self.file,
                channel="chainage",
            )

    def to_arrow(self, run: dict[str, Any], provenance: list[dict[str, Any]]) -> pa.Table:
        meta = schema_metadata(table="reference", run=run, provenance=provenance)
        return pa.Table.from_arrays(
            [pa.array(self.chainage_m), pa.array(self.left_mm), pa.array(self.right_mm)],
            schema=REFERENCE_SCHEMA.with_metadata(meta),
        )


def read_reference(path: Path, spec: ReferenceSpec) -> Reference:
    """Read the reference file described by ``spec`` (csv)."""
    cols = {spec.chainage.column: "chainage", spec.left.column: "left", spec.right.column: "right"}
    try:
        t = read_text_table(
            path,
            delimiter=spec.delimiter,
            decimal=spec.decimal,
            column_types={c: pa.float64() for c in cols},
            who=cols,
            encoding=spec.encoding,
            where="[reference]",
        )
    except OSError as exc:  # Arrow's read errors name no file (/proc/self/mem: EIO)
        if exc.filename is not None or exc.errno is None:
            raise
        raise OSError(exc.errno, os.strerror(exc.errno), str(path)) from None
    for col, who in cols.items():
        if col not in t.column_names and len(t.column_names) == 1:
            # one column: the first line holds no delimiter, so this is not the
            # table the map describes; nothing of it is quoted (it may be any file)
            raise InputFileError(
                f"mapped column '{col}' not found: the first line holds no {spec.delimiter!r} "
                "(not a delimited text file, or another delimiter?)"
                f"{delimiter_hint(t.column_names[0], '[reference]')}",
                file=path,
                channel=f"reference {who}",
            )
        if col not in t.column_names:
            # the reference may be named by a map someone else wrote: of its first
            # line only the names close to the one asked for are quoted, not the line
            close = difflib.get_close_matches(col, t.column_names, n=3, cutoff=0.5)
            close += [c for c in t.column_names if c.casefold() == col.casefold() and c not in close]
            hint = f"closest: {excerpt_list(close)}" if close else "none is close to it"
            raise InputFileError(
                f"mapped column '{col}' not found among the first line's {len(t.column_names)} "
                f"columns ({hint})",
                file=path,
                channel=f"reference {who}",
            )

    def get(ref: Any, to: float) -> np.ndarray:
        return t.column(ref.column).to_numpy().astype(np.float64) * (ref.unit.to_si * to)

    return Reference(
        chainage_m=get(spec.chainage, 1.0),
        left_mm=get(spec.left, 1e3),
        right_mm=get(spec.right, 1e3),
        file=str(path),
    )


@dataclass(frozen=True)
class Overlap:
    """How much of the recording's chainage span the reference covers."""

    recording_m: tuple[float, float]  # chainage span of the recording [m], low to high
    reference_m: tuple[float, float]
    overlap_m: float
    odometry: str  # what the span was measured from

    @property
    def fraction(self) -> float:
        length = self.recording_m[1] - self.recording_m[0]
        return min(1.0, self.overlap_m / length) if length > 0 else 0.0

    def describe(self) -> str:
        lo, hi = self.recording_m
        rlo, rhi = self.reference_m
        return (
            f"the reference ({rlo:.1f}..{rhi:.1f} m) overlaps {self.overlap_m:.1f} m of the recording's "
            f"{hi - lo:.1f} m ({lo:.1f}..{hi:.1f} m by {self.odometry}): {100 * self.fraction:.1f} %"
        )

    def to_dict(self) -> dict[str, Any]:
        return {
            "recording_chainage_m": list(self.recording_m),
            "overlap_m": self.overlap_m,
            "overlap_fraction": self.fraction,
            "odometry": self.odometry,
        }


def travelled_m(
    columns: dict[str, np.ndarray], time_ns: np.ndarray, tacho: tuple[float, float] | None
) -> tuple[float, str] | None:
    """Distance the recording covers [m], roughly (for the overlap check
    only; the estimate's odometry is :mod:`estimator.odometry`): from the
    tacho's count span, the odometer's span, or the integral of speed."""
    if "tacho" in columns and tacho is not None:
        c = columns["tacho"].astype(np.float64)
        if np.isfinite(c).any():
            ppr, wheel_m = tacho
            return float(np.nanmax(c) - np.nanmin(c)) * np.pi * wheel_m / ppr, "tacho"
    if "odometer" in columns:
        d = columns["odometer"].astype(np.float64)
        if np.isfinite(d).any():
            return float(np.nanmax(d) - np.nanmin(d)), "odometer"
    if "speed" in columns:
        v = np.nan_to_num(columns["speed"].astype(np.float64), nan=0.0)
        t = (time_ns - time_ns[0]) / 1e9
        return float(np.sum(0.5 * (v[1:] + v[:-1]) * np.diff(t))), "speed"
    return None


def overlap(reference: Reference, start_m: float, direction: str, travelled: tuple[float, str]) -> Overlap:
    """The recording's chainage span (``start_m`` +/- the distance travelled) against the reference's."""
    d, how = travelled
    end = start_m + d if direction == "increasing" else start_m - d
    lo, hi = min(start_m, end), max(start_m, end)
    rlo, rhi = float(np.min(reference.chainage_m)), float(np.max(reference.chainage_m))
    return Overlap((lo, hi), (rlo, rhi), max(0.0, min(hi, rhi) - max(lo, rlo)), how)
