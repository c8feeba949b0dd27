"""samples.param_scale: the per-run oracle's scaled VEHICLE.toml changes the one parameter only."""

from __future__ import annotations

from pathlib import Path

import pytest

from estimator.models.coach10 import Coach10Params
from samples.param_scale import scaled_vehicle_text
from schemas.errors import ParameterError
from trackforce.vehicle import load_vehicle

TEXT = """# fitted by calibrate
model = "coach10"

[params]
m_w = 1500.0  # kg
c_p = 76912.5  # N s/m, 68 % interval [5.9e+04, 1.0e+05]
c_pp = 3.0  # not a parameter: a name that starts like one must not match
k_p = 485496.0  # N/m

[calibration]
c_p = [58929.2, 100383.6]
"""


def test_scaled_vehicle_changes_only_the_named_parameter_and_loads(tmp_path: Path) -> None:
    out = scaled_vehicle_text(TEXT, "c_p", 1.5)
    before, after = TEXT.splitlines(), out.splitlines()
    changed = [(a, b) for a, b in zip(before, after, strict=True) if a != b]
    assert changed == [(before[5], "c_p = 115368.75  # N s/m, 68 % interval [5.9e+04, 1.0e+05]")]
    path = tmp_path / "V.toml"
    path.write_text(
        out.replace("c_pp = 3.0  # not a parameter: a name that starts like one must not match\n", "")
    )
    model, params = load_vehicle(path)
    assert isinstance(params, Coach10Params)
    assert model == "coach10" and params.c_p == pytest.approx(76912.5 * 1.5) and params.k_p == 485496.0


def test_scaled_vehicle_refuses_a_parameter_the_table_lacks() -> None:
    with pytest.raises(ParameterError, match="no parameter 'k_s'"):
        scaled_vehicle_text(TEXT, "k_s", 2.0)
