"""A live replay: chunks sent as the on-board system would have shown them
(:class:`~viz.replay.content.LiveChunk`), the estimate behind the vehicle."""

from __future__ import annotations

import numpy as np
import rerun as rr

from viz.replay.content import LiveChunk
from viz.replay.entities import MAP_VEHICLE, POSITION, SERIES, TIME, TIMELINE
from viz.replay.send import chainage_index, km_label, send_document, send_scalars, style_line

ESTIMATE_PATHS = ("profile/estimated", "profile/masked", "profile/measured", "speed_kmh")


def start(rec: rr.RecordingStream, document_md: str) -> None:
    """Styles and the document, once, before the first chunk."""
    send_document(rec, document_md)
    for path in ESTIMATE_PATHS:
        style_line(rec, path, width=6.0 if path == "profile/masked" else 1.5)
    for path in [p for p in SERIES if p.startswith("forces/")] + ["force_sum"]:
        style_line(rec, path, width=1.0)
    rec.log(
        MAP_VEHICLE,
        rr.GeoPoints.from_fields(radii=rr.components.Radius.ui_points(7.0), colors=[(230, 90, 30)]),
        static=True,
    )


def send_chunk(rec: rr.RecordingStream, c: LiveChunk) -> None:
    f = c.forces
    for name, values in f.forces_n.items():
        send_scalars(rec, f"forces/{name}", f.chainage_m, values / 1e3, f.time_ns)
    send_scalars(rec, "force_sum", f.chainage_m, f.sum_n / 1e3, f.time_ns)
    if c.speed_kmh.size:
        send_scalars(rec, "speed_kmh", c.speed_chainage_m, c.speed_kmh)
    if c.reference_mm.size:
        send_scalars(rec, "profile/measured", c.reference_chainage_m, c.reference_mm)
    if c.estimate_mm.size:
        at = np.full(c.estimate_mm.size, c.available_ns, dtype=np.int64)
        send_scalars(rec, "profile/estimated", c.estimate_chainage_m, c.estimate_mm, at)
        send_scalars(rec, "profile/masked", c.estimate_chainage_m, np.where(c.valid, np.nan, 0.0), at)
    send_live_position(rec, c)
    g = c.gnss
    if g is not None and g.lat_deg.size:
        rec.send_columns(
            MAP_VEHICLE,
            indexes=[
                rr.TimeColumn("chainage_mm", sequence=np.rint(g.chainage_m * 1000).astype(np.int64)),
                rr.TimeColumn("time", duration=g.time_ns.astype("timedelta64[ns]")),
            ],
            columns=rr.GeoPoints.columns(positions=np.column_stack([g.lat_deg, g.lon_deg])),
        )


def live_position_text(c: LiveChunk) -> str:
    """The "At the cursor" label of a live chunk: where the vehicle is, its speed,
    and how far behind it the estimate has got."""
    lines = [
        f"### {km_label(c.vehicle_chainage_m)} (the vehicle)",
        f"- run time {c.available_ns / 1e9:.1f} s",
    ]
    if c.speed_kmh.size and np.isfinite(c.speed_kmh).any():
        lines[-1] += f" · {float(c.speed_kmh[np.isfinite(c.speed_kmh)][-1]):.0f} km/h"
    if c.estimate_upto_m is not None:
        last = c.estimate_upto_m
        state = "valid" if c.upto_valid else "masked"
        lines.append(
            f"- estimate up to {km_label(last)} ({abs(c.vehicle_chainage_m - last):.1f} m behind the vehicle), {state} there"
        )
    else:
        lines.append(f"- no estimate yet: {c.status or 'the filters are settling'}")
    return "\n".join(lines)


def send_live_position(rec: rr.RecordingStream, c: LiveChunk) -> None:
    rec.send_columns(
        POSITION,
        indexes=[
            rr.TimeColumn(TIMELINE, sequence=chainage_index(np.array([c.vehicle_chainage_m]))),
            rr.TimeColumn(TIME, duration=np.array([c.available_ns], dtype="timedelta64[ns]")),
        ],
        columns=rr.TextDocument.columns(text=[live_position_text(c)], media_type=["text/markdown"]),
    )
