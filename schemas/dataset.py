"""Arrow schemas of the asset-management dataset (``trackforce export``), version 2.

The dataset is Hive-partitioned ``DATASET/<table>/line=/track=/date=/*.parquet``
with five tables: ``profiles``, ``sections``, ``defects``, ``unassessed``,
``runs``.  The
partition keys live in the folder names (DuckDB: ``hive_partitioning=true``,
Polars: ``hive_partitioning=True``), not in the files.  Every field carries
its unit in field metadata; a masked or missing value is a NULL, never NaN.

Change a table only by adding nullable columns at the end, or bump
:data:`DATASET_VERSION` (written in every file's schema metadata under
``trackforce.dataset_version``).

Version 2 (from 1): the ``unassessed`` table (the masked stretches of each
run, with their reason); ``sections.status`` and
``sections.unassessed_reasons``; ``defects.status`` and
``defects.mask_reason`` (a defect in or against a masked stretch is listed,
flagged, instead of dropped); five ``runs`` columns that count them.  A
version-1 dataset cannot say "not assessed" and is not appended to.
"""

from __future__ import annotations

import pyarrow as pa

from schemas.tables import field

DATASET_VERSION = "3"  # 3: the runs' calibration columns; 2: unassessed and the status columns
META_DATASET_VERSION = b"trackforce.dataset_version"
PARTITION_KEYS = ("line", "track", "date")
TABLES = ("profiles", "sections", "defects", "unassessed", "runs")

#: per fixed section (estimator.sections.Sections.to_arrow), before the run columns
SECTION_FIELDS: list[pa.Field] = [
    field("chainage_start_m", pa.float64(), "m", nullable=False, description="a multiple of length_m"),
    field("chainage_end_m", pa.float64(), "m", nullable=False),
    field(
        "coverage_pct",
        pa.float64(),
        "%",
        nullable=False,
        description="share of the grid with a valid estimate",
    ),
    field(
        "sd_mm",
        pa.float64(),
        "mm",
        description="standard deviation of the estimated level (NULL below min coverage)",
    ),
    field("max_abs_mm", pa.float64(), "mm", description="max |estimated level| (NULL below min coverage)"),
    field("mean_speed_kmh", pa.float64(), "km/h"),
    field("speed_band", pa.string(), "", description="speed band of the limit table used for the class"),
    field(
        "quality_class",
        pa.string(),
        "",
        description="from sd_mm and the limit table (NULL below min coverage)",
    ),
    field("reference_coverage_pct", pa.float64(), "%"),
    field("reference_sd_mm", pa.float64(), "mm", description="the same from the optical reference"),
    field("reference_max_abs_mm", pa.float64(), "mm"),
    field("reference_quality_class", pa.string(), ""),
    field("band", pa.string(), "", description="EN 13848-1 wavelength band of the level"),
    field(
        "status",
        pa.string(),
        "",
        nullable=False,
        description="assessed (coverage 100 %) | partly_assessed (graded on the assessed part) | "
        "not_graded (below min coverage: no SD, no class)",
    ),
    field(
        "unassessed_reasons",
        pa.string(),
        "",
        description="why part of it is not assessed, comma-separated: low_speed, run_edge, gap "
        "(the unassessed table) and outside_run (the run does not cover it all); NULL: fully assessed",
    ),
]

#: per isolated defect (estimator.defects.Defects.to_arrow), before the run columns
DEFECT_FIELDS: list[pa.Field] = [
    field("chainage_m", pa.float64(), "m", nullable=False, description="chainage of the peak"),
    field(
        "chainage_start_m",
        pa.float64(),
        "m",
        nullable=False,
        description="where |level - mean| first reaches the threshold",
    ),
    field("chainage_end_m", pa.float64(), "m", nullable=False),
    field("length_m", pa.float64(), "m", nullable=False),
    field("amplitude_mm", pa.float64(), "mm", nullable=False, description="mean-to-peak amplitude, >= 0"),
    field("peak_mm", pa.float64(), "mm", nullable=False, description="signed mean-to-peak value (dip < 0)"),
    field("speed_kmh", pa.float64(), "km/h", description="measured train speed at the peak"),
    field("speed_band", pa.string(), "", nullable=False),
    field(
        "severity",
        pa.string(),
        "",
        nullable=False,
        description="below_alert | alert | intervention | immediate_action",
    ),
    field("band", pa.string(), "", nullable=False),
    field(
        "status",
        pa.string(),
        "",
        nullable=False,
        description="confirmed (all in valid estimate) | unconfirmed (runs into a masked stretch: "
        "amplitude a lower bound) | masked (peak in a masked stretch, from the estimator's unvalidated "
        "level there: a candidate to check)",
    ),
    field(
        "mask_reason",
        pa.string(),
        "",
        description="reason of the masked stretch it lies in or against (NULL when confirmed)",
    ),
]

