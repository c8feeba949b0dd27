"""What ``trackforce view`` shows of one estimated run: its folder read and
the derived figures asked of the estimator (display decimation of the
forces, the masked spans, sections, defects, spectra), gathered into a
:class:`viz.replay.content.ReplayRun` that ``viz`` only draws.  The command
itself (targets, saving, serving, the live replay) is
:mod:`trackforce.stages.view`.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from estimator.analysis import welch_spectra
from estimator.bands import parse_band
from estimator.decimate import decimate_for_display
from estimator.inputs import sample_rate_hz
from estimator.profile import EstimateConfig
from estimator.unassessed import Unassessed
from ingest.channel_map import FORCE_CHANNELS
from ingest.run_reader import RunData, load_gnss, load_run
from schemas.errors import InputFileError, ParameterError
from schemas.limits import TrackLimits
from trackforce.stages.common import (
    METRICS_FILE,
    PROFILE_FILE,
    ProfileTable,
    calibration_notes,
    load_profile,
    run_inputs,
)
from trackforce.stages.export_tables import assess
from viz.replay.content import (
    DefectList,
    ForceTrack,
    GnssTrack,
    MaskSpan,
    ProfileSeries,
    ReplayRun,
    SectionFigures,
    SpectraBars,
)

FORCE_DISPLAY_HZ = 100.0  # forces are shown at this rate (anti-aliased)


def run_folders(path: Path) -> list[Path]:
    """``path`` itself if it is a run folder, else every estimated run of the campaign ``path``."""
    if (path / "run.json").exists():
        return [path]
    runs = path / "runs"
    if not runs.is_dir():
        raise InputFileError("neither a run folder (no run.json) nor a campaign (no runs/)", file=path)
    found = sorted(d for d in runs.iterdir() if (d / "run.json").exists() and (d / PROFILE_FILE).exists())
    if not found:
        raise InputFileError("no estimated run in this campaign: run `trackforce estimate` first", file=runs)
    return found


# the export's reasons for a masked stretch (estimator.unassessed), in words
_REASON_WORDS = {
    "low_speed": "low speed or standstill (below {kmh:.0f} km/h)",
    "run_edge": "start or end of the run (filters settling)",
    "gap": "gap in the recording (a dropout) and the model settling after it",
}


def _mask_spans(u: Unassessed, min_speed_mps: float) -> list[MaskSpan]:
    """The export's masked stretches (``assess().unassessed``), each with its reason in words."""
    return [
        MaskSpan(
            float(a),
            float(b),
            _REASON_WORDS.get(r, r).format(kmh=min_speed_mps * 3.6),
            code=r,
            searched_pct=float(pct),
        )
        for a, b, r, pct in zip(u.chainage_start_m, u.chainage_end_m, u.reason, u.searched_pct, strict=True)
    ]


def _limits_note(limits: TrackLimits) -> str:
    return "EXAMPLE limit values, not a standard" if limits.example else f"limits: {limits.source}"


def _document(
    run: RunData, p: ProfileTable, par: dict[str, Any], metrics: dict[str, Any] | None, notes: list[str]
) -> str:
    info = run.meta.get("run", {})
    lines = [f"# {run.run_id}", ""]
    for key in ("line", "track", "direction", "date", "vehicle", "start_chainage_m", "iws_offset_m", "notes"):
        if info.get(key) not in (None, ""):
            lines.append(f"- **{key.replace('_', ' ')}**: {info[key]}")
    lines += ["", "## Estimate", ""]
    for key in ("model", "band", "streaming", "delay_m", "step_m", "line_hz", "params_file"):
        if par.get(key) not in (None, ""):
            lines.append(f"- **{key.replace('_', ' ')}**: {par[key]}")
    if metrics:
        lines += ["", "## Metrics (`metrics.json`)", "", "| figure | value |", "|---|---|"]
        for key in (
            "r",
            "r2",
            "rmse_mm",
            "mean_abs_residual_mm",
            "lag_m",
            "masked_share",
            "speed_kmh_mean",
            "length_m",
        ):
            v = metrics.get(key)
            if v is not None:
                lines.append(f"| {key} | {v:.4g} |" if isinstance(v, float) else f"| {key} | {v} |")
    else:
        lines += ["", "_no metrics.json: run `trackforce report` for the error figures_"]
    if cal := calibration_notes(par):  # what a user must know before trusting the estimate
        lines += ["", "## Calibration", ""] + [f"- **warning**: {n}" for n in cal]
    if notes:
        lines += ["", "## Notes", ""] + [f"- {n}" for n in notes]
    lines += ["", "## Provenance", ""]
    for s in p.provenance:
        extra = ", ".join(
            f"{x['name']} (sha256 {x['sha256'][:12]}…)" for x in s.get("sources", []) if "sha256" in x
        )
        lines.append(
            f"- **{s.get('step')}** trackforce {s.get('trackforce_version', '?')}"
            + (f": {extra}" if extra else "")
        )
    return "\n".join(lines) + "\n"


