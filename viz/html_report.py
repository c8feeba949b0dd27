"""The self-contained HTML report (per run and per campaign).

One HTML file, no external resource: figures are embedded as base64 PNG
(the same PNGs are written beside it), styles inline, no script, so it opens
offline in any browser and can be filed or mailed as it is.  This module
lays out what the report stage computed; it computes nothing.
"""

from __future__ import annotations

import base64
import html
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from schemas import atomic

__all__ = [
    "AssessedRow",
    "DefectRow",
    "Figure",
    "ReportDoc",
    "SectionRow",
    "Table4Row",
    "UnassessedRow",
    "render_html",
]


@dataclass(frozen=True)
class Table4Row:
    """One run in the paper's Table 4 layout."""

    run_id: str
    speed_kmh: float | None
    speed_spread_kmh: float | None  # half of the 5-95 % range
    length_km: float
    duration_s: float | None
    mean_abs_residual_mm: float | None
    rmse_mm: float | None
    r: float | None
    r2: float | None
    lag_m: float | None
    masked_share: float | None
    model: str
    params_source: str
    calibration: bool = False  # the parameters were fitted on this run (in-sample figures)


@dataclass(frozen=True)
class DefectRow:
    run_id: str
    chainage_m: float
    amplitude_mm: float
    peak_mm: float
    length_m: float
    speed_band: str
    severity: str
    status: str = "confirmed"  # estimator.defects: confirmed | unconfirmed | masked
    mask_reason: str | None = None


@dataclass(frozen=True)
class UnassessedRow:
    """A masked stretch of a run (estimator.unassessed)."""

    run_id: str
    chainage_start_m: float
    chainage_end_m: float
    reason: str
    searched_pct: float


@dataclass(frozen=True)
class AssessedRow:
    """What one run assessed: its masked stretches by reason, its sections and defects by status."""

    run_id: str
    length_m: float
    unassessed_m: float
    stretches: str  # by reason, e.g. "gap 5 (434 m), run edge 2 (74 m)"
    sections: int
    sections_not_graded: int
    confirmed: int
    unconfirmed: int
    masked: int


@dataclass(frozen=True)
class SectionRow:
    run_id: str
    chainage_start_m: float
    chainage_end_m: float
    coverage_pct: float
    sd_mm: float | None
    reference_sd_mm: float | None
    quality_class: str | None
    reference_quality_class: str | None
    status: str = "assessed"  # estimator.sections: assessed | partly_assessed | not_graded
    unassessed_reasons: str | None = None


@dataclass(frozen=True)
class Figure:
    heading: str
    caption: str
    png: Path


@dataclass(frozen=True)
class ReportDoc:
    title: str
    meta: list[tuple[str, str]]
    table4: list[Table4Row]
    figures: list[Figure]
    sections: list[SectionRow]
    defects: list[DefectRow]
    provenance: list[tuple[str, dict[str, Any]]]  # (run id, what produced it)
    limits_example: bool
    limits_source: str
    notes: list[str] = field(default_factory=list)
    candidates: list[DefectRow] = field(default_factory=list)  # status masked: not measured
    unassessed: list[UnassessedRow] = field(default_factory=list)
    assessed: list[AssessedRow] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)  # shown boxed, at the top (runs left out)


_CSS = """
body{font-family:system-ui,-apple-system,Segoe UI,Helvetica,Arial,sans-serif;margin:2rem auto;max-width:1180px;
color:#222;line-height:1.4;padding:0 1rem}
h1{font-size:1.6rem;margin-bottom:.2rem}h2{font-size:1.2rem;margin-top:2rem;border-bottom:1px solid #ccc}
table{border-collapse:collapse;margin:.5rem 0;font-size:.88rem}
th,td{border:1px solid #ccc;padding:.2rem .5rem;text-align:right}th{background:#f2f2f2}
td.l,th.l{text-align:left}
.meta td{text-align:left}.warn{background:#fff4d6;border:1px solid #e0b000;padding:.5rem .8rem;margin:1rem 0}
figure{margin:1rem 0}figure img{max-width:100%;border:1px solid #eee}figcaption{font-size:.85rem;color:#555}
pre{background:#f7f7f7;padding:.6rem;overflow-x:auto;font-size:.78rem;max-height:28rem}
.st-unconfirmed td:last-child,.st-masked td:last-child{font-style:italic}
.sev-alert{background:#fff1c2}.sev-intervention{background:#ffd2a8}.sev-immediate_action{background:#ffb0b0}
"""


def _f(v: float | None, fmt: str, none: str = "–") -> str:
    return none if v is None else fmt.format(v)


