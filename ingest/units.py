"""The unit table: every conversion to SI goes through here, never through
ad-hoc factors in a reader."""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import StrEnum

from schemas.errors import ChannelMapError


class Quantity(StrEnum):
    FORCE = "force"
    SPEED = "speed"
    LENGTH = "length"
    TIME = "time"
    ANGLE = "angle"
    COUNT = "count"


@dataclass(frozen=True)
class Unit:
    symbol: str
    quantity: Quantity
    to_si: float  # multiply a value in this unit by to_si to get SI
    si_symbol: str


_UNITS = [
    Unit("N", Quantity.FORCE, 1.0, "N"),
    Unit("daN", Quantity.FORCE, 10.0, "N"),
    Unit("kN", Quantity.FORCE, 1e3, "N"),
    # a wheel load logged as a weight (kilogram-force, tonne-force) or in pounds-force:
    # the standard-gravity and avoirdupois definitions (exact)
    Unit("kgf", Quantity.FORCE, 9.80665, "N"),
    Unit("tf", Quantity.FORCE, 9806.65, "N"),
    Unit("lbf", Quantity.FORCE, 0.45359237 * 9.80665, "N"),
    Unit("m/s", Quantity.SPEED, 1.0, "m/s"),
    Unit("km/h", Quantity.SPEED, 1.0 / 3.6, "m/s"),
    Unit("mph", Quantity.SPEED, 0.44704, "m/s"),  # British and US recording trains (exact)
    Unit("mm", Quantity.LENGTH, 1e-3, "m"),
    Unit("m", Quantity.LENGTH, 1.0, "m"),
    Unit("km", Quantity.LENGTH, 1e3, "m"),
    Unit("ft", Quantity.LENGTH, 0.3048, "m"),  # international foot, yard, mile (exact)
    Unit("yd", Quantity.LENGTH, 0.9144, "m"),
    Unit("ch", Quantity.LENGTH, 20.1168, "m"),  # the Gunter's chain of British railway mileages
    Unit("mi", Quantity.LENGTH, 1609.344, "m"),
    Unit("s", Quantity.TIME, 1.0, "s"),
    Unit("ms", Quantity.TIME, 1e-3, "s"),
    Unit("us", Quantity.TIME, 1e-6, "s"),
    Unit("ns", Quantity.TIME, 1e-9, "s"),
    Unit("min", Quantity.TIME, 60.0, "s"),
    Unit("h", Quantity.TIME, 3600.0, "s"),
    Unit("deg", Quantity.ANGLE, 1.0, "deg"),  # GNSS stays in degrees (WGS84 convention)
    Unit("rad", Quantity.ANGLE, 180.0 / math.pi, "deg"),  # an INS's position in radians
    Unit("pulses", Quantity.COUNT, 1.0, "pulses"),
]
_ALIASES = {
    "kmh": "km/h",
    "kph": "km/h",
    "mi/h": "mph",
    "mps": "m/s",
    "µs": "us",
    "sec": "s",
    "degree": "deg",
    "degrees": "deg",
    "pulse": "pulses",
    "count": "pulses",
}
# spellings files write (MDF4 / TDMS unit strings, CSV headers), compared
# case-insensitively; each names one unit of the table and nothing else
_FILE_SPELLINGS = {
    "newton": "N",
    "newtons": "N",
    "kn": "kN",
    "kilonewton": "kN",
    "kilonewtons": "kN",
    "dan": "daN",
    "m/sec": "m/s",
    "m s-1": "m/s",
    "m*s-1": "m/s",
    "m·s-1": "m/s",
    "m s^-1": "m/s",
    "km/hr": "km/h",
    "kmph": "km/h",
    "km h-1": "km/h",
    "km*h-1": "km/h",
    "km·h-1": "km/h",
    "m.s-1": "m/s",
    "km.h-1": "km/h",
    "miles/h": "mph",
    "miles per hour": "mph",
    "kilogram-force": "kgf",
    "kp": "kgf",  # kilopond
    "pound-force": "lbf",
    "feet": "ft",
    "foot": "ft",
    "yard": "yd",
    "yards": "yd",
    "chain": "ch",
    "chains": "ch",
    "mile": "mi",
    "miles": "mi",
    "minute": "min",
    "minutes": "min",
    "hour": "h",
    "hours": "h",
    "hr": "h",
    "radian": "rad",
    "radians": "rad",
    "meter": "m",
    "meters": "m",
    "metre": "m",
    "metres": "m",
    "millimeter": "mm",
    "millimeters": "mm",
    "millimetre": "mm",
    "millimetres": "mm",
    "kilometer": "km",
    "kilometers": "km",
    "kilometre": "km",
    "kilometres": "km",
    "second": "s",
    "seconds": "s",
    "msec": "ms",
    "millisecond": "ms",
    "milliseconds": "ms",
    "μs": "us",  # Greek mu (U+03BC); the alias above is the micro sign (U+00B5)
    "usec": "us",
    "microsecond": "us",
    "microseconds": "us",
    "nanosecond": "ns",
    "nanoseconds": "ns",
    "°": "deg",
    "counts": "pulses",
    "cnt": "pulses",
    "imp": "pulses",
}
UNITS: dict[str, Unit] = {u.symbol: u for u in _UNITS}
_CASEFOLDED = {
    **{u.symbol.casefold(): u.symbol for u in _UNITS},
    **{k.casefold(): v for k, v in _ALIASES.items()},
    **{k.casefold(): v for k, v in _FILE_SPELLINGS.items()},
}

