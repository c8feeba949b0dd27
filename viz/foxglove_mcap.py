"""``profile.mcap``: a run as topics Foxglove can plot without code.

``recording.mcap`` keeps every sample losslessly in blocks (one message per
0.1 s, packed arrays): exact, but a plot panel cannot draw a field of an
array.  This file holds one message per sample, scalar fields, keyed by log
time on the recording's clock (so it lines up with ``recording.mcap``):

- ``/forces`` (``trackforce.Forces``, JSON): the four wheel forces and their
  sum [kN], decimated for display as the replay shows them (anti-aliased);
- ``/profile`` (``trackforce.ProfilePoint``, JSON): chainage [m], measured,
  estimated and residual level [mm], valid, speed [km/h], at the time the
  bogie passed each 0.25 m grid point;
- ``/defects`` (``trackforce.Defect``, JSON): each isolated defect at the
  time the bogie passed it, with its status (confirmed, unconfirmed, or
  masked: a candidate in a masked stretch, not a measurement);
- ``/sections`` (``trackforce.Section``, JSON): each fixed section at the
  time the bogie reached it (the run's first time for one that starts
  before the profile): status (assessed, partly_assessed, not_graded),
  coverage, SD and class of the estimate (and of the measured level), why
  the rest is not assessed;
- ``/unassessed`` (``trackforce.MaskedStretch``, JSON): each masked stretch
  at the time the bogie entered it: where, how long, why (the export's
  reason code and in words), the share searched for candidates;
- ``/gnss``: Foxglove's own ``foxglove.LocationFix`` (protobuf), for the map.

A masked or missing value is JSON ``null`` (a gap in a plot).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from schemas.atomic import atomic_file
from schemas.mcap_schemas import location_fix_descriptor_set
from schemas.version import TRACKFORCE_VERSION
from viz.replay.content import ReplayRun

NUMBER_OR_NULL = {"type": ["number", "null"]}


def _schema(title: str, props: dict[str, Any]) -> bytes:
    return json.dumps(
        {"title": title, "type": "object", "properties": props, "required": sorted(props)}, sort_keys=True
    ).encode()


FORCES_SCHEMA = _schema(
    "trackforce.Forces",
    {k: NUMBER_OR_NULL | {"description": f"{k} [kN]"} for k in ("Q_fR", "Q_fL", "Q_rR", "Q_rL", "sum")},
)
PROFILE_SCHEMA = _schema(
    "trackforce.ProfilePoint",
    {
        "chainage_m": {"type": "number"},
        "measured_mm": NUMBER_OR_NULL,
        "estimated_mm": NUMBER_OR_NULL,
        "residual_mm": NUMBER_OR_NULL,
        "valid": {"type": "boolean"},
        "speed_kmh": NUMBER_OR_NULL,
    },
)
DEFECT_SCHEMA = _schema(
    "trackforce.Defect",
    {
        "chainage_m": {"type": "number"},
        "peak_mm": {"type": "number"},
        "amplitude_mm": {"type": "number"},
        "severity": {"type": "string"},
        "status": {"type": "string"},
        "limits": {"type": "string"},
    },
)


SECTION_SCHEMA = _schema(
    "trackforce.Section",
    {
        "chainage_start_m": {"type": "number"},
        "chainage_end_m": {"type": "number"},
        "status": {"type": "string"},
        "coverage_pct": NUMBER_OR_NULL,
        "sd_mm": NUMBER_OR_NULL,
        "quality_class": {"type": ["string", "null"]},
        "reference_sd_mm": NUMBER_OR_NULL,
        "reference_quality_class": {"type": ["string", "null"]},
        "unassessed_reasons": {"type": ["string", "null"]},
    },
)
MASKED_SCHEMA = _schema(
    "trackforce.MaskedStretch",
    {
        "chainage_start_m": {"type": "number"},
        "chainage_end_m": {"type": "number"},
        "length_m": {"type": "number"},
        "reason": {"type": "string"},
        "reason_text": {"type": "string"},
        "searched_pct": NUMBER_OR_NULL,
    },
)


def _num(v: float) -> float | None:
    return float(v) if np.isfinite(v) else None


def write_profile_mcap(path: Path, run: ReplayRun) -> dict[str, int]:
    """Write ``run`` to ``path`` (atomically); returns the messages per topic."""
    from mcap.writer import CompressionType, Writer

    t0 = run.clock_origin_ns
    msgs: list[tuple[int, int, bytes]] = []  # (log time, channel, data)
    with atomic_file(path) as tmp, tmp.open("wb") as f:
        w = Writer(f, compression=CompressionType.ZSTD)
        w.start(profile="", library=f"trackforce {TRACKFORCE_VERSION}")
        topics: dict[int, str] = {}

        def channel(topic: str, name: str, encoding: str, data: bytes, message_encoding: str) -> int:
            sid = w.register_schema(name, encoding, data)
            cid = w.register_channel(topic, message_encoding, sid, metadata={"trackforce.run_id": run.run_id})
            topics[cid] = topic
            return cid

        if run.forces is not None:
            fc = channel("/forces", "trackforce.Forces", "jsonschema", FORCES_SCHEMA, "json")
            ft = run.forces
            cols = [ft.forces_n[k] / 1e3 for k in ("Q_fR", "Q_fL", "Q_rR", "Q_rL")] + [ft.sum_n / 1e3]
            for i in range(ft.time_ns.size):
                rec = dict(
                    zip(("Q_fR", "Q_fL", "Q_rR", "Q_rL", "sum"), (_num(c[i]) for c in cols), strict=True)
                )
                msgs.append((t0 + int(ft.time_ns[i]), fc, json.dumps(rec).encode()))
        p = run.profile
        if p.time_ns is not None:
            pc = channel("/profile", "trackforce.ProfilePoint", "jsonschema", PROFILE_SCHEMA, "json")
            ref = p.reference_mm if p.reference_mm is not None else np.full(p.chainage_m.size, np.nan)
            res = p.residual_mm if p.residual_mm is not None else np.full(p.chainage_m.size, np.nan)
            for i in range(p.chainage_m.size):
                rec = {
                    "chainage_m": float(p.chainage_m[i]),
                    "measured_mm": _num(ref[i]),
                    "estimated_mm": _num(p.estimate_mm[i]),
                    "residual_mm": _num(res[i]),
                    "valid": bool(p.valid[i]),
                    "speed_kmh": _num(p.speed_kmh[i]),
                }
                msgs.append((t0 + int(p.time_ns[i]), pc, json.dumps(rec).encode()))
            order = np.argsort(p.chainage_m)
            if run.defects is not None and len(run.defects.chainage_m):
                dc = channel("/defects", "trackforce.Defect", "jsonschema", DEFECT_SCHEMA, "json")
                at = np.interp(
                    run.defects.chainage_m, p.chainage_m[order], p.time_ns[order].astype(np.float64)
                )
                d = run.defects
                for i in range(d.chainage_m.size):
                    rec2 = {
                        "chainage_m": float(d.chainage_m[i]),
                        "peak_mm": float(d.peak_mm[i]),
                        "amplitude_mm": float(d.amplitude_mm[i]),
                        "severity": d.severity[i],
                        "status": d.status[i],
                        "limits": d.limits_note,
                    }
                    msgs.append((t0 + int(round(at[i])), dc, json.dumps(rec2).encode()))
            if run.sections is not None and run.sections.start_m.size:
                sc = channel("/sections", "trackforce.Section", "jsonschema", SECTION_SCHEMA, "json")
                sf = run.sections
                at = np.interp(sf.start_m, p.chainage_m[order], p.time_ns[order].astype(np.float64))
                ref_sd = sf.sd_reference_mm
                cov = sf.coverage_pct if sf.coverage_pct is not None else np.full(sf.start_m.size, np.nan)
                for i in range(sf.start_m.size):
                    rec3 = {
                        "chainage_start_m": float(sf.start_m[i]),
                        "chainage_end_m": float(sf.end_m[i]),
                        "status": sf.status[i],
                        "coverage_pct": _num(cov[i]),
                        "sd_mm": _num(sf.sd_estimate_mm[i]),
                        "quality_class": sf.quality_class[i],
                        "reference_sd_mm": None if ref_sd is None else _num(ref_sd[i]),
                        "reference_quality_class": None
                        if sf.reference_class is None
                        else sf.reference_class[i],
                        "unassessed_reasons": sf.unassessed_reasons[i],
                    }
                    msgs.append((t0 + int(round(at[i])), sc, json.dumps(rec3).encode()))
            if run.mask:
                mc = channel("/unassessed", "trackforce.MaskedStretch", "jsonschema", MASKED_SCHEMA, "json")
                starts = np.array([m.start_m for m in run.mask])
                at = np.interp(starts, p.chainage_m[order], p.time_ns[order].astype(np.float64))
                for i, m in enumerate(run.mask):
                    rec4 = {
                        "chainage_start_m": m.start_m,
                        "chainage_end_m": m.end_m,
                        "length_m": m.end_m - m.start_m,
                        "reason": m.code,
                        "reason_text": m.reason,
                        "searched_pct": _num(m.searched_pct),
                    }
                    msgs.append((t0 + int(round(at[i])), mc, json.dumps(rec4).encode()))
        if run.gnss is not None:
            fix_cls, fds = location_fix_descriptor_set()
            gc = channel("/gnss", "foxglove.LocationFix", "protobuf", fds, "protobuf")
            g = run.gnss
            for i in range(g.time_ns.size):
                if not (np.isfinite(g.lat_deg[i]) and np.isfinite(g.lon_deg[i])):
                    continue
                t = t0 + int(g.time_ns[i])
                m = fix_cls(frame_id="gnss", latitude=float(g.lat_deg[i]), longitude=float(g.lon_deg[i]))
                m.timestamp.seconds, m.timestamp.nanos = divmod(t, 1_000_000_000)
                msgs.append((t, gc, m.SerializeToString()))
        seq: dict[int, int] = dict.fromkeys(topics, 0)
        for t, cid, data in sorted(msgs, key=lambda m: (m[0], m[1])):
            w.add_message(cid, log_time=t, data=data, publish_time=t, sequence=seq[cid])
            seq[cid] += 1
        w.finish()
    return {topics[cid]: n for cid, n in seq.items()}
