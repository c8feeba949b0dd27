"""An unknown unit is refused with the units the channel could have: those of
its quantity (a force: N, daN, kN, kgf, tf, lbf), not the whole table."""

from __future__ import annotations

import pytest

from ingest.channel_map import parse_channel_map
from schemas.errors import ChannelMapError

_REF = '[reference]\nchainage = {{ column = "KM", unit = "{ch}" }}\nleft = {{ column = "L", unit = "mm" }}\nright = {{ column = "R", unit = "mm" }}\n'
_CH = '[channels]\nQ_fR = { column = "Q", unit = "kN" }\n'


@pytest.mark.parametrize(
    ("text", "channel", "listed", "not_listed"),
    [
        (
            '[channels]\nQ_fR = { column = "Q", unit = "kip" }\n',
            "Q_fR",
            "(force units: N, daN, kN, kgf, tf, lbf)",
            "km/h",
        ),
        (
            '[channels]\nspeed = { column = "V", unit = "ft/s" }\n',
            "speed",
            "(speed units: m/s, km/h, mph)",
            "kN",
        ),
        (
            '[channels]\ntacho = { column = "P", unit = "rev", pulses_per_rev = 100, wheel_diameter_m = 0.92 }\n',
            "tacho",
            "(count units: pulses)",
            "kN",
        ),
        (
            '[source]\ntime = { column = "t", unit = "d" }\n' + _CH,
            "time",
            "(time units: s, ms, us, ns, min, h)",
            "kN",
        ),
        (
            _CH + _REF.format(ch="nmi"),
            "reference chainage",
            "(length units: mm, m, km, ft, yd, ch, mi)",
            "kN",
        ),
    ],
)
def test_unknown_unit_lists_the_units_of_the_channels_quantity(
    text: str, channel: str, listed: str, not_listed: str
) -> None:
    with pytest.raises(ChannelMapError) as info:
        parse_channel_map(text, "m.toml")
    msg = str(info.value)
    assert f"channel '{channel}'" in msg and listed in msg, msg
    assert not_listed not in msg, msg


def test_unknown_unit_of_an_extra_channel_lists_every_unit_by_quantity() -> None:
    with pytest.raises(ChannelMapError) as info:
        parse_channel_map(_CH + 'temp = { column = "T", unit = "degF" }\n', "m.toml")
    msg = str(info.value)
    assert "channel 'temp'" in msg and "unknown unit 'degF'" in msg, msg
    assert (
        "force: N, daN, kN, kgf, tf, lbf; speed: m/s, km/h, mph; length: mm, m, km, ft, yd, ch, mi" in msg
    ), msg
