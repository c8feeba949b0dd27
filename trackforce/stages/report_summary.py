"""What a campaign report takes from each run: a :class:`RunSummary`, written
by the run's own report beside it (``RUN_DIR/report_summary.json``) from the
sections, defects, spectra and R-by-speed that report computed.

The campaign report reads it instead of loading the run's profile and
computing those again (a serial tail of the campaign: ~0.2 s per 15 km run).
A summary is used only while it describes the run as it is: the same
profile and metrics files (size and modification time), the same limit
table and the same trackforce version; otherwise, or where it is missing,
the campaign report computes the run's analysis itself
(:func:`trackforce.stages.report_html.analyse_run`).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from estimator.analysis import SpeedBins, WelchSpectra
from schemas import atomic
from schemas.limits import TrackLimits
from schemas.version import TRACKFORCE_VERSION
from trackforce.stages.common import METRICS_FILE, PROFILE_FILE
from viz.figures import SectionSD
from viz.html_report import DefectRow

SUMMARY_FILE = "report_summary.json"
SUMMARY_FORMAT = "trackforce.report-summary"
SUMMARY_VERSION = 2


@dataclass(frozen=True)
class RunSummary:
    """Everything a campaign report shows of one run (small: no profile arrays)."""

    run_dir: Path
    run_id: str
    run_info: dict[str, Any]
    metrics: dict[str, Any]
    band: str
    band_m: tuple[float, float]
    has_reference: bool
    speed_kmh: float | None  # mean over the valid estimate
    speed_spread_kmh: float | None  # half of the 5-95 % range
    duration_s: float | None
    n_defects: int
    worst_defects: list[tuple[int, DefectRow]]  # the run's worst, worst first, with the severity's rank
    sections: SectionSD
    spectra: WelchSpectra | None
    speed_bins: SpeedBins | None
    provenance: list[dict[str, Any]]
    estimate_step: dict[str, Any]
    # what the run does not assess (estimator.unassessed) and its flagged defects (estimator.defects)
    candidates: list[tuple[int, DefectRow]] = field(default_factory=list)  # worst masked, worst first
    defects_by_status: dict[str, int] = field(default_factory=dict)
    unassessed_by_reason: dict[str, list[float]] = field(default_factory=dict)  # reason -> [n, length m]
    sections_not_graded: int = 0


def _stamp(path: Path) -> list[int] | None:
    try:
        st = path.stat()
    except FileNotFoundError:
        return None
    return [st.st_size, st.st_mtime_ns]


def _key(run_dir: Path, limits: TrackLimits) -> dict[str, Any]:
    """What a summary must have been made from to describe the run now."""
    return {
        "trackforce_version": TRACKFORCE_VERSION,
        "limits": limits.to_dict(),
        "profile": _stamp(run_dir / PROFILE_FILE),
        "metrics": _stamp(run_dir / METRICS_FILE),
    }


def _floats(a: np.ndarray | None) -> list[float | None] | None:
    return None if a is None else [float(v) if math.isfinite(v) else None for v in np.asarray(a, float)]


def _values(v: list[float | None]) -> np.ndarray:
    return np.array([np.nan if x is None else x for x in v], dtype=np.float64)


def _array(v: list[float | None] | None) -> np.ndarray | None:
    return None if v is None else _values(v)


def write_summary(s: RunSummary, limits: TrackLimits) -> Path:
    """``RUN_DIR/report_summary.json`` (atomically), after the run's ``metrics.json``."""
    sp, sb = s.spectra, s.speed_bins
    doc = {
        "format": SUMMARY_FORMAT,
        "version": SUMMARY_VERSION,
        "made_from": _key(s.run_dir, limits),
        "run_id": s.run_id,
        "run_info": s.run_info,
        "band": s.band,
        "band_m": list(s.band_m),
        "has_reference": s.has_reference,
        "speed_kmh": s.speed_kmh,
        "speed_spread_kmh": s.speed_spread_kmh,
        "duration_s": s.duration_s,
        "n_defects": s.n_defects,
        "worst_defects": [{"rank": rank} | vars(d) for rank, d in s.worst_defects],
        "candidates": [{"rank": rank} | vars(d) for rank, d in s.candidates],
        "defects_by_status": s.defects_by_status,
        "unassessed_by_reason": s.unassessed_by_reason,
        "sections_not_graded": s.sections_not_graded,
        "sections": {
            "start_m": _floats(s.sections.start_m),
            "end_m": _floats(s.sections.end_m),
            "estimate_sd_mm": _floats(s.sections.estimate_sd_mm),
            "reference_sd_mm": _floats(s.sections.reference_sd_mm),
        },
        "spectra": None
        if sp is None
        else {
            "wavelength_m": _floats(sp.wavelength_m),
            "reference_psd": _floats(sp.reference_psd),
            "estimate_psd": _floats(sp.estimate_psd),
            "segment_m": sp.segment_m,
            "segments": sp.segments,
        },
        "speed_bins": None
        if sb is None
        else {
            "speed_kmh": _floats(sb.speed_kmh),
            "r": _floats(sb.r),
            "n_samples": [int(n) for n in sb.n_samples],
            "bin_kmh": sb.bin_kmh,
        },
        "provenance": s.provenance,
        "estimate_step": s.estimate_step,
    }
    path = s.run_dir / SUMMARY_FILE
    atomic.write_text(path, json.dumps(doc, allow_nan=False, default=str))
    return path


