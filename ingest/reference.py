"""The optical track-geometry reference: a distance-domain table of
longitudinal level, left and right rail, read from the TG system's export."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa

from ingest.channel_map import ReferenceSpec
from ingest.readers.base import read_text_table
from schemas.errors import InputFileError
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
    t = read_text_table(
        path,
        delimiter=spec.delimiter,
        decimal=spec.decimal,
        column_types={c: pa.float64() for c in cols},
        who=cols,
    )
    for col, who in cols.items():
        if col not in t.column_names:
            raise InputFileError(
                f"mapped column '{col}' not found (found: {', '.join(t.column_names)})",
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
