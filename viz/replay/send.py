"""Draw a :class:`~viz.replay.content.ReplayRun` into a Rerun recording
stream: whole series with ``send_columns`` in pieces (bounded memory), on the
``chainage_mm`` timeline, and on the run clock (``time``) where the data has
one."""

from __future__ import annotations

from collections.abc import Sequence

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
    DEFECTS,
    DOCUMENT,
    EVENTS,
    MAP_DEFECTS,
    MAP_TRACK,
    MAP_VEHICLE,
    POSITION,
    SERIES,
    SEVERITY_COLOURS,
    SEVERITY_LEVEL,
    SPECTRA,
    TIME,
    TIMELINE,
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


_STATUS_NOTE = {
    "unconfirmed": "; runs into a masked stretch: the amplitude is a lower bound",
    "masked": "; in a masked stretch: the model's own output, not a measurement",
}


def send_defects(rec: rr.RecordingStream, d: DefectList) -> None:
    """Defect markers on the profile plot, one entity per severity: measured
    ones (confirmed, unconfirmed) as diamonds under ``DEFECTS/<severity>``,
    candidates in masked stretches (status "masked") as crosses under
    ``DEFECTS/candidate_<severity>``; and one event each."""
    sev = np.array(d.severity, dtype=object)
    measured = d.measured()
    for name, colour in SEVERITY_COLOURS.items():
        for kind, sel, label, marker in (
            ("", (sev == name) & measured, "defect", rr.components.MarkerShape.Diamond),
            (
                "candidate_",
                (sev == name) & ~measured,
                "candidate in a masked stretch",
                rr.components.MarkerShape.Cross,
            ),
        ):
            if not sel.any():
                continue
            path = f"{DEFECTS}/{kind}{name}"
            rec.log(
                path,
                rr.SeriesPoints(
                    names=f"{label}: {name.replace('_', ' ')}",
                    colors=[colour],
                    markers=marker,
                    marker_sizes=6.0,
                ),
                static=True,
            )
            send_scalars(rec, path, d.chainage_m[sel], d.peak_mm[sel])
    texts = [
        f"{'candidate defect' if st == 'masked' else 'defect'} at {km_label(c)}: {pk:+.2f} mm "
        f"({'dip' if pk < 0 else 'hump'}), amplitude {a:.2f} mm, {s.replace('_', ' ')} ({d.limits_note})"
        + _STATUS_NOTE.get(st, "")
        for c, pk, a, s, st in zip(d.chainage_m, d.peak_mm, d.amplitude_mm, d.severity, d.status, strict=True)
    ]
    _send_events(
        rec,
        d.chainage_m,
        texts,
        [SEVERITY_LEVEL.get(s, "INFO") if m else "INFO" for s, m in zip(d.severity, measured, strict=True)],
        [SEVERITY_COLOURS.get(s, (200, 200, 200)) for s in d.severity],
    )


def send_mask_events(rec: rr.RecordingStream, spans: Sequence[MaskSpan]) -> None:
    if not spans:
        return
    x = np.array([s.start_m for s in spans])
    texts = [
        f"masked {km_label(s.start_m)} to {km_label(s.end_m)} ({s.end_m - s.start_m:.1f} m): {s.reason}"
        for s in spans
    ]
    _send_events(rec, x, texts, ["INFO"] * len(spans), [(150, 150, 150)] * len(spans))


def _send_events(
    rec: rr.RecordingStream, chainage_m: np.ndarray, texts: list[str], levels: list[str], colours: list
) -> None:
    if not texts:
        return
    rec.send_columns(
        EVENTS,
        indexes=[rr.TimeColumn(TIMELINE, sequence=chainage_index(chainage_m))],
        columns=rr.TextLog.columns(text=texts, level=levels, color=colours),
    )


def position_labels(run: ReplayRun) -> tuple[np.ndarray, list[str]]:
    """Short markdown labels every metre (chainage [m] (k,), texts): the chainage
    in km+m, the speed, whether the estimate is valid, and the section there."""
    p = run.profile
    if p.chainage_m.size == 0:
        return np.zeros(0), []
    step = (
        max(int(round(POSITION_STEP_M / max(float(np.median(np.diff(p.chainage_m))), 1e-9))), 1)
        if p.chainage_m.size > 1
        else 1
    )
    rows = np.arange(0, p.chainage_m.size, step)
    s = run.sections
    texts = []
    for i in rows.tolist():
        c = float(p.chainage_m[i])
        state = "estimate valid" if p.valid[i] else "masked (no estimate)"
        line = f"### {km_label(c)}\n{c:,.1f} m · {p.speed_kmh[i]:.0f} km/h · {state}".replace(",", " ")
        if s is not None and s.start_m.size:
            k = int(np.searchsorted(s.start_m, c, side="right")) - 1
            if 0 <= k < s.start_m.size:
                sd = s.sd_estimate_mm[k]
                cls = s.quality_class[k]
                figure = f"SD {sd:.2f} mm, class {cls}" if np.isfinite(sd) else "too little valid estimate"
                line += f"\n\nsection {s.start_m[k]:.0f}-{s.end_m[k]:.0f} m: {figure}"
        texts.append(line)
    return p.chainage_m[rows], texts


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
    viewer that draws early opens on valid data.  The plots follow."""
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
    send_mask_events(rec, run.mask)
    if run.gnss is not None:
        send_gnss(rec, run.gnss, run.defects)
    if run.spectra is not None:
        send_spectra(rec, run.spectra)
    keep = np.ones(len(texts), dtype=bool)
    if 0 <= k < len(texts):
        keep[k] = False
    send_position(rec, x[keep], [t for t, ok in zip(texts, keep, strict=True) if ok])
