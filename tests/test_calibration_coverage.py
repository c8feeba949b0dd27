"""Calibration intervals, measured: on simulated vehicles whose true parameters
are known (drawn from the calibration's own prior, truncated to its box), how
often the calibrated 68 % and 95 % intervals hold the truth
(``samples/calibration_coverage.py`` makes the cases; the factors of
``INTERVAL_FACTORS`` were measured there on seeds 1000-1039 of both models,
these are other seeds).

The local sd alone is not a calibrated sd: it is right for a linear model, but
the posterior of one run is not Gaussian (curved valleys, a second as good mode
for about one vehicle in four: docs/accuracy.md), so the errors have a heavy
tail and 2x the local sd covers less than 95 %.  The multi-start (from the
swapped suspensions) finds the better optimum a single fit from the defaults
misses, and the intervals hold the competing modes it finds."""

from __future__ import annotations

import numpy as np
import pytest

from samples.calibration_coverage import coverage_case, summary

pytestmark = pytest.mark.slow
#: vehicles per model (held out from the seeds the factors were measured on)
SEEDS = {"halfcoach3": range(100, 124), "coach10": range(100, 110)}


@pytest.fixture(scope="module")
def cases() -> dict[str, list]:
    return {m: [coverage_case(m, s) for s in seeds] for m, seeds in SEEDS.items()}


def test_calibrated_intervals_cover_the_truth_at_their_stated_rate(cases: dict[str, list]) -> None:
    every = [c for cs in cases.values() for c in cs]
    s = summary(every)
    print({m: summary(cs) for m, cs in cases.items()}, s)
    # 278 parameters of 34 vehicles, correlated within a vehicle: bounds at the 1 / 99 % of
    # the coverage's sampling spread (bootstrap over the vehicles the factors were measured on),
    # the upper one at 68 % and the floor at 95 % moved with the multi-start: measured here
    # 84 / 99 % pooled (halfcoach3 91 / 100 %, coach10 74 / 98 %; before it 75 / 93 %): the
    # intervals that hold the competing modes over-cover at 68 % (docs/accuracy.md "Uncertainties")
    assert 0.60 <= s["in68"] <= 0.90, s
    assert s["in95"] >= 0.95, s
    for m, cs in cases.items():  # neither model alone far off
        sm = summary(cs)
        assert sm["in68"] >= 0.60 and sm["in95"] >= 0.93, (m, sm)


def test_local_sd_alone_is_not_a_95_percent_sd(cases: dict[str, list]) -> None:
    """Why the intervals are calibrated: 2x the local sd covers clearly less than 95 %."""
    s = summary([c for cs in cases.values() for c in cs])
    assert s["within_2x"] < 0.95, s
    assert np.isfinite(s["factor95"]) and s["factor95"] > 2.0, s


def test_multi_start_finds_the_optimum_the_single_fit_misses() -> None:
    """coach10 seed 1004 (docs/accuracy.md "Uncertainties"): the fit from the defaults ends in a
    worse minimum (errors up to 142 local sd); the start with both suspensions swapped reaches
    the optimum the fit from the truth reaches (a cost 144 lower), every error within 2 local sd."""
    single = coverage_case("coach10", 1004, multi_start=False)
    multi = coverage_case("coach10", 1004)
    assert single.z.max() > 20.0, single.z
    assert multi.z.max() < 2.0 and multi.in95.all(), multi.z
