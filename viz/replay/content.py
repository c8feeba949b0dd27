"""What a replay shows, as plain arrays: the view stage fills these from the
run folder and the estimator's results; :mod:`viz.replay.send` only draws
them (viz computes nothing)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class ProfileSeries:
    """The profile grid (shape (n,), chainage increasing) and what lies on it."""

    chainage_m: np.ndarray
    estimate_mm: np.ndarray  # NaN where masked
    valid: np.ndarray
    speed_kmh: np.ndarray
    time_ns: np.ndarray | None = None  # run clock at each grid point (for the time timeline)
    reference_mm: np.ndarray | None = None  # optical TG, same band; None: no reference
    residual_mm: np.ndarray | None = None


@dataclass(frozen=True)
class MaskSpan:
    """A masked stretch [start_m, end_m) of the profile and why it is masked:
    ``reason`` in words, ``code`` the export's (``estimator.unassessed``:
    low_speed, run_edge, gap), ``searched_pct`` the share of it searched for
    candidate defects in the model's own output (NaN: not said)."""

    start_m: float
    end_m: float
    reason: str
    code: str = ""
    searched_pct: float = float("nan")


@dataclass(frozen=True)
class ForceTrack:
    """The four wheel forces and their sum [N] on the recording clock, shape (m,)."""

    time_ns: np.ndarray
    chainage_m: np.ndarray
    forces_n: dict[str, np.ndarray]
    sum_n: np.ndarray
    note: str  # how they were sampled for display (native rate, or decimated and how)


@dataclass(frozen=True)
class GnssTrack:
    time_ns: np.ndarray
    chainage_m: np.ndarray
    lat_deg: np.ndarray
    lon_deg: np.ndarray


@dataclass(frozen=True)
class SectionFigures:
    """Fixed sections, shape (k,); SD NaN where the coverage is too low."""

    start_m: np.ndarray
    end_m: np.ndarray
    sd_estimate_mm: np.ndarray
    sd_reference_mm: np.ndarray | None
    quality_class: list[str | None]
    length_m: float
    # estimator.sections: "assessed", "partly_assessed", "not_graded" (none given: assessed)
    status: list[str] = field(default_factory=list)
    coverage_pct: np.ndarray | None = None  # share of the section with a valid estimate [%]
    unassessed_reasons: list[str | None] = field(default_factory=list)  # why the rest is not assessed
    reference_class: list[str | None] | None = None  # the measured level's class

    def __post_init__(self) -> None:
        k = self.start_m.size
        if not self.status:
            object.__setattr__(self, "status", ["assessed"] * k)
        if not self.unassessed_reasons:
            object.__setattr__(self, "unassessed_reasons", [None] * k)
        if self.coverage_pct is None:
            object.__setattr__(self, "coverage_pct", np.full(k, 100.0))


@dataclass(frozen=True)
class DefectList:
    """Isolated defects, shape (k,); severity names from the limit table;
    status (estimator.defects): "confirmed", "unconfirmed" (it runs into a
    masked stretch: the amplitude a lower bound) or "masked" (a candidate found
    in the model's own output inside a masked stretch, not a measurement)."""

    chainage_m: np.ndarray
    peak_mm: np.ndarray
    amplitude_mm: np.ndarray
    severity: list[str]
    limits_note: str  # where the limits come from (e.g. "EXAMPLE values, not a standard")
    status: list[str] = field(default_factory=list)  # none given: every one confirmed

    def __post_init__(self) -> None:
        if not self.status:
            object.__setattr__(self, "status", ["confirmed"] * len(self.severity))

    def measured(self) -> np.ndarray:
        """Which defects are measured (confirmed or unconfirmed), shape (k,) bool."""
        return np.array([s != "masked" for s in self.status], dtype=bool)


@dataclass(frozen=True)
class SpectraBars:
    """Spectra (Welch PSD [mm² m]) of measured and estimated by wavelength [m], shape (k,)."""

    wavelength_m: np.ndarray
    width_m: np.ndarray
    reference_mm: np.ndarray | None
    estimate_mm: np.ndarray


@dataclass(frozen=True)
class ReplayRun:
    """Everything one run's recording holds."""

    run_id: str
    band: str
    profile: ProfileSeries
    mask: list[MaskSpan] = field(default_factory=list)
    forces: ForceTrack | None = None
    gnss: GnssTrack | None = None
    sections: SectionFigures | None = None
    defects: DefectList | None = None
    spectra: SpectraBars | None = None
    document_md: str = ""
    clock_origin_ns: int = 0  # the run clock's zero (first recording sample) in recording time [ns]

    def timeline_start_m(self) -> float | None:
        """The lowest chainage anything of the run sits at on the chainage timeline
        (a section starts at a multiple of its length, the forces with the bogie),
        where a viewer that loaded it whole puts its cursor."""
        xs = [self.profile.chainage_m]
        if self.sections is not None:
            xs.append(self.sections.start_m)
        if self.forces is not None:
            xs.append(self.forces.chainage_m)
        if self.gnss is not None:
            xs.append(self.gnss.chainage_m)
        if self.defects is not None:
            xs.append(self.defects.chainage_m)
        xs.append(np.array([m.start_m for m in self.mask], dtype=np.float64))
        found = [float(np.nanmin(a)) for a in xs if np.size(a) and np.isfinite(a).any()]
        return min(found) if found else None

    def first_valid_chainage_m(self) -> float | None:
        """Where a fresh viewer's cursor should sit: the first valid estimate."""
        ok = np.flatnonzero(self.profile.valid & np.isfinite(self.profile.estimate_mm))
        return float(self.profile.chainage_m[ok[0]]) if ok.size else None


@dataclass(frozen=True)
class LiveChunk:
    """What one chunk of a live replay adds: the vehicle's new samples and the
    estimate points the streaming estimator completed (behind the vehicle).

    ``available_ns`` is the run time at which the estimate points became
    known (the chunk's last sample): they are logged at that time on the
    ``time`` timeline, so the delay behind the vehicle stays visible."""

    forces: ForceTrack
    available_ns: int
    vehicle_chainage_m: float
    speed_chainage_m: np.ndarray
    speed_kmh: np.ndarray
    estimate_chainage_m: np.ndarray
    estimate_mm: np.ndarray
    valid: np.ndarray
    reference_chainage_m: np.ndarray  # the optical TG (on board too), up to the vehicle
    reference_mm: np.ndarray
    gnss: GnssTrack | None = None
    status: str = ""  # before the first estimate: when it will start and why (empty after)
    # the newest estimate bin so far (this chunk's or an earlier one's) and whether it is valid
    estimate_upto_m: float | None = None
    upto_valid: bool = False
