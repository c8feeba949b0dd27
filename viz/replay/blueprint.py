"""The replay's layout, declared once as data.

Left, along the line: measured vs estimated level (with the mask and the
defects) on top; under it the whole run (section SD and statuses, masked
stretches, defects at alert or worse: where to go); the residual and the
speed; the four forces and their sum.  Right: what is at the cursor, the
events (defects, candidates, masked stretches, sections not wholly
assessed), and in tabs the GNSS map, the run's document and the spectra.
Every plot but the whole-run one shows a window of a few hundred metres
around the cursor (``TimeAxis(view_range=...)``, cursor-relative).
"""

from __future__ import annotations

from dataclasses import dataclass

import rerun as rr
import rerun.blueprint as rrb

from viz.replay.entities import (
    DEFECTS,
    DOCUMENT,
    EVENT_LEVELS_SHOWN,
    EVENTS,
    POSITION,
    SPECTRA,
    STATUS_PREFIX,
    TIMELINE,
)


@dataclass(frozen=True)
class Window:
    """The plotted stretch around the cursor [m]: ``behind`` before it, ``ahead`` after it."""

    behind_m: float = 150.0
    ahead_m: float = 250.0

    def axis(self) -> rrb.archetypes.TimeAxis:
        return rrb.archetypes.TimeAxis(
            view_range=rr.TimeRange(
                start=rrb.TimeRangeBoundary.cursor_relative(seq=-round(self.behind_m * 1000)),
                end=rrb.TimeRangeBoundary.cursor_relative(seq=round(self.ahead_m * 1000)),
            )
        )


# the whole timeline: without it a view with no window follows the cursor closely
WHOLE_RUN = rrb.archetypes.TimeAxis(
    view_range=rr.TimeRange(start=rrb.TimeRangeBoundary.infinite(), end=rrb.TimeRangeBoundary.infinite())
)

# Rerun 0.41's timelines are integer sequences (or times) without a unit of their own
# (rerun-io/rerun#7290, #7463): the x axis reads "#12 010 500", chainage in mm; each plot
# along the line says so in its name, the main one with how to read it
X_MM = "x: chainage mm"
X_MM_READ = "x: chainage mm (#12 010 500 = km 12+010.5)"

REPLAY_WINDOW = Window(150.0, 250.0)
# live: the estimate appears behind the vehicle (the cursor follows the vehicle)
LIVE_WINDOW = Window(350.0, 50.0)


def _series(
    origin: str, name: str, window: Window | None, contents: list[str] | None = None, *, legend: bool = True
) -> rrb.TimeSeriesView:
    """A plot along the line: ``window`` around the cursor, or None for the whole run."""
    return rrb.TimeSeriesView(
        origin=origin,
        contents=contents or "$origin/**",
        name=name,
        axis_x=window.axis() if window is not None else WHOLE_RUN,
        plot_legend=rrb.PlotLegend("LeftTop", visible=legend),
    )


# the whole-run view: the sections (SD, and bars where not wholly assessed), the masked
# stretches and the defects at alert or worse (the below-alert ones would cover it)
OVERVIEW_CONTENTS = [
    "/sections/**",
    "/profile/masked",
    f"/{DEFECTS}/**",
    *(f"- /{DEFECTS}/{prefix}below_alert" for prefix in STATUS_PREFIX.values()),
]


def blueprint(band: str = "D1", *, live: bool = False) -> rrb.Blueprint:
    """The replay layout (``live``: the cursor follows the newest data, window looking back)."""
    w = LIVE_WINDOW if live else REPLAY_WINDOW
    along = rrb.Vertical(
        _series(
            "/profile",
            f"Longitudinal level {band} [mm] · {X_MM_READ}: measured, estimated, mask, defects",
            w,
            ["$origin/**", f"/{DEFECTS}/**"],
        ),
        _series(
            "/",
            f"Whole run · {X_MM}: section SD [mm], partly assessed (amber) and not graded (red) "
            "sections, masked (grey), defects at alert or worse; drag the cursor here",
            None,
            OVERVIEW_CONTENTS,
            legend=False,
        ),
        rrb.Horizontal(
            _series("/residual", f"Residual [mm] · {X_MM}", w),
            _series("/speed_kmh", f"Speed [km/h] · {X_MM}", w),
        ),
        rrb.Horizontal(
            _series("/forces", f"Wheel forces [kN] · {X_MM}", w),
            _series("/force_sum", f"Sum of forces [kN] · {X_MM}", w),
        ),
        row_shares=[3, 1.3, 1.1, 1.1],
        name="Along the line",
    )
    side = rrb.Vertical(
        rrb.TextDocumentView(origin=f"/{POSITION}", name="At the cursor"),
        rrb.TextLogView(
            origin=f"/{EVENTS}",
            name="Events (defects at alert or worse, candidates, masked stretches, sections)",
            rows=rrb.archetypes.TextLogRows(filter_by_log_level=EVENT_LEVELS_SHOWN),
            # every event is on /events: its entity path column says nothing
            columns=rrb.archetypes.TextLogColumns(
                text_log_columns=[
                    rrb.encodings.TextLogColumn("LogLevel"),
                    rrb.encodings.TextLogColumn("Body"),
                    rrb.encodings.TextLogColumn("EntityPath", visible=False),
                ]
            ),
        ),
        rrb.Tabs(
            rrb.MapView(origin="/map", name="GNSS track"),
            rrb.TextDocumentView(origin=f"/{DOCUMENT}", name="Run"),
            rrb.BarChartView(origin=f"/{SPECTRA}", name=f"Spectra {band}: PSD [mm² m] vs wavelength [m]"),
        ),
        row_shares=[2.2, 1.6, 1.6],
    )
    return rrb.Blueprint(
        rrb.Horizontal(along, side, column_shares=[3, 1.15]),
        rrb.TimePanel(timeline=TIMELINE, play_state="following" if live else "paused", state="collapsed"),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
    )