#: per masked stretch of a run (estimator.unassessed.Unassessed.to_arrow), before the run columns
UNASSESSED_FIELDS: list[pa.Field] = [
    field("chainage_start_m", pa.float64(), "m", nullable=False, description="first masked grid point"),
    field(
        "chainage_end_m",
        pa.float64(),
        "m",
        nullable=False,
        description="last masked grid point + one grid step (the stretch is [start, end))",
    ),
    field("length_m", pa.float64(), "m", nullable=False),
    field(
        "reason",
        pa.string(),
        "",
        nullable=False,
        description="low_speed (a stop or crawl) | run_edge (the run's first or last stretch) | "
        "gap (a dropout in the recording, the model's settling after it, the band-pass's reach)",
    ),
    field("min_speed_kmh", pa.float64(), "km/h", description="lowest measured speed in the stretch"),
    field(
        "searched_pct",
        pa.float64(),
        "%",
        nullable=False,
        description="share of the stretch searched for candidate defects (status masked) in the "
        "estimator's unvalidated level; 0: not searched (no such level kept, e.g. streaming)",
    ),
]

#: columns every exported table starts with
RUN_KEY_FIELDS: list[pa.Field] = [
    field("run_id", pa.string(), "", nullable=False),
]

PROFILE_FIELDS: list[pa.Field] = [
    field("chainage_m", pa.float64(), "m", nullable=False),
    field("estimate_mm", pa.float64(), "mm", description="estimated level in `band` (NULL where masked)"),
    field("reference_mm", pa.float64(), "mm", description="optical reference level, same band"),
    field("residual_mm", pa.float64(), "mm", description="|reference| - |estimate|"),
    field("valid", pa.bool_(), "", nullable=False),
    field("speed_kmh", pa.float64(), "km/h"),
    field("lat", pa.float64(), "deg"),
    field("lon", pa.float64(), "deg"),
    field("band", pa.string(), "", nullable=False),
]

RUN_FIELDS: list[pa.Field] = [
    field("campaign", pa.string(), "", nullable=False, description="the exported campaign's id"),
    field(
        "direction", pa.string(), "", nullable=False, description="of travel; chainage is the same both ways"
    ),
    field("chainage_min_m", pa.float64(), "m"),
    field("chainage_max_m", pa.float64(), "m"),
    field("band", pa.string(), ""),
    field("model", pa.string(), ""),
    field("params_source", pa.string(), ""),
    field("speed_kmh_mean", pa.float64(), "km/h"),
    field("length_m", pa.float64(), "m"),
    field("masked_share", pa.float64(), ""),
    field("r", pa.float64(), ""),
    field("r2", pa.float64(), ""),
    field("rmse_mm", pa.float64(), "mm"),
    field("mean_abs_residual_mm", pa.float64(), "mm"),
    field("lag_m", pa.float64(), "m"),
    field("n_sections", pa.int64(), ""),
    field("n_defects", pa.int64(), ""),
    field(
        "limits_example", pa.bool_(), "", description="true: severities from trackforce's EXAMPLE limit table"
    ),
    field("limits_source", pa.string(), ""),
    field("trackforce_version", pa.string(), ""),
    field("exported_at", pa.string(), "", description="UTC, ISO 8601"),
    field("run_json", pa.string(), "", description="the run's run.json"),
    field("provenance_json", pa.string(), "", description="every step's provenance"),
    field("metrics_json", pa.string(), "", description="metrics.json where the run was reported"),
    field("n_defects_unconfirmed", pa.int64(), "", description="of n_defects, status unconfirmed"),
    field("n_defects_masked", pa.int64(), "", description="of n_defects, status masked"),
    field("n_unassessed", pa.int64(), "", description="masked stretches (rows of unassessed)"),
    field("unassessed_m", pa.float64(), "m", description="their total length"),
    field("n_sections_not_graded", pa.int64(), "", description="sections with status not_graded"),
    field(
        "calibration_run",
        pa.bool_(),
        "",
        description="true: the parameters were fitted on this run (its figures are in-sample)",
    ),
    field("calibrated_kmh_min", pa.float64(), "km/h", description="the speeds the calibration fitted D1 at"),
    field("calibrated_kmh_max", pa.float64(), "km/h"),
    field(
        "outside_calibration_share",
        pa.float64(),
        "",
        description="of the assessed profile, outside calibrated_kmh_min..max (NULL: not known)",
    ),
    field(
        "calibration_notes",
        pa.string(),
        "",
        description="that share, the estimate's and calibrate's warnings",
    ),
]


def table_schema(table: str) -> pa.Schema:
    """The Arrow schema of one exported table's files (without partition keys)."""
    body = {
        "profiles": PROFILE_FIELDS,
        "sections": SECTION_FIELDS,
        "defects": DEFECT_FIELDS,
        "unassessed": UNASSESSED_FIELDS,
        "runs": RUN_FIELDS,
    }[table]
    return pa.schema(
        RUN_KEY_FIELDS + body,
        metadata={META_DATASET_VERSION: DATASET_VERSION.encode(), b"trackforce.table": table.encode()},
    )


def table_from_columns(columns: dict[str, object], fields: list[pa.Field]) -> pa.Table:
    """An Arrow table of ``fields`` from ``columns`` (name -> array or list).

    A non-finite float (a masked or missing value) becomes a Parquet NULL,
    never NaN, as the dataset contract says.
    """
    import numpy as np

    schema = pa.schema(fields)
    arrays = []
    for f in schema:
        v = columns[f.name]
        if isinstance(v, np.ndarray):
            arrays.append(pa.array(v, f.type, mask=~np.isfinite(v)))
        else:
            arrays.append(pa.array(v, f.type))
    return pa.Table.from_arrays(arrays, schema=schema)
