"""The unit table covers the issue's list, converts exactly as documented,
and refuses what it does not know or what measures the wrong quantity."""

from __future__ import annotations

import numpy as np
import pytest

from ingest.channel_map import parse_channel_map
from ingest.units import NS_PER_UNIT, Quantity, lookup
from schemas.errors import ChannelMapError


@pytest.mark.parametrize(
    "symbol, quantity, to_si",
    [
        ("N", Quantity.FORCE, 1.0),
        ("kN", Quantity.FORCE, 1e3),
        ("daN", Quantity.FORCE, 10.0),
        ("m/s", Quantity.SPEED, 1.0),
        ("km/h", Quantity.SPEED, 1 / 3.6),
        ("m", Quantity.LENGTH, 1.0),
        ("km", Quantity.LENGTH, 1e3),
        ("mm", Quantity.LENGTH, 1e-3),
        ("s", Quantity.TIME, 1.0),
        ("ms", Quantity.TIME, 1e-3),
        ("us", Quantity.TIME, 1e-6),
        ("ns", Quantity.TIME, 1e-9),
        ("deg", Quantity.ANGLE, 1.0),
        ("pulses", Quantity.COUNT, 1.0),
        # British / US recording trains and DAQs that log a wheel load as a weight (exact definitions)
        ("mph", Quantity.SPEED, 0.44704),
        ("kgf", Quantity.FORCE, 9.80665),
        ("tf", Quantity.FORCE, 9806.65),
        ("lbf", Quantity.FORCE, 0.45359237 * 9.80665),
        ("ft", Quantity.LENGTH, 0.3048),
        ("yd", Quantity.LENGTH, 0.9144),
        ("ch", Quantity.LENGTH, 20.1168),
        ("mi", Quantity.LENGTH, 1609.344),
        ("min", Quantity.TIME, 60.0),
        ("h", Quantity.TIME, 3600.0),
    ],
)
def test_unit_table(symbol: str, quantity: Quantity, to_si: float) -> None:
    u = lookup(symbol, channel="x")
    assert u.quantity is quantity and u.to_si == to_si


def test_time_units_are_exact_integers() -> None:
    assert NS_PER_UNIT == {
        "h": 3600 * 10**9,
        "min": 60 * 10**9,
        "s": 10**9,
        "ms": 10**6,
        "us": 10**3,
        "ns": 1,
    }


def test_unknown_unit_and_wrong_quantity_name_the_channel() -> None:
    with pytest.raises(ChannelMapError, match=r"channel 'Q_fR'.*unknown unit 'kip'"):
        parse_channel_map('[channels]\nQ_fR = { column = "Q", unit = "kip" }\n', "m.toml")
    with pytest.raises(ChannelMapError, match=r"channel 'speed'.*is a force"):
        parse_channel_map('[channels]\nspeed = { column = "V", unit = "kN" }\n', "m.toml")


def test_integer_time_column_in_ms_converts_without_a_float(tmp_path) -> None:
    from ingest.run_folder import read_recording_source

    raw = tmp_path / "r.csv"
    big = 1_715_500_000_123  # ms since the epoch: 10^12, beyond float64's exact ns
    raw.write_text("t,F\n" + "".join(f"{big + i},1.5\n" for i in range(3)))
    rec = read_recording_source(
        raw,
        parse_channel_map(
            '[source]\ntime = { column = "t", unit = "ms" }\n[channels]\nQ_fR = { column = "F", unit = "kN" }\n'
        ),
    )
    np.testing.assert_array_equal(rec.main.time_ns, (big + np.arange(3)) * 10**6)
