"""Calibration intervals, measured: on simulated vehicles whose true parameters
are known (drawn from the calibration's own prior, truncated to its box), how
often the calibrated 68 % and 95 % intervals hold the truth
(``samples/calibration_coverage.py`` makes the cases; the factors of
``MODEL_INTERVAL_FACTORS`` were measured there with the multi-start on seeds
1000-1079 of halfcoach3 and 1000-1009 of coach10, these are other seeds).

The local sd alone is not a calibrated sd: it is right for a linear model, but
the posterior of one run is not Gaussian (curved valleys, a second as good mode
for about one vehicle in four: docs/accuracy-log.md "Uncertainties"), so the errors have a heavy
tail and 2x the local sd covers less than 95 %.  The multi-start (from the
swapped suspensions) finds the better optimum a single fit from the defaults
misses, and the intervals hold the competing modes it finds."""

from __future__ import annotations

import numpy as np
import pytest

from samples.calibration_coverage import coverage_case, summary

pytestmark = pytest.mark.slow
#: vehicles per model (held out from the seeds the factors were measured on).  halfcoach3 has two
#: sets: 100-123 are easier than every other set measured (within 1x the local sd 74 % of the
#: parameters, against 54 % on the 80 measurement vehicles 1000-1079 and 54 % on 2000-2023; a
#: random 24 of the 80 reach 74 % with a probability of 5e-5), so they over-cover at 68 % with any
#: factor that covers the rest (88.7 % at 1.3); 2000-2023 were not used to set the factors
H3_FRESH = range(2000, 2024)
SEEDS = {"halfcoach3": [*range(100, 124), *H3_FRESH], "coach10": list(range(100, 110))}


@pytest.fixture(scope="module")
def cases() -> dict[str, list]:
    return {m: [coverage_case(m, s) for s in seeds] for m, seeds in SEEDS.items()}


def test_calibrated_intervals_cover_the_truth_at_their_stated_rate(cases: dict[str, list]) -> None:
    every = [c for cs in cases.values() for c in cs]
    s = summary(every)
    fresh = summary([c for c in cases["halfcoach3"] if c.seed in H3_FRESH])
    print({m: summary(cs) for m, cs in cases.items()}, s, fresh)
    # 378 parameters of 58 vehicles, correlated within a vehicle.  Measured here (halfcoach3 at 1.3 /
    # 3.4, re-derived on 80 vehicles; coach10 at 1.3 / 5.6): halfcoach3 78.3 / 97.3 % (on 2000-2023
    # 67.9 / 94.6 %, on 100-123 88.7 / 100 %), coach10 68.2 / 96.4 %, pooled 75.8 / 97.1 %.  At the
    # 1.3 / 2.6 of before, halfcoach3 covers 88.7 % of 2000-2023 at 95 %: the under-coverage the
    # lower bound of the fresh set refuses; 100-123 alone (88.7 % at 68 %) fails the upper bound
    assert 0.62 <= s["in68"] <= 0.80, s
    assert 0.93 <= s["in95"] <= 0.99, s
    for m, cs in cases.items():  # each model at its stated rates, within the spread of its vehicles
        sm = summary(cs)
        assert 0.60 <= sm["in68"] <= 0.80 and 0.93 <= sm["in95"] <= 0.99, (m, sm)
    # the halfcoach3 vehicles of the second held-out set, alone (bootstrap over them: 53-83 /
    # 88-100 % at 1.3 / 3.4)
    assert 0.58 <= fresh["in68"] <= 0.78 and 0.93 <= fresh["in95"] <= 0.99, fresh


def test_local_sd_alone_is_not_a_95_percent_sd(cases: dict[str, list]) -> None:
    """Why the intervals are calibrated: 2x the local sd covers clearly less than 95 %."""
    s = summary([c for cs in cases.values() for c in cs])
    assert s["within_2x"] < 0.95, s
    assert np.isfinite(s["factor95"]) and s["factor95"] > 2.0, s


def test_multi_start_finds_the_optimum_the_single_fit_misses() -> None:
    """coach10 seed 1004 (docs/accuracy-log.md "Uncertainties"): the fit from the defaults ends in a
    worse minimum (errors up to 142 local sd); the start with both suspensions swapped reaches
    the optimum the fit from the truth reaches (a cost 144 lower), every error within 2 local sd."""
    single = coverage_case("coach10", 1004, multi_start=False)
    multi = coverage_case("coach10", 1004)
    assert single.z.max() > 20.0, single.z
    assert multi.z.max() < 2.0 and multi.in95.all(), multi.z
