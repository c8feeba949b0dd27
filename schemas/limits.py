"""The track limit table: isolated-defect limits and section quality classes
by speed band, loaded from TOML and validated.

The shipped table (``schemas/config/track_limits.toml``) holds **example
values** only: they are not EN 13848-5's (whose values are not reproduced
here) nor any infrastructure manager's.  Users replace them with their own
file; :attr:`TrackLimits.example` stays True for the shipped one, and every
output made with it says so.

The estimator takes a parsed :class:`TrackLimits`, never a file:

>>> limits = load_limits()            # the packaged example table
>>> limits.example
True
>>> limits.band_for(150.0).name
'120<V<=160'
>>> str(limits.band_for(150.0).severity(7.0))
'alert'
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field
from enum import StrEnum
from importlib import resources
from pathlib import Path
from typing import Any

from schemas.errors import ConfigError

__all__ = [
    "LIMITS_SCHEMA",
    "LIMITS_VERSION",
    "DetectionLimits",
    "SectionLimits",
    "Severity",
    "SpeedBand",
    "TrackLimits",
    "default_limits_path",
    "load_limits",
    "parse_limits",
]

LIMITS_SCHEMA = "trackforce.track_limits"
LIMITS_VERSION = 1


class Severity(StrEnum):
    """Severity of an isolated defect against its speed band's limits, mildest first."""

    BELOW_ALERT = "below_alert"
    ALERT = "alert"
    INTERVENTION = "intervention"
    IMMEDIATE_ACTION = "immediate_action"

    @property
    def rank(self) -> int:
        """0 (below alert) .. 3 (immediate action), for sorting."""
        return list(Severity).index(self)


@dataclass(frozen=True)
class SpeedBand:
    """One speed band: speeds in (previous band's max, ``max_speed_kmh``].

    Limits are mean-to-peak amplitudes [mm] of isolated defects;
    ``sd_class_limits_mm`` are the ascending upper SD bounds [mm] of every
    quality class but the last.
    """

    name: str
    max_speed_kmh: float
    alert_mm: float
    intervention_mm: float
    immediate_action_mm: float
    sd_class_limits_mm: tuple[float, ...]

    def severity(self, amplitude_mm: float) -> Severity:
        """The highest limit that ``amplitude_mm`` (>= 0) reaches."""
        if amplitude_mm >= self.immediate_action_mm:
            return Severity.IMMEDIATE_ACTION
        if amplitude_mm >= self.intervention_mm:
            return Severity.INTERVENTION
        if amplitude_mm >= self.alert_mm:
            return Severity.ALERT
        return Severity.BELOW_ALERT


@dataclass(frozen=True)
class DetectionLimits:
    """How isolated defects are found (see :mod:`estimator.defects`)."""

    threshold_mm: float
    mean_window_m: float
    min_separation_m: float
    lobe_ratio: float


@dataclass(frozen=True)
class SectionLimits:
    """Fixed sections and their quality classes (see :mod:`estimator.sections`)."""

    length_m: float
    min_coverage_pct: float
    classes: tuple[str, ...]


