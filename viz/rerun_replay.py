"""Rerun replay of a profile: measured vs estimated longitudinal level and
their residual on the ``chainage_mm`` timeline, so an analyst can scrub along
the line.  The layout is declared once, as data (:func:`blueprint`)."""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from schemas.atomic import atomic_file
from schemas.errors import ConfigError, ParameterError

APP_ID = "trackforce"
TIMELINE = "chainage_mm"
PIECE_ROWS = 200_000  # rows per send_columns call (DESIGN: 1e5-1e6)

# entity path -> (display name, colour)
SERIES: dict[str, tuple[str, tuple[int, int, int]]] = {
    "profile/measured": ("measured (optical TG)", (40, 110, 220)),
    "profile/estimated": ("estimated (IWS)", (230, 90, 30)),
    "residual": ("|measured| - |estimated|", (120, 120, 120)),
    "speed_kmh": ("speed [km/h]", (60, 160, 60)),
}


def blueprint(band: str = "D1") -> rrb.Blueprint:
    return rrb.Blueprint(
        rrb.Vertical(
            rrb.TimeSeriesView(origin="/profile", name=f"Longitudinal level {band} [mm]"),
            rrb.TimeSeriesView(origin="/residual", name="Residual [mm]"),
            rrb.TimeSeriesView(origin="/speed_kmh", name="Speed [km/h]"),
            row_shares=[3, 1, 1],
        ),
        rrb.TimePanel(timeline=TIMELINE),
        collapse_panels=True,
    )


def chainage_index(chainage_m: np.ndarray) -> np.ndarray:
    """Chainage [m] -> integer millimetres (Rerun indexes cannot be float)."""
    return np.rint(np.asarray(chainage_m) * 1000.0).astype(np.int64)


def _send(rec: rr.RecordingStream, path: str, index: np.ndarray, values: np.ndarray) -> None:
    name, colour = SERIES.get(path, (path, (200, 200, 200)))
    rec.log(path, rr.SeriesLines(names=name, colors=[colour], widths=1.5), static=True)
    for start in range(0, index.size, PIECE_ROWS):
        stop = start + PIECE_ROWS
        rec.send_columns(
            path,
            indexes=[rr.TimeColumn(TIMELINE, sequence=index[start:stop])],
            columns=rr.Scalars.columns(scalars=values[start:stop]),
        )


def open_stream(run_id: str) -> rr.RecordingStream:
    # a fixed recording id and no automatic properties keep the file deterministic
    return rr.RecordingStream(APP_ID, recording_id=run_id, send_properties=False)


def log_profile(rec: rr.RecordingStream, chainage_m: np.ndarray, series: Mapping[str, np.ndarray]) -> None:
    """Send every series (entity path -> values, shape (n,)) against chainage."""
    index = chainage_index(chainage_m)
    for path, values in series.items():
        v = np.asarray(values, dtype=np.float64)
        if v.shape != index.shape:
            raise ParameterError(f"series {path}: shape {v.shape}, chainage {index.shape}")
        _send(rec, path, index, v)


# the longest a flush of Rerun's encoder may take before it is an error (it
# encodes in memory: seconds for a long run; a hang is a bug, not a wait)
FLUSH_TIMEOUT_S = 120.0


def save_rrd(
    path: Path, run_id: str, chainage_m: np.ndarray, series: Mapping[str, np.ndarray], band: str = "D1"
) -> Path:
    """Write the replay to an ``.rrd`` file (temporary name, then rename).

    Rerun encodes into memory (a binary stream, flushed with a timeout) and
    we write the bytes ourselves: a full disk or a file-size limit is an
    ``OSError`` naming ``path`` from our own ``write``, never a hang or a
    traceback in Rerun's file-writer thread (the ``save`` sink's flush fails
    or waits on a full disk).  The file is held in memory once (~0.4 MB per
    km of profile); an encoded stream read in pieces would hold a footer per
    piece, which Rerun 0.41 refuses ("more than one RRD manifest").
    """
    rec = open_stream(run_id)
    stream = rr.binary_stream(recording=rec)
    try:
        rec.send_blueprint(blueprint(band), make_active=False, make_default=True)
        log_profile(rec, chainage_m, series)
        data = stream.read(flush=True, flush_timeout_sec=FLUSH_TIMEOUT_S) or b""
    finally:
        rec.disconnect()
    with atomic_file(path) as tmp, tmp.open("wb") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())
    return path


def stream_live(
    run_id: str, chainage_m: np.ndarray, series: Mapping[str, np.ndarray], *, how: str, band: str = "D1"
) -> str:
    """Send the replay to a spawned viewer (``how="spawn"``) or serve it (``"serve"``)."""
    rec = open_stream(run_id)
    if how == "spawn":
        rec.spawn(default_blueprint=blueprint(band))
        log_profile(rec, chainage_m, series)
        rec.flush()
        return "sent to a spawned Rerun viewer"
    if how == "serve":
        url = rec.serve_grpc(default_blueprint=blueprint(band))
        log_profile(rec, chainage_m, series)
        rec.flush()
        return f"serving on {url} (connect with: rerun --connect {url}); Ctrl-C to stop"
    raise ConfigError(f"unknown replay mode {how!r} (spawn or serve)")