def _img(png: Path, alt: str) -> str:
    data = base64.b64encode(Path(png).read_bytes()).decode("ascii")
    return f'<img alt="{html.escape(alt)}" src="data:image/png;base64,{data}">'


def _table(
    headers: list[str], rows: list[list[str]], left: int = 1, row_class: list[str] | None = None
) -> str:
    def cell(tag: str, i: int, v: str) -> str:
        return f"<{tag}{' class=l' if i < left else ''}>{v}</{tag}>"

    out = ["<table><tr>" + "".join(cell("th", i, html.escape(h)) for i, h in enumerate(headers)) + "</tr>"]
    for k, r in enumerate(rows):
        cls = f' class="{row_class[k]}"' if row_class and row_class[k] else ""
        out.append(f"<tr{cls}>" + "".join(cell("td", i, html.escape(v)) for i, v in enumerate(r)) + "</tr>")
    out.append("</table>")
    return "\n".join(out)


def _table4(rows: list[Table4Row]) -> str:
    return _table(
        [
            "run",
            "speed",
            "length, duration",
            "residual [mm]",
            "RMSE [mm]",
            "R",
            "R²",
            "lag [m]",
            "masked",
            "model",
            "parameters",
        ],
        [
            [
                f"{r.run_id} (calibration)" if r.calibration else r.run_id,
                f"{_f(r.speed_kmh, '{:.0f}')} ± {_f(r.speed_spread_kmh, '{:.0f}')} km/h",
                f"{r.length_km:.1f} km, {_f(r.duration_s, '{:.0f}')} s",
                _f(r.mean_abs_residual_mm, "{:.3f}"),
                _f(r.rmse_mm, "{:.3f}"),
                _f(r.r, "{:.3f}"),
                _f(r.r2, "{:.3f}"),
                _f(r.lag_m, "{:+.2f}"),
                _f(r.masked_share, "{:.1%}"),
                r.model,
                r.params_source,
            ]
            for r in rows
        ],
        left=1,
    )


def _section_status(s: SectionRow) -> str:
    st = s.status.replace("_", " ")
    return f"{st} ({s.unassessed_reasons.replace('_', ' ')})" if s.unassessed_reasons else st


def _defect_table(rows: list[DefectRow]) -> str:
    return _table(
        [
            "run",
            "chainage [m]",
            "amplitude [mm]",
            "peak [mm]",
            "length [m]",
            "speed band",
            "severity",
            "status",
        ],
        [
            [
                d.run_id,
                f"{d.chainage_m:.1f}",
                f"{d.amplitude_mm:.2f}",
                f"{d.peak_mm:+.2f}",
                f"{d.length_m:.1f}",
                d.speed_band,
                d.severity.replace("_", " "),
                d.status + (f" ({d.mask_reason.replace('_', ' ')})" if d.mask_reason else ""),
            ]
            for d in rows
        ],
        row_class=[f"sev-{d.severity} st-{d.status}" for d in rows],
    )


