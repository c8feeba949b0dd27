"""Arrow schemas of every Parquet table trackforce writes (version 1).

Every field carries its unit in field metadata (``unit``); files carry run
metadata and provenance in schema metadata under the ``trackforce.*`` keys.
"""

from __future__ import annotations

import json
from typing import Any

import pyarrow as pa

SCHEMA_VERSION = "1"

META_RUN = b"trackforce.run"
META_PROVENANCE = b"trackforce.provenance"
META_CHANNEL_MAP = b"trackforce.channel_map"
META_VERSION = b"trackforce.schema_version"
META_TABLE = b"trackforce.table"


def field(name: str, type_: pa.DataType, unit: str, nullable: bool = True, **extra: str) -> pa.Field:
    """An Arrow field whose metadata holds its unit (and any extra strings)."""
    meta = {"unit": unit, **extra}
    return pa.field(
        name, type_, nullable=nullable, metadata={k.encode(): v.encode() for k, v in meta.items()}
    )


def unit_of(f: pa.Field) -> str:
    return (f.metadata or {}).get(b"unit", b"").decode()


# canonical channels: Arrow type and SI unit
CANONICAL_FIELDS: dict[str, pa.Field] = {
    "time_ns": field("time_ns", pa.int64(), "ns", nullable=False),
    "Q_fR": field("Q_fR", pa.float64(), "N"),
    "Q_fL": field("Q_fL", pa.float64(), "N"),
    "Q_rR": field("Q_rR", pa.float64(), "N"),
    "Q_rL": field("Q_rL", pa.float64(), "N"),
    "speed": field("speed", pa.float64(), "m/s"),
    "tacho": field("tacho", pa.int64(), "pulses"),
    "odometer": field("odometer", pa.float64(), "m"),
    "lat": field("lat", pa.float64(), "deg"),
    "lon": field("lon", pa.float64(), "deg"),
}

REFERENCE_SCHEMA = pa.schema(
    [
        field("chainage_m", pa.float64(), "m", nullable=False),
        field("left_mm", pa.float64(), "mm"),
        field("right_mm", pa.float64(), "mm"),
    ]
)

PROFILE_SCHEMA = pa.schema(
    [
        field("chainage_m", pa.float64(), "m", nullable=False),
        field("time_ns", pa.int64(), "ns"),
        field("speed_mps", pa.float64(), "m/s"),
        field(
            "valid",
            pa.bool_(),
            "",
            description="False where the estimate is masked (standstill, low speed, gaps)",
        ),
        field(
            "estimate_mm", pa.float64(), "mm", description="estimated mean longitudinal level, band-passed"
        ),
        field(
            "reference_mm",
            pa.float64(),
            "mm",
            description="optical TG mean of left and right, same band-pass",
        ),
        field("residual_mm", pa.float64(), "mm", description="|reference| - |estimate| (METHOD.md)"),
        field(
            "masked_estimate_mm",
            pa.float64(),
            "mm",
            description="the estimator's level where valid is False (NaN elsewhere): not an estimate "
            "of the track, only where candidate defects hidden by the mask are looked for",
        ),
    ]
)


def schema_metadata(
    *,
    table: str,
    run: dict[str, Any],
    provenance: list[dict[str, Any]],
    channel_map: str | None = None,
) -> dict[bytes, bytes]:
    meta = {
        META_VERSION: SCHEMA_VERSION.encode(),
        META_TABLE: table.encode(),
        META_RUN: json.dumps(run, sort_keys=True).encode(),
        META_PROVENANCE: json.dumps(provenance).encode(),
    }
    if channel_map is not None:
        meta[META_CHANNEL_MAP] = channel_map.encode()
    return meta


def read_json_meta(schema: pa.Schema, key: bytes) -> Any:
    raw = (schema.metadata or {}).get(key)
    return json.loads(raw) if raw else None
