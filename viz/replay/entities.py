"""The entity paths of a trackforce replay, their display names and colours:
one table, used by the sender, the blueprint and the tests."""

from __future__ import annotations

APP_ID = "trackforce"
TIMELINE = "chainage_mm"  # integer millimetres of chainage (Rerun indexes cannot be float)
TIME = "time"  # the run clock (duration since the run's first sample), for time-domain channels

Colour = tuple[int, int, int] | tuple[int, int, int, int]

# path -> (display name, colour)
SERIES: dict[str, tuple[str, Colour]] = {
    "profile/measured": ("measured (optical TG)", (40, 110, 220)),
    "profile/estimated": ("estimated (IWS)", (230, 90, 30)),
    "profile/masked": ("masked: no estimate", (150, 150, 150, 150)),
    "residual": ("|measured| - |estimated|", (110, 110, 110)),
    "sections/sd_estimated": ("estimated: SD per section", (230, 90, 30)),
    "sections/sd_measured": ("measured: SD per section", (40, 110, 220)),
    # the section statuses (estimator.sections) as bars on the zero line of the whole-run view
    "sections/partly_assessed": ("partly assessed section (graded on the part assessed)", (240, 170, 0, 170)),
    "sections/not_graded": ("not graded section (too little valid estimate)", (200, 40, 40, 170)),
    "forces/Q_fR": ("Q_fR front right", (200, 60, 60)),
    "forces/Q_fL": ("Q_fL front left", (60, 150, 60)),
    "forces/Q_rR": ("Q_rR rear right", (150, 80, 200)),
    "forces/Q_rL": ("Q_rL rear left", (40, 160, 170)),
    "force_sum": ("sum of the four forces", (60, 60, 60)),
    "speed_kmh": ("speed [km/h]", (60, 160, 60)),
}

# severity (schemas.limits.Severity values) -> colour of its defect markers and events
SEVERITY_COLOURS: dict[str, Colour] = {
    "below_alert": (140, 140, 140),
    "alert": (240, 190, 0),
    "intervention": (245, 120, 0),
    "immediate_action": (215, 0, 0),
}
# the events' levels (TextLog levels are free text; the Events view filters on them):
# a measured defect by its severity, a candidate in a masked stretch at alert or
# worse, anything below alert, a masked stretch, a section not wholly assessed
SEVERITY_LEVEL = {
    "below_alert": "MINOR",
    "alert": "ALERT",
    "intervention": "INTERVENTION",
    "immediate_action": "IMMEDIATE",
}
CANDIDATE_LEVEL = "CANDIDATE"
MASKED_LEVEL = "MASKED"
SECTION_LEVEL = "SECTION"
MINOR_LEVEL = SEVERITY_LEVEL["below_alert"]
# what the Events view lists when it opens: everything but the below-alert defects (the
# thousand of a 15 km run; the view's level filter shows them)
EVENT_LEVELS_SHOWN = [
    SEVERITY_LEVEL["immediate_action"],
    SEVERITY_LEVEL["intervention"],
    SEVERITY_LEVEL["alert"],
    CANDIDATE_LEVEL,
    MASKED_LEVEL,
    SECTION_LEVEL,
]

# a defect marker's shape by status (estimator.defects) and its entity name prefix
STATUS_MARKER = {"confirmed": "Diamond", "unconfirmed": "Square", "masked": "Cross"}
STATUS_PREFIX = {"confirmed": "", "unconfirmed": "unconfirmed_", "masked": "candidate_"}
STATUS_LABEL = {
    "confirmed": "defect",
    "unconfirmed": "defect running into a mask (amplitude a lower bound)",
    "masked": "candidate in a masked stretch",
}

DEFECTS = "profile/defects"  # + "/<status prefix><severity>": markers on the profile plot
EVENTS = "events"  # TextLog: defects and masked stretches at their chainage
POSITION = "position"  # TextDocument: chainage in km+m (and speed) at the cursor
DOCUMENT = "about"  # TextDocument: run metadata, metrics, provenance
MAP_TRACK = "map/track"  # GeoLineStrings: the whole GNSS track (static)
MAP_VEHICLE = "map/vehicle"  # GeoPoints: the vehicle's position at each fix
MAP_DEFECTS = "map/defects"  # GeoPoints: defects on the map (static), coloured by severity
SPECTRA = "spectra"  # + "/measured", "/estimated": BarCharts against wavelength
