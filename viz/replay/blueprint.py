"""The replay's layout, declared once as data.

Left, along the line: measured vs estimated level (with the mask and the
defects) on top; the residual and the per-section SD; the four forces,
their sum and the speed.  Right: the chainage at the cursor, the GNSS map
with the vehicle, the events (defects, masked stretches), and the run's
document and spectra.  Every plot shows a window of a few hundred metres
around the cursor (``TimeAxis(view_range=...)``, cursor-relative), not the
whole line squeezed into one view.
"""

from __future__ import annotations

from dataclasses import dataclass

import rerun as rr
import rerun.blueprint as rrb

from viz.replay.entities import DEFECTS, DOCUMENT, EVENTS, POSITION, SPECTRA, TIMELINE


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


REPLAY_WINDOW = Window(150.0, 250.0)
# live: the estimate appears behind the vehicle (the cursor follows the vehicle)
LIVE_WINDOW = Window(350.0, 50.0)


def _series(origin: str, name: str, window: Window, contents: list[str] | None = None) -> rrb.TimeSeriesView:
    return rrb.TimeSeriesView(
        origin=origin,
        contents=contents or "$origin/**",
        name=name,
        axis_x=window.axis(),
        plot_legend=rrb.PlotLegend("LeftTop"),
    )


def blueprint(band: str = "D1", *, live: bool = False) -> rrb.Blueprint:
    """The replay layout (``live``: the cursor follows the newest data, window looking back)."""
    w = LIVE_WINDOW if live else REPLAY_WINDOW
    along = rrb.Vertical(
        _series(
            "/profile",
            f"Longitudinal level {band} [mm]: measured, estimated, mask, defects",
            w,
            ["$origin/**", f"/{DEFECTS}/**"],
        ),
        rrb.Horizontal(
            _series("/residual", "Residual [mm]", w),
            _series("/sections", "Section SD [mm]", w),
        ),
        rrb.Horizontal(
            _series("/forces", "Wheel forces [kN]", w),
            _series("/force_sum", "Sum of forces [kN]", w),
            _series("/speed_kmh", "Speed [km/h]", w),
        ),
        row_shares=[3, 1.4, 1.4],
        name="Along the line",
    )
    side = rrb.Vertical(
        rrb.TextDocumentView(origin=f"/{POSITION}", name="At the cursor"),
        rrb.MapView(origin="/map", name="GNSS track"),
        rrb.TextLogView(origin=f"/{EVENTS}", name="Events (defects, masked stretches)"),
        rrb.Tabs(
            rrb.TextDocumentView(origin=f"/{DOCUMENT}", name="Run"),
            rrb.BarChartView(origin=f"/{SPECTRA}", name=f"Spectra {band}: PSD [mm² m] vs wavelength [m]"),
        ),
        row_shares=[0.5, 2, 1.5, 2],
    )
    return rrb.Blueprint(
        rrb.Horizontal(along, side, column_shares=[3, 1]),
        rrb.TimePanel(timeline=TIMELINE, play_state="following" if live else "paused", state="collapsed"),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
    )