def read_summary(run_dir: Path, metrics: dict[str, Any], limits: TrackLimits) -> RunSummary | None:
    """The run's summary if it describes the run as it is now (see the module); else None."""
    try:
        doc = json.loads((run_dir / SUMMARY_FILE).read_text())
    except (OSError, ValueError):
        return None
    if (
        not isinstance(doc, dict)
        or doc.get("format") != SUMMARY_FORMAT
        or doc.get("version") != SUMMARY_VERSION
        or doc.get("made_from") != _key(run_dir, limits)
    ):
        return None
    try:
        return _summary(run_dir, metrics, doc)
    except (KeyError, TypeError, ValueError, IndexError, AttributeError):
        return None  # not a summary this version wrote (edited, or another layout): computed again


def _summary(run_dir: Path, metrics: dict[str, Any], doc: dict[str, Any]) -> RunSummary:
    sec, sp, sb = doc["sections"], doc["spectra"], doc["speed_bins"]
    return RunSummary(
        run_dir=run_dir,
        run_id=str(doc["run_id"]),
        run_info=dict(doc["run_info"]),
        metrics=metrics,
        band=str(doc["band"]),
        band_m=(float(doc["band_m"][0]), float(doc["band_m"][1])),
        has_reference=bool(doc["has_reference"]),
        speed_kmh=doc["speed_kmh"],
        speed_spread_kmh=doc["speed_spread_kmh"],
        duration_s=doc["duration_s"],
        n_defects=int(doc["n_defects"]),
        worst_defects=[(int(d.pop("rank")), DefectRow(**d)) for d in doc["worst_defects"]],
        candidates=[(int(d.pop("rank")), DefectRow(**d)) for d in doc["candidates"]],
        defects_by_status={str(k): int(v) for k, v in doc["defects_by_status"].items()},
        unassessed_by_reason={
            str(k): [int(v[0]), float(v[1])] for k, v in doc["unassessed_by_reason"].items()
        },
        sections_not_graded=int(doc["sections_not_graded"]),
        sections=SectionSD(
            _values(sec["start_m"]),
            _values(sec["end_m"]),
            _values(sec["estimate_sd_mm"]),
            _array(sec["reference_sd_mm"]),
        ),
        spectra=None
        if sp is None
        else WelchSpectra(
            _values(sp["wavelength_m"]),
            _values(sp["reference_psd"]),
            _values(sp["estimate_psd"]),
            float(sp["segment_m"]),
            int(sp["segments"]),
        ),
        speed_bins=None
        if sb is None
        else SpeedBins(
            _values(sb["speed_kmh"]),
            _values(sb["r"]),
            np.asarray(sb["n_samples"], dtype=np.int64),
            float(sb["bin_kmh"]),
        ),
        provenance=list(doc["provenance"]),
        estimate_step=dict(doc["estimate_step"]),
    )
