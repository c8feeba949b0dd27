"""The unit table: every conversion to SI goes through here, never through
ad-hoc factors in a reader."""

from __future__ import annotations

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
    Unit("m/s", Quantity.SPEED, 1.0, "m/s"),
    Unit("km/h", Quantity.SPEED, 1.0 / 3.6, "m/s"),
    Unit("mm", Quantity.LENGTH, 1e-3, "m"),
    Unit("m", Quantity.LENGTH, 1.0, "m"),
    Unit("km", Quantity.LENGTH, 1e3, "m"),
    Unit("s", Quantity.TIME, 1.0, "s"),
    Unit("ms", Quantity.TIME, 1e-3, "s"),
    Unit("us", Quantity.TIME, 1e-6, "s"),
    Unit("ns", Quantity.TIME, 1e-9, "s"),
    Unit("deg", Quantity.ANGLE, 1.0, "deg"),  # GNSS stays in degrees (WGS84 convention)
    Unit("pulses", Quantity.COUNT, 1.0, "pulses"),
]
_ALIASES = {
    "kmh": "km/h",
    "kph": "km/h",
    "mps": "m/s",
    "µs": "us",
    "sec": "s",
    "degree": "deg",
    "degrees": "deg",
    "pulse": "pulses",
    "count": "pulses",
}
UNITS: dict[str, Unit] = {u.symbol: u for u in _UNITS}

# Nanoseconds per time unit, as exact integers so that integer time columns
# convert without a float round trip.
NS_PER_UNIT: dict[str, int] = {"s": 1_000_000_000, "ms": 1_000_000, "us": 1_000, "ns": 1}


def lookup(symbol: str, *, channel: str, file: str | None = None) -> Unit:
    """Return the :class:`Unit` for ``symbol`` or raise naming the channel."""
    key = _ALIASES.get(symbol, symbol)
    unit = UNITS.get(key)
    if unit is None:
        known = ", ".join(UNITS)
        raise ChannelMapError(f"unknown unit '{symbol}' (known: {known})", file=file, channel=channel)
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
