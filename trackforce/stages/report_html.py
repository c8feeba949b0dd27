"""The HTML report of ``trackforce report``: per run (``RUN_DIR/report.html``)
and per campaign (``CAMPAIGN/report.html``), with their figures as PNG beside
(``figures/``).  This module gathers what the report shows, computing it with
the estimator (sections, defects, Welch spectra, R by speed); ``viz`` draws
and lays it out.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from estimator.analysis import SpeedBins, WelchSpectra, r_by_speed, welch_spectra
from estimator.bands import parse_band
from estimator.defects import Defects
from estimator.metrics import aligned
from estimator.sections import Sections
from estimator.unassessed import REASONS, Unassessed
from schemas.errors import ParameterError
from schemas.limits import TrackLimits
from schemas.version import TRACKFORCE_VERSION
from trackforce.stages.common import METRICS_FILE, ProfileTable, calibration_notes
from trackforce.stages.export_tables import assess
from trackforce.stages.report_summary import RunSummary
from viz.figures import SectionSD
from viz.html_report import DefectRow, UnassessedRow

REPORT_FILE = "report.html"
WORST_DEFECTS = 15
WORST_CANDIDATES = 10  # of the masked candidates (estimator.defects status "masked")

__all__ = [
    "REPORT_FILE",
    "RunAnalysis",
    "analyse_run",
    "summarise",
    "write_campaign_report",
    "write_run_report",
]


@dataclass(frozen=True)
class RunAnalysis:
    """Everything one run contributes to a report."""

    run_dir: Path
    run_id: str
    run_info: dict[str, Any]
    metrics: dict[str, Any]
    band: str
    band_m: tuple[float, float]
    step_m: float
    chainage_m: np.ndarray
    reference_mm: np.ndarray
    aligned_mm: np.ndarray  # the estimate shifted by the comparison's lag
    speed_kmh: np.ndarray
    duration_s: float | None
    sections: Sections
    defects: Defects
    unassessed: Unassessed
    spectra: WelchSpectra | None
    speed_bins: SpeedBins | None
    provenance: list[dict[str, Any]]
    estimate_step: dict[str, Any]


def analyse_run(run_dir: Path, p: ProfileTable, metrics: dict[str, Any], limits: TrackLimits) -> RunAnalysis:
    """What the report of an estimated run shows, from its profile and metrics (writes nothing)."""
    chainage = p.chainage_m.astype(np.float64)
    valid = p.valid
    est = np.where(valid, p.estimate_mm.astype(np.float64), np.nan)
    ref = p.reference_mm.astype(np.float64)
    speed_kmh = p.speed_mps.astype(np.float64) * 3.6
    time_ns = p.time_ns.astype(np.float64)
    provenance = p.provenance
    par = p.estimate_step
    est_step: dict[str, Any] = next((s for s in reversed(provenance) if s.get("step") == "estimate"), {})
    band = parse_band(par.get("band", "D1"))
    step_m = float(par.get("step_m", 0.25))
    try:
        info = json.loads((run_dir / "run.json").read_text()).get("run", {})
    except (OSError, ValueError):
        info = {}
    lag = metrics.get("lag_m") or 0.0
    shifted = aligned(chainage, est, lag) if chainage.size else est
    has_ref = bool(np.isfinite(ref).any())
    line_speed = limits.line_speed_kmh(info.get("line"))
    assessed = assess(p, limits, band=band.value, line_speed_kmh=line_speed)
    sections, defects = assessed.sections, assessed.defects
    spectra = bins = None
    if has_ref:
        try:
            spectra = welch_spectra(ref, shifted, step_m, segment_m=200.0)
        except ParameterError:
            spectra = None
        bins = r_by_speed(ref, shifted, speed_kmh, bin_kmh=5.0)
    ok_t = np.isfinite(time_ns)
    return RunAnalysis(
        run_dir=run_dir,
        run_id=run_dir.name,
        run_info=info,
        metrics=metrics,
        band=band.value,
        band_m=band.wavelengths_m,
        step_m=step_m,
        chainage_m=chainage,
        reference_mm=ref,
        aligned_mm=shifted,
        speed_kmh=speed_kmh,
        duration_s=float((time_ns[ok_t].max() - time_ns[ok_t].min()) / 1e9) if ok_t.sum() > 1 else None,
        sections=sections,
        defects=defects,
        unassessed=assessed.unassessed,
        spectra=spectra,
        speed_bins=bins,
        provenance=provenance,
        estimate_step=est_step,
    )


def _defect_row(run_id: str, d: Defects, i: int) -> tuple[int, DefectRow]:
    """(the severity's rank, the report's row) of defect ``i``."""
    return (
        d.severity[i].rank,
        DefectRow(
            run_id,
            float(d.chainage_m[i]),
            float(d.amplitude_mm[i]),
            float(d.peak_mm[i]),
            float(d.length_m[i]),
            d.speed_band[i],
            d.severity[i].value,
            d.status[i],
            d.mask_reason[i],
        ),
    )


def _stretches(runs: list[RunSummary]) -> str:
    """The masked stretches of ``runs`` by reason: "gap 5 (434 m), run edge 2 (74 m)"."""
    n = {r: sum(int(a.unassessed_by_reason.get(r, [0, 0.0])[0]) for a in runs) for r in REASONS}
    m = {r: sum(float(a.unassessed_by_reason.get(r, [0, 0.0])[1]) for a in runs) for r in REASONS}
    return ", ".join(f"{r.replace('_', ' ')} {n[r]} ({m[r]:.0f} m)" for r in REASONS if n[r])


def not_assessed_line(runs: list[RunSummary]) -> str:
    """What ``runs`` do not assess, in one line: length and stretches by reason, sections not graded."""
    total_m = sum(float(v[1]) for a in runs for v in a.unassessed_by_reason.values())
    n = sum(int(v[0]) for a in runs for v in a.unassessed_by_reason.values())
    length = sum(float(a.metrics.get("length_m") or 0.0) for a in runs)
    not_graded = sum(a.sections_not_graded for a in runs)
    share = f" ({total_m / length:.1%})" if length > 0 else ""
    by = _stretches(runs)
    return (
        f"{total_m:.0f} m{share} in {n} stretches"
        + (f": {by}" if by else "")
        + (f"; {not_graded} section(s) not graded" if not_graded else "")
    )


def defects_line(runs: list[RunSummary]) -> str:
    """Defects of ``runs`` by status, in one line."""
    c = {
        st: sum(a.defects_by_status.get(st, 0) for a in runs) for st in ("confirmed", "unconfirmed", "masked")
    }
    return (
        f"{sum(a.n_defects for a in runs)} ({c['confirmed']} confirmed, {c['unconfirmed']} unconfirmed, "
        f"{c['masked']} masked candidates)"
    )


def _assessed_rows(runs: list[RunSummary]):  # noqa: ANN202
    from viz.html_report import AssessedRow

    return [
        AssessedRow(
            a.run_id,
            float(a.metrics.get("length_m") or 0.0),
            sum(float(v[1]) for v in a.unassessed_by_reason.values()),
            _stretches([a]),
            len(a.sections.start_m),
            a.sections_not_graded,
            a.defects_by_status.get("confirmed", 0),
            a.defects_by_status.get("unconfirmed", 0),
            a.defects_by_status.get("masked", 0),
        )
        for a in runs
    ]


def summarise(a: RunAnalysis) -> RunSummary:
    """What a campaign report takes of the run (:mod:`trackforce.stages.report_summary`)."""
    v = a.speed_kmh[np.isfinite(a.aligned_mm) & np.isfinite(a.speed_kmh)]
    d, s = a.defects, a.sections
    return RunSummary(
        run_dir=a.run_dir,
        run_id=a.run_id,
        run_info=a.run_info,
        metrics=a.metrics,
        band=a.band,
        band_m=a.band_m,
        has_reference=bool(np.isfinite(a.reference_mm).any()),
        speed_kmh=float(np.mean(v)) if v.size else None,
        speed_spread_kmh=float((np.percentile(v, 95) - np.percentile(v, 5)) / 2) if v.size else None,
        duration_s=a.duration_s,
        n_defects=len(d),
        worst_defects=[
            _defect_row(a.run_id, d, int(i)) for i in d.worst(WORST_DEFECTS, "confirmed", "unconfirmed")
        ],
        candidates=[_defect_row(a.run_id, d, int(i)) for i in d.worst(WORST_CANDIDATES, "masked")],
        defects_by_status={st: int(d.only(st).size) for st in ("confirmed", "unconfirmed", "masked")},
        unassessed_by_reason={
            r: [
                sum(x == r for x in a.unassessed.reason),
                float(a.unassessed.length_m[[x == r for x in a.unassessed.reason]].sum()),
            ]
            for r in REASONS
        },
        sections_not_graded=sum(st == "not_graded" for st in s.status),
        sections=SectionSD(
            s.chainage_start_m,
            s.chainage_end_m,
            s.estimate.sd_mm,
            None if s.reference is None else s.reference.sd_mm,
        ),
        spectra=a.spectra,
        speed_bins=a.speed_bins,
        provenance=a.provenance,
        estimate_step=a.estimate_step,
    )


# --------------------------------------------------------------------------- assembling the documents


def _table4_row(a: RunSummary):  # noqa: ANN202
    from viz.html_report import Table4Row

    m = a.metrics
    return Table4Row(
        run_id=a.run_id,
        speed_kmh=a.speed_kmh,
        speed_spread_kmh=a.speed_spread_kmh,
        length_km=float(m.get("length_m") or 0.0) / 1000,
        duration_s=a.duration_s,
        mean_abs_residual_mm=m.get("mean_abs_residual_mm"),
        rmse_mm=m.get("rmse_mm"),
        r=m.get("r"),
        r2=m.get("r2"),
        lag_m=m.get("lag_m"),
        masked_share=m.get("masked_share"),
        model=str(m.get("model", "")),
        params_source=str(m.get("params_source", "")),
        calibration=bool(m.get("calibration_run", False)),
    )


def _worst(runs: list[RunSummary], n: int, candidates: bool = False):  # noqa: ANN202
    """The ``n`` worst isolated defects of all ``runs`` (each run's own worst ``n`` hold them);
    ``candidates``: of the masked candidates instead."""

    rows = [(rank, d) for a in runs for rank, d in (a.candidates if candidates else a.worst_defects)[:n]]
    rows.sort(key=lambda r: (-r[0], -r[1].amplitude_mm))
    return [d for _, d in rows[:n]]


def _section_rows(analyses: list[RunAnalysis]):  # noqa: ANN202
    from viz.html_report import SectionRow

    out = []
    for a in analyses:
        s = a.sections
        for k in range(len(s)):
            ref = s.reference
            out.append(
                SectionRow(
                    a.run_id,
                    float(s.chainage_start_m[k]),
                    float(s.chainage_end_m[k]),
                    float(s.estimate.coverage_pct[k]),
                    None if not np.isfinite(s.sd_mm[k]) else float(s.sd_mm[k]),
                    None if ref is None or not np.isfinite(ref.sd_mm[k]) else float(ref.sd_mm[k]),
                    s.quality_class[k],
                    None if ref is None else ref.quality_class[k],
                    s.status[k],
                    s.unassessed_reasons[k],
                )
            )
    return out


def _unassessed_rows(a: RunAnalysis) -> list[UnassessedRow]:
    u = a.unassessed
    return [
        UnassessedRow(
            a.run_id,
            float(u.chainage_start_m[i]),
            float(u.chainage_end_m[i]),
            u.reason[i],
            float(u.searched_pct[i]),
        )
        for i in range(len(u))
    ]


def _provenance(a: RunSummary, limits: TrackLimits) -> dict[str, Any]:
    par = a.estimate_step.get("parameters", {})
    versions = sorted({s.get("trackforce_version", "?") for s in a.provenance} | {TRACKFORCE_VERSION})
    sources = [s.get("parameters", {}).get("source") for s in a.provenance if s.get("step") == "ingest"]
    return {
        "line / track / date": " / ".join(str(a.run_info.get(k, "–")) for k in ("line", "track", "date")),
        "direction": str(a.run_info.get("direction", "–")),
        "trackforce versions": ", ".join(versions),
        "model": str(par.get("model", "–")),
        "parameters": par.get("params", {}),
        "parameter file (calibration)": str(par.get("params_file") or "none: the model's defaults"),
        "band": a.band,
        "streaming": bool(par.get("streaming", False)),
        "limit table": f"{limits.source} ({'EXAMPLE values' if limits.example else 'user table'}; {limits.file})",
        "ingest sources": [s for s in sources if s] or "see steps",
        "steps": a.provenance,
    }


def _figures(folder: Path, runs: list[RunSummary], one: RunAnalysis | None = None):  # noqa: ANN202
    """The report's figures: a run's (``one``, its summary alone in ``runs``), or a
    campaign's over ``runs`` (pooled into bands when there are many,
    :mod:`viz.campaign_figures`)."""
    from viz import campaign_figures as many
    from viz import figures as fig
    from viz.html_report import Figure

    folder.mkdir(exist_ok=True)
    out = []
    pooled = one is None and len(runs) > many.MANY_RUNS
    with_ref = [a for a in runs if a.has_reference]
    if one is not None and with_ref:
        a = one
        title = f"{a.run_id}: {a.band}, R = {a.metrics['r']:.3f}, RMSE = {a.metrics['rmse_mm']:.2f} mm"
        out.append(
            Figure(
                "Measured vs estimated profile",
                "The optical reference and the estimate (after the lag) along the run, and a 600 m zoom.",
                fig.profile_overlay(
                    folder / "profile.png", a.chainage_m, a.reference_mm, a.aligned_mm, title
                ),
            )
        )
        out.append(
            Figure(
                "Estimated against measured",
                "Every grid point of the run (0.25 m), estimate after the lag; the line is y = x.",
                fig.scatter(
                    folder / "scatter.png",
                    a.reference_mm,
                    a.aligned_mm,
                    a.metrics["r"],
                    f"{a.run_id}, {a.band}:",
                ),
            )
        )
    elif one is not None:
        a = one
        out.append(
            Figure(
                "Estimated profile",
                "The estimate along the run (no optical reference in this run), and a 600 m zoom.",
                fig.profile_overlay(
                    folder / "profile.png",
                    a.chainage_m,
                    a.reference_mm,
                    a.aligned_mm,
                    f"{a.run_id}: {a.band}, estimate only (no reference)",
                ),
            )
        )
    spectra = [(a.run_id, a.spectra) for a in with_ref if a.spectra is not None]
    if spectra:
        png = folder / "spectra_welch.png"
        band_m, band = with_ref[0].band_m, with_ref[0].band
        out.append(
            Figure(
                "Spectra, measured vs estimated (the paper's Figure 7)",
                "One-sided Welch PSD (Hann, 200 m segments, 50 % overlap, averaged over every valid stretch) "
                "against wavelength; the shaded band is the EN 13848-1 band of the estimate."
                + (
                    f" The {len(spectra)} runs pooled: median and 10-90 % of the runs at each wavelength."
                    if pooled
                    else ""
                ),
                fig.spectra_welch(png, spectra, band_m, band)
                if one is not None
                else many.spectra_bands(png, spectra, band_m, band)
                if pooled
                else fig.mosaic(png, [_spectra_tile(a) for a in with_ref if a.spectra is not None]),
            )
        )
    bins = [(a.run_id, a.speed_bins, a.metrics.get("r")) for a in with_ref if a.speed_bins is not None]
    if bins:
        out.append(
            Figure(
                "R against speed (the paper's Figure 9)",
                "Pearson R of estimate vs reference within 5 km/h speed bins of each run (bins with at least "
                "200 m of valid samples"
                + (
                    f"); the {len(bins)} runs pooled per bin: median and 25-75 / 10-90 % of the runs' R, each "
                    "run's bins as faint points, the runs per bin beneath; dotted: the median overall R."
                    if pooled
                    else "; the label is the length in the bin); dotted: the run's overall R."
                ),
                (many.r_vs_speed_bands if pooled else fig.r_vs_speed)(folder / "r_vs_speed.png", bins),
            )
        )
    sections = [(a.run_id, a.sections) for a in runs]
    out.append(
        Figure(
            "Track quality per 200 m section",
            "Standard deviation of the level per fixed 200 m section (aligned to multiples of 200 m): the "
            + (
                f"estimate beside the optical reference, the {len(runs)} runs pooled by chainage: median and "
                "25-75 / 10-90 % of the runs covering each section, the runs per section beneath; "
                if pooled
                else "estimate (solid) beside the optical reference (dashed); "
            )
            + "sections under the coverage limit are left out.",
            (many.section_sd_bands if pooled else fig.section_sd)(folder / "sections.png", sections),
        )
    )
    return out


def _spectra_tile(a: RunSummary) -> Path | bytes:
    """The run's one-panel spectra figure for a campaign's mosaic: the PNG its own
    report wrote (drawn once), unless missing or older than its ``metrics.json``."""
    from viz import figures as fig

    png = a.run_dir / "figures" / "spectra_welch.png"
    try:
        if png.stat().st_mtime_ns >= (a.run_dir / METRICS_FILE).stat().st_mtime_ns:
            return png
    except OSError:
        pass
    assert a.spectra is not None
    return fig.png_bytes(fig.spectra_welch, [(a.run_id, a.spectra)], a.band_m, a.band)


def write_run_report(a: RunAnalysis, limits: TrackLimits, summary: RunSummary | None = None) -> Path:
    """``RUN_DIR/report.html`` (+ ``RUN_DIR/figures/*.png``); ``summary``: :func:`summarise` of ``a``."""
    from viz.html_report import ReportDoc, render_html

    info = a.run_info
    s = summary or summarise(a)
    doc = ReportDoc(
        title=f"trackforce report: run {a.run_id}",
        meta=[
            ("line", str(info.get("line", "–"))),
            ("track", str(info.get("track", "–"))),
            ("date", str(info.get("date", "–"))),
            ("direction", str(info.get("direction", "–"))),
            ("band", a.band),
            ("sections", f"{len(a.sections)} ({s.sections_not_graded} not graded)"),
            ("isolated defects", defects_line([s])),
            ("not assessed", not_assessed_line([s])),
        ],
        table4=[_table4_row(s)],
        figures=_figures(a.run_dir / "figures", [s], one=a),
        sections=_section_rows([a]),
        defects=_worst([s], WORST_DEFECTS),
        candidates=_worst([s], WORST_CANDIDATES, candidates=True),
        unassessed=_unassessed_rows(a),
        provenance=[(a.run_id, _provenance(s, limits))],
        warnings=calibration_notes(s.estimate_step.get("parameters", {})),
        limits_example=limits.example,
        limits_source=limits.source,
        notes=[]
        if np.isfinite(a.reference_mm).any()
        else ["This run has no optical reference: no error figures."],
    )
    return render_html(doc, a.run_dir / REPORT_FILE)


def write_campaign_report(
    campaign: Path,
    analyses: list[RunSummary],
    limits: TrackLimits,
    left_out: dict[str, str] | None = None,
    shown: set[str] | None = None,
) -> Path:
    """``CAMPAIGN/report.html`` (+ ``CAMPAIGN/figures/*.png``) over every reported run;
    ``left_out``: the campaign's runs it does not cover (run id -> why), named
    at the top (``shown``: the run ids in it: one of them that is also left out
    did not complete this time and is shown with its earlier outputs)."""
    from viz.html_report import ReportDoc, render_html

    lines = sorted({str(a.run_info.get("line", "–")) for a in analyses})
    dates = sorted({str(a.run_info.get("date", "–")) for a in analyses})
    missing = [
        f"{rid}: {why or 'not complete'}"
        + (" (shown below with its outputs of an earlier run)" if shown and rid in shown else "")
        for rid, why in sorted((left_out or {}).items())
    ]
    notes = (
        [
            f"Not in this report: {len(missing)} run(s) of the campaign that did not complete: "
            + "; ".join(missing)
        ]
        if missing
        else []
    ) + [
        f"{a.run_id}: {n}" for a in analyses for n in calibration_notes(a.estimate_step.get("parameters", {}))
    ]
    doc = ReportDoc(
        title=f"trackforce report: campaign {campaign.resolve().name}",
        warnings=notes,
        meta=[
            ("runs", ", ".join(a.run_id for a in analyses)),
            *([("not in this report", "; ".join(missing))] if missing else []),
            ("lines", ", ".join(lines)),
            ("dates", ", ".join(dates)),
            ("isolated defects", defects_line(analyses)),
            ("not assessed", not_assessed_line(analyses)),
        ],
        table4=[_table4_row(a) for a in analyses],
        figures=_figures(campaign / "figures", analyses),
        sections=[],
        assessed=_assessed_rows(analyses),
        defects=_worst(analyses, WORST_DEFECTS),
        candidates=_worst(analyses, WORST_CANDIDATES, candidates=True),
        provenance=[(a.run_id, _provenance(a, limits)) for a in analyses],
        limits_example=limits.example,
        limits_source=limits.source,
    )
    return render_html(doc, campaign / REPORT_FILE)
