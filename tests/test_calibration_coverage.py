"""Calibration intervals, measured: on simulated vehicles whose true parameters
are known (drawn from the calibration's own prior, truncated to its box), how
often the calibrated 68 % and 95 % intervals hold the truth
(``samples/calibration_coverage.py`` makes the cases; the factors of
``MODEL_INTERVAL_FACTORS`` were measured there with the multi-start on seeds
1000-1019 of halfcoach3 and 1000-1009 of coach10, these are other seeds).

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
    # 278 parameters of 34 vehicles, correlated within a vehicle.  Measured here with the factors
    # re-derived with the multi-start (per model: halfcoach3 1.3 / 2.6, coach10 1.3 / 5.6): 80.6 /
    # 97.8 % pooled (halfcoach3 88.7 / 98.8 %, coach10 68.2 / 96.4 %); with 1.4 / 7.5 for both,
    # 84.5 / 99.3 % (halfcoach3 91.1 / 100 %, coach10 74.5 / 98.2 %): the over-coverage these bounds
    # now refuse.  halfcoach3 still over-covers at 68 % on these seeds (its vehicles here are easier
    # than on the measurement seeds: within 1x the local sd 74 % against 49 %; docs/accuracy.md
    # "Uncertainties"), so the upper bound at 68 % is above the stated rate, not at it
    assert 0.62 <= s["in68"] <= 0.84, s
    assert 0.93 <= s["in95"] <= 0.99, s
    for m, cs in cases.items():  # neither model alone far off
        sm = summary(cs)
        assert sm["in68"] >= 0.60 and sm["in95"] >= 0.93, (m, sm)
    # the default model is near its stated rates (measured 68.2 / 96.4 %; bootstrap over its
    # vehicles 46-86 / 89-100 %)
    c10 = summary(cases["coach10"])
    assert c10["in68"] <= 0.80 and c10["in95"] <= 0.99, c10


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