@dataclass(frozen=True)
class TrackLimits:
    """A validated limit table (build it with :func:`load_limits` or :func:`parse_limits`)."""

    example: bool
    source: str
    detection: DetectionLimits
    sections: SectionLimits
    speed_bands: tuple[SpeedBand, ...]
    line_speeds_kmh: Mapping[str, float] = field(default_factory=dict)
    file: str = ""

    def band_for(self, speed_kmh: float) -> SpeedBand:
        """The speed band holding ``speed_kmh`` (NaN or negative: the slowest band)."""
        if not speed_kmh > 0:
            return self.speed_bands[0]
        for band in self.speed_bands:
            if speed_kmh <= band.max_speed_kmh:
                return band
        return self.speed_bands[-1]

    def quality_class(self, sd_mm: float, band: SpeedBand) -> str | None:
        """The quality class of a section SD [mm] in ``band`` (None for NaN)."""
        if not math.isfinite(sd_mm):
            return None
        for name, bound in zip(self.sections.classes, band.sd_class_limits_mm, strict=False):
            if sd_mm <= bound:
                return name
        return self.sections.classes[-1]

    def line_speed_kmh(self, line: str | None) -> float | None:
        """The configured line speed of ``line`` [km/h], or None when not listed."""
        return None if line is None else self.line_speeds_kmh.get(line)

    def to_dict(self) -> dict[str, Any]:
        """A JSON-friendly copy (for provenance)."""
        return {
            "example": self.example,
            "source": self.source,
            "file": self.file,
            "detection": vars(self.detection),
            "sections": {**vars(self.sections), "classes": list(self.sections.classes)},
            "speed_bands": [
                {
                    **vars(b),
                    "max_speed_kmh": b.max_speed_kmh if math.isfinite(b.max_speed_kmh) else "inf",
                    "sd_class_limits_mm": list(b.sd_class_limits_mm),
                }
                for b in self.speed_bands
            ],
            "line_speeds_kmh": dict(self.line_speeds_kmh),
        }


def default_limits_path() -> Path:
    """The packaged example table (inside the installed ``schemas`` package)."""
    return Path(str(resources.files("schemas") / "config" / "track_limits.toml"))


def load_limits(path: Path | None = None) -> TrackLimits:
    """Read and validate a limit table; ``None``: the packaged example table.

    Raises :class:`~schemas.errors.ConfigError` naming the file and the key.
    """
    path = default_limits_path() if path is None else Path(path)
    try:
        doc = tomllib.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ConfigError("limit table not found", file=path) from None
    except IsADirectoryError:
        raise ConfigError("is a folder, not a limit table (TOML)", file=path) from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise ConfigError(f"not valid TOML: {exc}", file=path) from None
    return parse_limits(doc, file=str(path))


def _number(doc: Mapping[str, Any], key: str, where: str, file: str, *, allow_inf: bool = False) -> float:
    if key not in doc:
        raise ConfigError(f"{where}: missing key {key!r}", file=file)
    v = doc[key]
    if allow_inf and v == "inf":
        return math.inf
    if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
        raise ConfigError(f"{where}.{key} = {v!r} must be a finite number", file=file)
    return float(v)


def _positive(doc: Mapping[str, Any], key: str, where: str, file: str) -> float:
    v = _number(doc, key, where, file)
    if not v > 0:
        raise ConfigError(f"{where}.{key} = {v!r} must be > 0", file=file)
    return v


def _table(doc: Mapping[str, Any], key: str, file: str) -> Mapping[str, Any]:
    t = doc.get(key)
    if not isinstance(t, dict):
        raise ConfigError(f"missing table [{key}]", file=file)
    return t