# Nanoseconds per time unit, as exact integers so that integer time columns
# convert without a float round trip.
NS_PER_UNIT: dict[str, int] = {
    "h": 3_600_000_000_000,
    "min": 60_000_000_000,
    "s": 1_000_000_000,
    "ms": 1_000_000,
    "us": 1_000,
    "ns": 1,
}


def normalise(symbol: str) -> Unit | None:
    """The unit a spelling names (``"kN"``, ``"KN"``, ``"[kN]"``, ``"kilonewton"``),
    None if the table does not know it.  Exact symbols and aliases first, then
    the spellings files write, case-insensitively.

    Examples
    --------
    >>> normalise("KN").symbol, normalise("km/hr").symbol, normalise("hours").symbol, normalise("furlongs")
    ('kN', 'km/h', 'h', None)
    """
    s = symbol.strip()
    if len(s) > 2 and s[0] + s[-1] in ("[]", "()"):
        s = s[1:-1].strip()
    key = _ALIASES.get(s, s)
    unit = UNITS.get(key)
    if unit is None and not s.startswith("M"):  # an upper-case M is mega, never milli or metre
        unit = UNITS.get(_CASEFOLDED.get(s.casefold(), ""))
    return unit


def known_units(quantity: Quantity | None = None) -> str:
    """The table's units for an error message: those of ``quantity`` (``"N, daN, kN"``),
    or every unit grouped by quantity (``"force: N, daN, kN; speed: m/s, km/h; ..."``)."""
    if quantity is not None:
        return ", ".join(u.symbol for u in _UNITS if u.quantity is quantity)
    return "; ".join(f"{q.value}: {known_units(q)}" for q in Quantity)


def lookup(symbol: str, *, channel: str, file: str | None = None, quantity: Quantity | None = None) -> Unit:
    """Return the :class:`Unit` for ``symbol`` or raise naming the channel; the
    message lists the units of ``quantity`` (what the channel measures), or,
    for a channel of no known quantity, every unit by quantity."""
    unit = normalise(symbol)
    if unit is None:
        what = f"{quantity.value} units" if quantity is not None else "known"
        raise ChannelMapError(
            f"unknown unit '{symbol}' ({what}: {known_units(quantity)})", file=file, channel=channel
        )
    return unit


def require(unit: Unit, quantity: Quantity, *, channel: str, file: str | None = None) -> Unit:
    """Check that ``unit`` measures ``quantity``."""
    if unit.quantity is not quantity:
        raise ChannelMapError(
            f"unit '{unit.symbol}' is a {unit.quantity.value}, this channel needs a {quantity.value}",
            file=file,
            channel=channel,
        )
    return unit
