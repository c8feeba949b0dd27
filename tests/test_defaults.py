"""The estimator's defaults are not the simulators' values (issue #11: no
inverse crime), and seed mode stays the paper's model with Table 2."""

from __future__ import annotations

import pytest

from estimator.models import DEFAULT_MODEL, MODELS, default_params
from estimator.models.halfcoach3 import HalfCoach3Params
from samples.vehicle import CoachParams
from samples.world_b import CoachB
from samples.world_c import CoachC


def _generator_values() -> dict[str, float]:
    """Every number of the three simulated vehicles and tracks (world C, the
    held-out check, included), also per wheelset / per bogie / per half
    (x 0.5, 2, 4), as the estimator's lumped models count them."""
    out = {}
    for world, p in (("a", CoachParams()), ("b", CoachB()), ("c", CoachC())):
        for k, v in p.to_dict().items():
            for f in (0.5, 1.0, 2.0, 4.0):
                out[f"world {world} {k} x {f:g}"] = float(v) * f
    return out


@pytest.mark.parametrize("model", MODELS)
def test_no_estimator_default_equals_a_generator_value(model: str) -> None:
    gen = _generator_values()
    hits = [
        f"{name} = {value:g} ~ {where} = {g:g}"
        for name, value in default_params(model).to_dict().items()
        for where, g in gen.items()
        if g != 0 and abs(value - g) <= 0.005 * abs(g)
    ]
    assert not hits, hits


def test_seed_mode_is_the_papers_model_with_table2() -> None:
    assert default_params("halfcoach3") == HalfCoach3Params()
    assert HalfCoach3Params().to_dict() == {
        "m1": 2300.0,
        "m2": 2180.0,
        "m3": 19000.0,
        "k1": 2.0e6,
        "c1": 64.9e3,
        "k2": 2.16e6,
        "c2": 38.2e3,
    }
    assert DEFAULT_MODEL in MODELS


def test_the_estimate_masks_below_the_slowest_speed_the_calibration_fits() -> None:
    """Below the calibration's slowest target speed D1 reaches frequencies no fit saw: the
    low-speed mask starts there (docs/accuracy-log.md "The worst dev runs")."""
    from estimator.calibration import TRANSFER_KMH
    from estimator.profile import EstimateConfig

    assert EstimateConfig().min_speed_mps * 3.6 == pytest.approx(TRANSFER_KMH[0])