def build_replay(run_dir: Path, limits: TrackLimits) -> ReplayRun:
    """Everything one run's replay shows, from its folder and the estimator."""
    p = load_profile(run_dir)
    run = load_run(run_dir)
    par = p.estimate_step
    band = parse_band(par.get("band", "D1"))
    step_m = float(par.get("step_m", 0.25))
    has_ref = bool(np.isfinite(p.reference_mm).any())
    notes: list[str] = []

    x = run_inputs(run)
    g = x.geometry
    force_chainage = g.chainage(x.distance_m + g.iws_offset_m)  # the bogie, ahead of the TG point
    fs = sample_rate_hz(x.time_ns)
    forces = np.vstack([x.forces_n, x.forces_n.sum(axis=0, keepdims=True)])
    dec = decimate_for_display(forces, fs, FORCE_DISPLAY_HZ)
    force_note = dec.describe()
    notes.append(f"forces: {force_note}")
    ft = ForceTrack(
        time_ns=x.time_ns[dec.index] - x.time_ns[0],
        chainage_m=force_chainage[dec.index],
        forces_n={name: dec.values[i] for i, name in enumerate(FORCE_CHANNELS)},
        sum_n=dec.values[-1],
        note=f"{dec.rate_hz:g} Hz" if dec.cutoff_hz is None else f"{dec.rate_hz:g} Hz, anti-aliased",
    )

    gnss = None
    gt = load_gnss(run)
    if gt is not None:
        # a fix's chainage: the force clock's odometry at the fix's time (ingest put the
        # fixes on the force clock); a fix outside the forces' span has no chainage
        on = (gt.time_ns >= x.time_ns[0]) & (gt.time_ns <= x.time_ns[-1])
        ch = np.interp(gt.time_ns[on].astype(np.float64), x.time_ns.astype(np.float64), force_chainage)
        gnss = GnssTrack(
            gt.time_ns[on] - x.time_ns[0],
            ch,
            gt.channels["lat"].values[on].astype(np.float64),
            gt.channels["lon"].values[on].astype(np.float64),
        )

    line = run.meta.get("run", {}).get("line")
    line_speed = limits.line_speed_kmh(line)
    # the export's own assessment (one function for export, report and replay):
    # sections, and defects with their status, masked candidates included
    assessed = assess(p, limits, band=band.value, line_speed_kmh=line_speed)
    sec, d = assessed.sections, assessed.defects
    mask = _mask_spans(assessed.unassessed, float(par.get("min_speed_mps", EstimateConfig().min_speed_mps)))
    sections = SectionFigures(
        sec.chainage_start_m,
        sec.chainage_end_m,
        sec.estimate.sd_mm,
        None if sec.reference is None else sec.reference.sd_mm,
        list(sec.quality_class),
        sec.section_length_m,
        status=list(sec.status),
        coverage_pct=sec.estimate.coverage_pct,
        unassessed_reasons=list(sec.unassessed_reasons),
        reference_class=None if sec.reference is None else list(sec.reference.quality_class),
    )
    defects = DefectList(
        d.chainage_m,
        d.peak_mm,
        d.amplitude_mm,
        [s.value for s in d.severity],
        _limits_note(limits),
        list(d.status),
    )
    notes.append(f"sections and defects: {_limits_note(limits)} ({limits.file or 'built-in example table'})")

    est = np.where(p.valid, p.estimate_mm, np.nan)
    spectra = None
    try:  # the report's Welch spectra (estimator.analysis), within the band and an octave either side
        w = welch_spectra(p.reference_mm if has_ref else est, est, step_m)
        lo, hi = band.wavelengths_m[0] / 2, band.wavelengths_m[1] * 2
        sel = (w.wavelength_m >= lo) & (w.wavelength_m <= hi)
        wl = w.wavelength_m[sel]
        width = np.abs(np.gradient(wl)) if wl.size > 1 else np.ones(wl.size)
        spectra = SpectraBars(wl, width, w.reference_psd[sel] if has_ref else None, w.estimate_psd[sel])
        notes.append(f"spectra: Welch PSD [mm² m], {w.segments} segments of {w.segment_m:g} m")
    except ParameterError as exc:  # too short a valid stretch for one segment
        notes.append(f"no spectra: {exc.problem}")

    metrics = None
    if (run_dir / METRICS_FILE).exists():
        metrics = json.loads((run_dir / METRICS_FILE).read_text())
    return ReplayRun(
        run_id=run.run_id,
        band=band.value,
        profile=ProfileSeries(
            chainage_m=p.chainage_m,
            estimate_mm=est,
            valid=p.valid,
            speed_kmh=p.speed_mps * 3.6,
            time_ns=p.time_ns - x.time_ns[0],
            reference_mm=p.reference_mm if has_ref else None,
            residual_mm=p.residual_mm if has_ref else None,
        ),
        mask=mask,
        forces=ft,
        gnss=gnss,
        sections=sections,
        defects=defects,
        spectra=spectra,
        document_md=_document(run, p, par, metrics, notes),
        clock_origin_ns=int(x.time_ns[0]),
    )