def parse_limits(doc: Mapping[str, Any], *, file: str = "") -> TrackLimits:
    """Validate a parsed TOML document into a :class:`TrackLimits`."""
    if doc.get("schema") != LIMITS_SCHEMA:
        raise ConfigError(f"schema = {doc.get('schema')!r}: expected {LIMITS_SCHEMA!r}", file=file)
    if doc.get("version") != LIMITS_VERSION:
        raise ConfigError(
            f"version = {doc.get('version')!r}: this trackforce reads version {LIMITS_VERSION}", file=file
        )
    example = doc.get("example")
    if not isinstance(example, bool):
        raise ConfigError(f"example = {example!r} must be true or false", file=file)
    source = doc.get("source")
    if not isinstance(source, str) or not source.strip():
        raise ConfigError("source must say where the values come from", file=file)

    det = _table(doc, "detection", file)
    detection = DetectionLimits(
        threshold_mm=_positive(det, "threshold_mm", "detection", file),
        mean_window_m=_positive(det, "mean_window_m", "detection", file),
        min_separation_m=_number(det, "min_separation_m", "detection", file),
        lobe_ratio=_number(det, "lobe_ratio", "detection", file),
    )
    if not 0 <= detection.lobe_ratio <= 1:
        raise ConfigError(f"detection.lobe_ratio = {detection.lobe_ratio} must be in [0, 1]", file=file)
    if detection.min_separation_m < 0:
        raise ConfigError(
            f"detection.min_separation_m = {detection.min_separation_m} must be >= 0", file=file
        )

    sec = _table(doc, "sections", file)
    classes = sec.get("classes")
    if (
        not isinstance(classes, list)
        or len(classes) < 2
        or not all(isinstance(c, str) and c for c in classes)
        or len(set(classes)) != len(classes)
    ):
        raise ConfigError(f"sections.classes = {classes!r} must list >= 2 distinct names", file=file)
    coverage = _number(sec, "min_coverage_pct", "sections", file)
    if not 0 <= coverage <= 100:
        raise ConfigError(f"sections.min_coverage_pct = {coverage} must be in [0, 100]", file=file)
    sections = SectionLimits(
        length_m=_positive(sec, "length_m", "sections", file),
        min_coverage_pct=coverage,
        classes=tuple(classes),
    )

    raw_bands = doc.get("speed_bands")
    if not isinstance(raw_bands, list) or not raw_bands:
        raise ConfigError("missing [[speed_bands]]: at least one speed band is needed", file=file)
    bands: list[SpeedBand] = []
    for i, b in enumerate(raw_bands):
        where = f"speed_bands[{i}]"
        if not isinstance(b, dict):
            raise ConfigError(f"{where} must be a table", file=file)
        name = b.get("name")
        if not isinstance(name, str) or not name:
            raise ConfigError(f"{where}.name must be a non-empty string", file=file)
        where = f"speed band {name!r}"
        vmax = _number(b, "max_speed_kmh", where, file, allow_inf=True)
        limits = [
            _positive(b, k, where, file) for k in ("alert_mm", "intervention_mm", "immediate_action_mm")
        ]
        if not limits[0] < limits[1] < limits[2]:
            raise ConfigError(
                f"{where}: alert_mm {limits[0]} < intervention_mm {limits[1]} < immediate_action_mm "
                f"{limits[2]} does not hold",
                file=file,
            )
        sd = b.get("sd_class_limits_mm")
        if (
            not isinstance(sd, list)
            or len(sd) != len(sections.classes) - 1
            or not all(isinstance(v, int | float) and not isinstance(v, bool) and v > 0 for v in sd)
            or any(a >= c for a, c in zip(sd, sd[1:], strict=False))
        ):
            raise ConfigError(
                f"{where}: sd_class_limits_mm = {sd!r} must hold {len(sections.classes) - 1} ascending "
                f"positive bounds (one per class but the last of {list(sections.classes)})",
                file=file,
            )
        if bands and not vmax > bands[-1].max_speed_kmh:
            raise ConfigError(
                f"{where}: max_speed_kmh {vmax} must exceed the previous band's {bands[-1].max_speed_kmh}",
                file=file,
            )
        if not vmax > 0:
            raise ConfigError(f"{where}: max_speed_kmh {vmax} must be > 0", file=file)
        bands.append(SpeedBand(name, vmax, limits[0], limits[1], limits[2], tuple(float(v) for v in sd)))
    if len({b.name for b in bands}) != len(bands):
        raise ConfigError("speed band names must be distinct", file=file)

    raw_lines = doc.get("line_speeds", {})
    if not isinstance(raw_lines, dict):
        raise ConfigError("[line_speeds] must be a table of line name = km/h", file=file)
    line_speeds = {str(k): _positive(raw_lines, k, "line_speeds", file) for k in raw_lines}

    known = {"schema", "version", "example", "source", "detection", "sections", "speed_bands", "line_speeds"}
    unknown = sorted(set(doc) - known)
    if unknown:
        raise ConfigError(f"unknown key(s) {unknown} (known: {sorted(known)})", file=file)
    return TrackLimits(example, source, detection, sections, tuple(bands), line_speeds, file)