def render_html(doc: ReportDoc, out: Path) -> Path:
    """Write ``doc`` as one self-contained HTML file at ``out`` (atomic)."""
    parts = [
        "<!doctype html>",
        '<html lang="en"><head><meta charset="utf-8">',
        f"<title>{html.escape(doc.title)}</title><style>{_CSS}</style></head><body>",
        f"<h1>{html.escape(doc.title)}</h1>",
        _table(["", ""], [[k, v] for k, v in doc.meta]).replace("<table>", '<table class="meta">', 1),
    ]
    if doc.limits_example:
        parts.append(
            '<div class="warn"><b>Severities and quality classes use trackforce\'s EXAMPLE limit table</b> '
            f"({html.escape(doc.limits_source)})"
            + (
                ""
                if "EN 13848-5" in doc.limits_source
                else ": they are not EN 13848-5's values nor any infrastructure manager's limits"
            )
            + ". Pass your own table with <code>--limits</code>.</div>"
        )
    parts += [f'<div class="warn">{html.escape(w)}</div>' for w in doc.warnings]
    parts += [f"<p>{html.escape(n)}</p>" for n in doc.notes]
    parts += [
        "<h2>Error analysis (the layout of the paper's Table 4)</h2>",
        "<p>residual = mean of ||measured| − |estimated||; RMSE, Pearson R and R² between the "
        "band-passed optical reference and the estimate, after the best lag within ±10 m.</p>",
        _table4(doc.table4),
    ]
    if any(r.calibration for r in doc.table4):
        parts.append(
            "<p>(calibration): the vehicle parameters were fitted on this run, so its figures "
            "are in-sample, not a validation (the paper's Table 4 marks its run 1 the same way); the other "
            "runs say how well the calibration transfers.</p>"
        )
    for f in doc.figures:
        parts.append(f"<h2>{html.escape(f.heading)}</h2>")
        parts.append(
            f"<figure>{_img(f.png, f.heading)}<figcaption>{html.escape(f.caption)}</figcaption></figure>"
        )
    if doc.assessed:
        parts.append("<h2>What each run assessed</h2>")
        parts.append(
            "<p>Not assessed: the masked stretches of the run, by reason (low speed: a stop or a crawl; "
            "run edge: its first or last stretch; gap: a dropout, the settling after it and the "
            "band-pass's reach); no defect listed there is not no defect. Sections below the limit "
            "table's coverage get no grade. Defects: confirmed (valid estimate), unconfirmed (runs "
            "into a masked stretch), masked (candidates found inside one, not measured).</p>"
        )
        parts.append(
            _table(
                [
                    "run",
                    "length [m]",
                    "not assessed [m]",
                    "share",
                    "stretches",
                    "sections (not graded)",
                    "defects confirmed",
                    "unconfirmed",
                    "masked",
                ],
                [
                    [
                        r.run_id,
                        f"{r.length_m:.0f}",
                        f"{r.unassessed_m:.0f}",
                        f"{r.unassessed_m / r.length_m:.1%}" if r.length_m > 0 else "–",
                        r.stretches or "none",
                        f"{r.sections} ({r.sections_not_graded})",
                        f"{r.confirmed}",
                        f"{r.unconfirmed}",
                        f"{r.masked}",
                    ]
                    for r in doc.assessed
                ],
            )
        )
    if doc.sections:
        parts.append("<h2>Sections (200 m)</h2>")
        parts.append(
            _table(
                [
                    "run",
                    "from [m]",
                    "to [m]",
                    "coverage",
                    "SD est. [mm]",
                    "SD ref. [mm]",
                    "class est.",
                    "class ref.",
                    "status",
                ],
                [
                    [
                        s.run_id,
                        f"{s.chainage_start_m:.0f}",
                        f"{s.chainage_end_m:.0f}",
                        f"{s.coverage_pct:.0f} %",
                        _f(s.sd_mm, "{:.3f}"),
                        _f(s.reference_sd_mm, "{:.3f}"),
                        s.quality_class or "–",
                        s.reference_quality_class or "–",
                        _section_status(s),
                    ]
                    for s in doc.sections
                ],
            )
        )
    if doc.unassessed:
        parts.append("<h2>Not assessed</h2>")
        parts.append(
            "<p>Stretches where the estimate is masked: nothing is said about the track there (no "
            "defect listed is not no defect). low speed: a stop or a crawl; run edge: the run's first "
            "or last stretch; gap: a dropout in the recording, the model's settling after it and the "
            "band-pass's reach. Searched: the share looked through for candidate defects in the "
            "estimator's unvalidated level.</p>"
        )
        parts.append(
            _table(
                ["run", "from [m]", "to [m]", "length [m]", "reason", "searched"],
                [
                    [
                        u.run_id,
                        f"{u.chainage_start_m:.2f}",
                        f"{u.chainage_end_m:.2f}",
                        f"{u.chainage_end_m - u.chainage_start_m:.2f}",
                        u.reason.replace("_", " "),
                        f"{u.searched_pct:.0f} %",
                    ]
                    for u in doc.unassessed
                ],
            )
        )
    parts.append("<h2>Worst isolated defects</h2>")
    if doc.defects:
        parts.append(
            "<p>Status: confirmed, all in valid estimate; unconfirmed, it runs into a masked stretch "
            "(its peak may be inside: the amplitude is a lower bound).</p>"
        )
        parts.append(_defect_table(doc.defects))
    else:
        parts.append("<p>No isolated defect above the detection threshold.</p>")
    if doc.candidates:
        parts.append("<h2>Candidate defects in masked stretches (not measured)</h2>")
        parts.append(
            "<p>Exceedances whose peak lies inside a masked stretch, found in the estimator's own level "
            "there (the model settling after a dropout, the band-pass's reach): not validated, so a "
            "candidate to check on the track or in the optical record, not a measurement.</p>"
        )
        parts.append(_defect_table(doc.candidates))
    parts.append("<h2>Provenance</h2>")
    for run_id, prov in doc.provenance:
        parts.append(f"<h3>{html.escape(run_id)}</h3>")
        flat = [[k, v if isinstance(v, str) else json.dumps(v)] for k, v in prov.items() if k != "steps"]
        parts.append(_table(["", ""], flat).replace("<table>", '<table class="meta">', 1))
        if "steps" in prov:
            parts.append(f"<pre>{html.escape(json.dumps(prov['steps'], indent=1))}</pre>")
    parts.append("</body></html>")
    return atomic.write_text(Path(out), "\n".join(parts))
