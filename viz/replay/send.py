"""Draw a :class:`~viz.replay.content.ReplayRun` into a Rerun recording
stream: whole series with ``send_columns`` in pieces (bounded memory), on the
``chainage_mm`` timeline, and on the run clock (``time``) where the data has
one."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import astuple, dataclass, field

import numpy as np
import rerun as rr

from schemas.errors import ParameterError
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
from viz.replay.entities import (
    CANDIDATE_LEVEL,
    DEFECTS,
    DOCUMENT,
    EVENTS,
    MAP_DEFECTS,
    MAP_TRACK,
    MAP_VEHICLE,
    MASKED_LEVEL,
    MINOR_LEVEL,
    POSITION,
    SECTION_LEVEL,
    SERIES,
    SEVERITY_COLOURS,
    SEVERITY_LEVEL,
    SPECTRA,
    STATUS_LABEL,
    STATUS_MARKER,
    STATUS_PREFIX,
    TIME,
    TIMELINE,
    Colour,
)

PIECE_ROWS = 200_000  # rows per send_columns call (DESIGN: 1e5-1e6)
POSITION_STEP_M = 1.0  # the "at the cursor" label is refreshed every metre
MAP_TRACK_POINTS = 5000  # the static track line is thinned to this many vertices


def chainage_index(chainage_m: np.ndarray) -> np.ndarray:
    """Chainage [m] -> integer millimetres (Rerun indexes cannot be float)."""
    return np.rint(np.asarray(chainage_m, dtype=np.float64) * 1000.0).astype(np.int64)


def km_label(chainage_m: float) -> str:
    """Chainage as railways write it: ``km 12+105.0`` (12 105.0 m)."""
    sign = "-" if chainage_m < 0 else ""
    a = abs(chainage_m)
    km = int(a // 1000)
    return f"km {sign}{km}+{a - 1000 * km:05.1f}"


def _indexes(chainage_m: np.ndarray, time_ns: np.ndarray | None, a: int, b: int) -> list[rr.TimeColumn]:
    cols = [rr.TimeColumn(TIMELINE, sequence=chainage_index(chainage_m[a:b]))]
    if time_ns is not None:
        cols.append(rr.TimeColumn(TIME, duration=np.asarray(time_ns[a:b]).astype("timedelta64[ns]")))
    return cols


def send_scalars(
    rec: rr.RecordingStream,
    path: str,
    chainage_m: np.ndarray,
    values: np.ndarray,
    time_ns: np.ndarray | None = None,
) -> None:
    """One scalar series against chainage (and the run clock), in pieces."""
    v = np.asarray(values, dtype=np.float64)
    if v.shape != np.shape(chainage_m):
        raise ParameterError(f"series {path}: shape {v.shape}, chainage {np.shape(chainage_m)}")
    for a in range(0, v.size, PIECE_ROWS):
        b = a + PIECE_ROWS
        rec.send_columns(
            path, indexes=_indexes(chainage_m, time_ns, a, b), columns=rr.Scalars.columns(scalars=v[a:b])
        )


def style_line(rec: rr.RecordingStream, path: str, width: float = 1.5, **kw: object) -> None:
    name, colour = SERIES.get(path, (path, (200, 200, 200)))
    rec.log(path, rr.SeriesLines(names=name, colors=[colour], widths=width, **kw), static=True)  # type: ignore[arg-type]


def send_profile(rec: rr.RecordingStream, p: ProfileSeries) -> None:
    x, t = p.chainage_m, p.time_ns
    if p.reference_mm is not None:
        style_line(rec, "profile/measured")
        send_scalars(rec, "profile/measured", x, p.reference_mm, t)
    style_line(rec, "profile/estimated")
    send_scalars(rec, "profile/estimated", x, p.estimate_mm, t)
    # the mask drawn as a thick grey bar on the zero line where there is no estimate
    style_line(rec, "profile/masked", width=6.0)
    send_scalars(rec, "profile/masked", x, np.where(p.valid, np.nan, 0.0), t)
    if p.residual_mm is not None:
        style_line(rec, "residual")
        send_scalars(rec, "residual", x, p.residual_mm, t)
    style_line(rec, "speed_kmh")
    send_scalars(rec, "speed_kmh", x, p.speed_kmh, t)


def send_forces(rec: rr.RecordingStream, f: ForceTrack) -> None:
    for name, values in f.forces_n.items():
        path = f"forces/{name}"
        label, colour = SERIES.get(path, (name, (120, 120, 120)))
        rec.log(path, rr.SeriesLines(names=f"{label} ({f.note})", colors=[colour], widths=1.0), static=True)
        send_scalars(rec, path, f.chainage_m, values / 1e3, f.time_ns)
    label, colour = SERIES["force_sum"]
    rec.log(
        "force_sum", rr.SeriesLines(names=f"{label} ({f.note})", colors=[colour], widths=1.0), static=True
    )
    send_scalars(rec, "force_sum", f.chainage_m, f.sum_n / 1e3, f.time_ns)


def send_sections(rec: rr.RecordingStream, s: SectionFigures) -> None:
    """The SD per section as steps, and the sections not wholly assessed as bars
    on the zero line (one entity per status), so that a view of the whole run
    shows where the run grades the track and where it does not."""
    if s.start_m.size == 0:
        return
    x = np.concatenate([s.start_m, s.end_m[-1:]])
    for path, sd in (
        ("sections/sd_estimated", s.sd_estimate_mm),
        ("sections/sd_measured", s.sd_reference_mm),
    ):
        if sd is None:
            continue
        style_line(rec, path, width=2.0, interpolation_mode="StepAfter")
        send_scalars(rec, path, x, np.concatenate([sd, sd[-1:]]))
    status = np.array(s.status, dtype=object)
    for name in ("partly_assessed", "not_graded"):
        sel = status == name
        if not sel.any():
            continue
        path = f"sections/{name}"
        style_line(rec, path, width=9.0, interpolation_mode="StepAfter")
        bar = np.where(sel, 0.0, np.nan)
        send_scalars(rec, path, x, np.concatenate([bar, [np.nan]]))


_STATUS_NOTE = {
    "unconfirmed": "; runs into a masked stretch: the amplitude is a lower bound",
    "masked": "; in a masked stretch: the model's own output, not a measurement",
}
MARKER_SIZE = {"below_alert": 3.0}  # every other severity: DEFECT_MARKER_SIZE
DEFECT_MARKER_SIZE = 7.0


def send_defects(rec: rr.RecordingStream, d: DefectList) -> None:
    """Defect markers on the profile plot, one entity per status and severity
    (``DEFECTS/<status prefix><severity>``): confirmed ones as diamonds,
    unconfirmed ones (running into a masked stretch) as squares, candidates in
    masked stretches as crosses; below alert small.  Their events:
    :func:`defect_events`."""
    sev = np.array(d.severity, dtype=object)
    status = np.array(d.status, dtype=object)
    for name, colour in SEVERITY_COLOURS.items():
        for st, prefix in STATUS_PREFIX.items():
            sel = (sev == name) & (status == st)
            if not sel.any():
                continue
            path = f"{DEFECTS}/{prefix}{name}"
            rec.log(
                path,
                rr.SeriesPoints(
                    names=f"{STATUS_LABEL[st]}: {name.replace('_', ' ')}",
                    colors=[colour],
                    markers=getattr(rr.components.MarkerShape, STATUS_MARKER[st]),
                    marker_sizes=MARKER_SIZE.get(name, DEFECT_MARKER_SIZE),
                ),
                static=True,
            )
            send_scalars(rec, path, d.chainage_m[sel], d.peak_mm[sel])


@dataclass
class Events:
    """Rows of the events log: chainage [m] (k,), texts, levels, colours."""

    chainage_m: list[float] = field(default_factory=list)
    texts: list[str] = field(default_factory=list)
    levels: list[str] = field(default_factory=list)
    colours: list[Colour] = field(default_factory=list)

    def add(
        self, chainage_m: Sequence[float], texts: list[str], levels: list[str], colours: list[Colour]
    ) -> None:
        self.chainage_m += [float(c) for c in chainage_m]
        self.texts += texts
        self.levels += levels
        self.colours += [_rgba(c) for c in colours]  # one shape for Arrow


def _rgba(c: Colour) -> Colour:
    return (c[0], c[1], c[2], c[3] if len(c) == 4 else 255)


def defect_events(d: DefectList) -> Events:
    """One event per defect: where, peak, amplitude, severity and status."""
    texts = [
        f"{'candidate defect' if st == 'masked' else 'defect'} at {km_label(c)}: {pk:+.2f} mm "
        f"({'dip' if pk < 0 else 'hump'}), amplitude {a:.2f} mm, {s.replace('_', ' ')}, {st} ({d.limits_note})"
        + _STATUS_NOTE.get(st, "")
        for c, pk, a, s, st in zip(d.chainage_m, d.peak_mm, d.amplitude_mm, d.severity, d.status, strict=True)
    ]
    ev = Events()
    ev.add(
        d.chainage_m.tolist(),
        texts,
        [_defect_level(s, st) for s, st in zip(d.severity, d.status, strict=True)],
        [SEVERITY_COLOURS.get(s, (200, 200, 200)) for s in d.severity],
    )
    return ev


def _defect_level(severity: str, status: str) -> str:
    """An event's level: below alert MINOR; a candidate in a masked stretch CANDIDATE;
    a measured defect its severity (ALERT, INTERVENTION, IMMEDIATE)."""
    if severity == "below_alert":
        return MINOR_LEVEL
    if status == "masked":
        return CANDIDATE_LEVEL
    return SEVERITY_LEVEL.get(severity, severity.upper())


def mask_events(spans: Sequence[MaskSpan]) -> Events:
    """One event per masked stretch, at its start: where, how long, why."""
    texts = [
        f"masked {km_label(s.start_m)} to {km_label(s.end_m)} ({s.end_m - s.start_m:.1f} m): {s.reason}"
        + (f" [{s.code}]" if s.code else "")
        + (f"; searched for candidates: {s.searched_pct:.0f} %" if np.isfinite(s.searched_pct) else "")
        for s in spans
    ]
    ev = Events()
    ev.add([m.start_m for m in spans], texts, [MASKED_LEVEL] * len(spans), [(150, 150, 150)] * len(spans))
    return ev


_STATUS_WORDS = {"assessed": "assessed", "partly_assessed": "partly assessed", "not_graded": "not graded"}


def _section_text(s: SectionFigures, k: int) -> str:
    """One section in words: where, its status and coverage, SD and class (estimated, measured)."""
    st = s.status[k]
    head = f"section {s.start_m[k]:.0f}-{s.end_m[k]:.0f} m: {_STATUS_WORDS.get(st, st)}"
    cov = s.coverage_pct[k] if s.coverage_pct is not None else np.nan
    why = s.unassessed_reasons[k]
    if st != "assessed":
        head += f" ({cov:.0f} % valid" + (f"; not assessed: {why.replace(',', ', ')}" if why else "") + ")"
    sd = s.sd_estimate_mm[k]
    if not np.isfinite(sd):
        return head + ": no SD, no class (too little valid estimate)"
    text = f"{head}: SD {sd:.2f} mm, class {s.quality_class[k]}"
    if s.sd_reference_mm is not None and np.isfinite(s.sd_reference_mm[k]):
        ref_class = s.reference_class[k] if s.reference_class is not None else None
        text += f" (measured: SD {s.sd_reference_mm[k]:.2f} mm" + (
            f", class {ref_class})" if ref_class else ")"
        )
    return text


def section_events(s: SectionFigures) -> Events:
    """One event per section that is not wholly assessed, at its start."""
    sel = [k for k, st in enumerate(s.status) if st != "assessed"]
    colour = {
        "partly_assessed": SERIES["sections/partly_assessed"][1],
        "not_graded": SERIES["sections/not_graded"][1],
    }
    ev = Events()
    ev.add(
        s.start_m[sel].tolist(),
        [_section_text(s, k) for k in sel],
        [SECTION_LEVEL] * len(sel),
        [colour.get(s.status[k], (150, 150, 150)) for k in sel],
    )
    return ev


def send_events(rec: rr.RecordingStream, run: ReplayRun) -> None:
    """Every event of the run (defects, masked stretches, sections) in one
    ``send_columns``, in chainage order: Rerun 0.41's text log view showed the
    rows of a second chunk on the same entity with the first chunk's level
    (masked stretches listed as MINOR, seen in the served web viewer)."""
    ev = Events()
    if run.defects is not None:
        ev.add(*astuple(defect_events(run.defects)))
    ev.add(*astuple(mask_events(run.mask)))
    if run.sections is not None:
        ev.add(*astuple(section_events(run.sections)))
    if not ev.texts:
        return
    order = np.argsort(np.array(ev.chainage_m), kind="stable")
    rec.send_columns(
        EVENTS,
        indexes=[rr.TimeColumn(TIMELINE, sequence=chainage_index(np.array(ev.chainage_m)[order]))],
        columns=rr.TextLog.columns(
            text=[ev.texts[i] for i in order],
            level=[ev.levels[i] for i in order],
            color=[ev.colours[i] for i in order],
        ),
    )


def _mm(v: float) -> str:
    return f"{v:+.2f}" if math.isfinite(v) else "none"


_DEFECT_STATUS_WORDS = {
    "unconfirmed": "unconfirmed (runs into a mask)",
    "masked": "candidate in a masked stretch",
}


def _defect_words(d: DefectList, i: int) -> str:
    """A defect in words, after its chainage and distance: kind, peak, severity, status."""
    st, pk = d.status[i], float(d.peak_mm[i])
    kind = "dip" if pk < 0 else "hump"
    return f"{kind} {pk:+.2f} mm, {d.severity[i].replace('_', ' ')}, {_DEFECT_STATUS_WORDS.get(st, st)}"


def position_labels(run: ReplayRun) -> tuple[np.ndarray, list[str]]:
    """The "At the cursor" labels, every metre (chainage [m] (k,), markdown texts):
    the chainage in km+m, the speed, the estimate valid or masked (and why), the
    levels there, the section (status, SD, class) and the defects either side
    (with the next one at alert or worse).  The first label sits at the start of
    the timeline (a section or the forces may start before the profile), so the
    panel is never empty."""
    p = run.profile
    if p.chainage_m.size == 0:
        return np.zeros(0), []
    step = (
        max(int(round(POSITION_STEP_M / max(float(np.median(np.diff(p.chainage_m))), 1e-9))), 1)
        if p.chainage_m.size > 1
        else 1
    )
    rows = np.arange(0, p.chainage_m.size, step)
    where = p.chainage_m[rows].astype(np.float64)
    start = run.timeline_start_m()
    if start is not None and start < where[0] - 1e-6:  # before the profile: row 0's figures
        where = np.concatenate([[start], where])
        rows = np.concatenate([[0], rows])
    s, d = run.sections, run.defects
    sec_k = (
        np.searchsorted(s.start_m, where, side="right") - 1
        if s is not None and s.start_m.size
        else np.full(where.size, -1)
    )
    sec_text = [_section_text(s, k) for k in range(s.start_m.size)] if s is not None else []
    mask_a = np.array([m.start_m for m in run.mask], dtype=np.float64)
    mask_b = np.array([m.end_m for m in run.mask], dtype=np.float64)
    mask_j = np.searchsorted(mask_a, where, side="right") - 1
    mask_text = [
        f"**masked** {km_label(m.start_m)} to {km_label(m.end_m)} ({m.end_m - m.start_m:.1f} m): {m.reason}"
        for m in run.mask
    ]
    # the defects in chainage order, each in words once; per label only the distance changes
    if d is not None and d.chainage_m.size:
        order = np.argsort(d.chainage_m, kind="stable")
        worse = order[[d.severity[i] != "below_alert" for i in order]]
        dx, wx = d.chainage_m[order].astype(np.float64), d.chainage_m[worse].astype(np.float64)
        d_km = [km_label(float(c)) for c in d.chainage_m]
        d_words = [_defect_words(d, i) for i in range(d.chainage_m.size)]
    else:
        order = worse = np.zeros(0, dtype=np.int64)
        dx = wx = np.zeros(0)
        d_km, d_words = [], []
    nxt = np.searchsorted(dx, where, side="right")  # index (in chainage order) of the next defect
    nxt_worse = np.searchsorted(wx, where, side="right")
    nan = np.full(p.chainage_m.size, np.nan)
    ref = p.reference_mm if p.reference_mm is not None else nan
    res = p.residual_mm if p.residual_mm is not None else nan
    first = float(p.chainage_m[0])
    # per label, as Python floats (formatting numpy scalars costs several times more)
    ok = (p.valid & np.isfinite(p.estimate_mm))[rows].tolist()
    est_l, ref_l, res_l = (np.asarray(a, dtype=np.float64)[rows].tolist() for a in (p.estimate_mm, ref, res))
    speed_l = np.asarray(p.speed_kmh, dtype=np.float64)[rows].tolist()

    def defect(label: str, i: int, here_m: float) -> str:
        return f"- {label}: {d_km[i]} ({float(d.chainage_m[i]) - here_m:+.1f} m): {d_words[i]}"  # type: ignore[union-attr]

    texts = []
    for n, c in enumerate(where.tolist()):
        lines = [f"### {km_label(c)}"]
        valid = ok[n]
        head = f"{c:,.1f} m · {speed_l[n]:.0f} km/h · ".replace(",", " ")
        j = int(mask_j[n])
        before = n == 0 and c < first - 1e-6  # no level here: the profile starts further on
        if before:
            head += f"before the profile (it starts at {km_label(first)})"
        elif valid:
            head += "estimate valid"
        elif 0 <= j and c < mask_b[j] + 1e-6:
            head += mask_text[j]
        else:
            head += "**masked** (no estimate)"
        lines.append(f"- {head}")
        if not before and (valid or math.isfinite(ref_l[n])):
            e = est_l[n] if valid else math.nan
            lines.append(
                f"- level [mm]: estimated {_mm(e)} · measured {_mm(ref_l[n])} · residual {_mm(res_l[n])}"
            )
        k = int(sec_k[n])
        if 0 <= k < len(sec_text):
            lines.append(f"- {sec_text[k]}")
        b = int(nxt[n])
        if b > 0:
            lines.append(defect("previous defect", int(order[b - 1]), c))
        if b < dx.size:
            lines.append(defect("next defect", int(order[b]), c))
        w = int(nxt_worse[n])
        if w < wx.size and int(worse[w]) != (int(order[b]) if b < dx.size else -1):
            lines.append(defect("next at alert or worse", int(worse[w]), c))
        texts.append("\n".join(lines))
    return where, texts


def send_position(rec: rr.RecordingStream, chainage_m: np.ndarray, texts: list[str]) -> None:
    for a in range(0, len(texts), PIECE_ROWS):
        b = a + PIECE_ROWS
        rec.send_columns(
            POSITION,
            indexes=[rr.TimeColumn(TIMELINE, sequence=chainage_index(chainage_m[a:b]))],
            columns=rr.TextDocument.columns(text=texts[a:b], media_type=["text/markdown"] * len(texts[a:b])),
        )


def send_gnss(rec: rr.RecordingStream, g: GnssTrack, defects: DefectList | None = None) -> None:
    ok = np.isfinite(g.lat_deg) & np.isfinite(g.lon_deg)
    if not ok.any():
        return
    lat, lon = g.lat_deg[ok], g.lon_deg[ok]
    thin = np.unique(np.linspace(0, lat.size - 1, min(lat.size, MAP_TRACK_POINTS)).round().astype(np.int64))
    rec.log(
        MAP_TRACK,
        rr.GeoLineStrings(
            lat_lon=[np.column_stack([lat[thin], lon[thin]])],
            radii=rr.components.Radius.ui_points(2.0),
            colors=[(40, 110, 220)],
        ),
        static=True,
    )
    rec.log(
        MAP_VEHICLE,
        rr.GeoPoints.from_fields(radii=rr.components.Radius.ui_points(7.0), colors=[(230, 90, 30)]),
        static=True,
    )
    x, t = g.chainage_m[ok], g.time_ns[ok]
    for a in range(0, lat.size, PIECE_ROWS):
        b = a + PIECE_ROWS
        rec.send_columns(
            MAP_VEHICLE,
            indexes=_indexes(x, t, a, b),
            columns=rr.GeoPoints.columns(positions=np.column_stack([lat[a:b], lon[a:b]])),
        )
    shown = defects.measured() if defects is not None else np.zeros(0, dtype=bool)
    if defects is not None and shown.any():
        # a measured defect's place on the map: the fix nearest its chainage (fixes at
        # their own rate); candidates in masked stretches stay off the map
        order = np.argsort(x)
        j = order[np.clip(np.searchsorted(x[order], defects.chainage_m[shown]), 0, x.size - 1)]
        rec.log(
            MAP_DEFECTS,
            rr.GeoPoints(
                lat_lon=np.column_stack([lat[j], lon[j]]),
                radii=rr.components.Radius.ui_points(5.0),
                colors=[
                    SEVERITY_COLOURS.get(s, (200, 200, 200))
                    for s, m in zip(defects.severity, shown, strict=True)
                    if m
                ],
            ),
            static=True,
        )


def send_spectra(rec: rr.RecordingStream, s: SpectraBars) -> None:
    for name, values, colour in (
        ("measured", s.reference_mm, (40, 110, 220, 160)),
        ("estimated", s.estimate_mm, (230, 90, 30, 160)),
    ):
        if values is None:
            continue
        rec.log(
            f"{SPECTRA}/{name}",
            rr.BarChart(values, abscissa=s.wavelength_m, widths=s.width_m, color=colour),
            static=True,
        )


def send_document(rec: rr.RecordingStream, markdown: str) -> None:
    rec.log(DOCUMENT, rr.TextDocument(markdown, media_type=rr.MediaType.MARKDOWN), static=True)


def send_run(rec: rr.RecordingStream, run: ReplayRun) -> None:
    """Everything of one run.

    The first thing on the timeline is the chainage label where the estimate
    starts: a paused viewer puts its cursor at the start of the data it has when
    it first shows the timeline (Rerun 0.41's blueprint cannot place it), so a
    viewer that draws early opens on valid data.  The plots follow.  A viewer
    that has more when it first draws opens further back, where the labels
    (from the timeline's start, :func:`position_labels`) still say what is there."""
    x, texts = position_labels(run)
    first = run.first_valid_chainage_m()
    k = int(np.searchsorted(x, first)) if first is not None and len(texts) else -1
    if 0 <= k < len(texts):
        send_position(rec, x[k : k + 1], texts[k : k + 1])
    send_document(rec, run.document_md)
    send_profile(rec, run.profile)
    if run.forces is not None:
        send_forces(rec, run.forces)
    if run.sections is not None:
        send_sections(rec, run.sections)
    if run.defects is not None:
        send_defects(rec, run.defects)
    send_events(rec, run)
    if run.gnss is not None:
        send_gnss(rec, run.gnss, run.defects)
    if run.spectra is not None:
        send_spectra(rec, run.spectra)
    keep = np.ones(len(texts), dtype=bool)
    if 0 <= k < len(texts):
        keep[k] = False
    send_position(rec, x[keep], [t for t, ok in zip(texts, keep, strict=True) if ok])
