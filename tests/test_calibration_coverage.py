"""Calibration uncertainties, measured: on simulated vehicles whose true
parameters are known (drawn from the prior), how often the reported
intervals cover the truth.  They are local (curvature, sandwich) figures:
measured 50 % within 1x and 79 % within 2x on the 6 seeds here (nominal 68 / 95 %), so
the report calls them a "local sd" and says that 2x is about a 1-sd
interval (trackforce/tables.py, docs/accuracy.md).  This test holds that
statement: 1x covers less than 68 % would promise, 2x covers at least ~75 %.

The data are made by the estimator's own model (the only case where a "true"
parameter exists): the rail level that the model with the true parameters
reads from a force record, plus correlated reference noise."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from estimator.batch import estimate_profile
from estimator.calibration import PRIOR_SPAN_SD, _Problem, calibrate
from estimator.models.halfcoach3 import HalfCoach3Params
from estimator.profile import EstimateConfig, Geometry

pytestmark = pytest.mark.slow
N_SEEDS = 6


def _forces(seed: int, n: int, fs: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    t = (np.arange(n) * (1e9 / fs)).astype(np.int64)
    v = 40.0 + 3.0 * np.sin(np.arange(n) / fs / 11.0)
    d = np.cumsum(v) / fs
    base = rng.standard_normal(n).cumsum() / 20.0
    f = 55e3 + 3e3 * (base[None, :] + 0.3 * rng.standard_normal((4, n)).cumsum(axis=1) / 20.0)
    return t, f, d, v


def test_reported_local_sd_covers_the_truth_as_the_report_says() -> None:
    names = HalfCoach3Params.names()
    start = HalfCoach3Params()
    lo = np.log([start.BOUNDS[k][0] for k in names])
    hi = np.log([start.BOUNDS[k][1] for k in names])
    sd_prior = (hi - lo) / PRIOR_SPAN_SD
    z = []
    for seed in range(N_SEEDS):
        rng = np.random.default_rng(100 + seed)
        # a vehicle drawn from the prior (kept inside the physical box)
        x_true = np.clip(sd_prior * rng.standard_normal(len(names)), lo + 0.05, hi - 0.05)
        true = replace(
            start, **{k: float(getattr(start, k) * np.exp(x)) for k, x in zip(names, x_true, strict=True)}
        )
        t, f, d, v = _forces(seed, 100_000, 1000.0)
        cfg = EstimateConfig(model="halfcoach3", line_hz=None)
        grid = estimate_profile(t, f, d, v, start, Geometry(), cfg)
        # the calibration's own forward model with the true parameters (grid increasing)
        blank = np.zeros(grid.chainage_m.size)
        model = _Problem(t, f, d, v, Geometry(), cfg, grid, blank, start, None, None)
        level = model.estimate(true, full=True)
        noise = np.convolve(rng.standard_normal(level.size), np.ones(8) / np.sqrt(8), mode="same")
        ref = np.where(grid.valid, level + 0.15 * np.nanstd(level) * noise, np.nan)
        res = calibrate(
            t, f, d, v, Geometry(), cfg, grid, ref, start=start, transfer_kmh=None, max_fit_m=None
        )
        for fp, xt in zip(res.fitted, x_true, strict=True):
            sd_log = fp.sd / fp.value
            z.append((np.log(fp.value / fp.start) - xt) / sd_log)
    z = np.abs(np.asarray(z))
    within1, within2 = float(np.mean(z <= 1.0)), float(np.mean(z <= 2.0))
    print("coverage", within1, within2)
    assert 0.25 <= within1 <= 0.75, (within1, within2)  # not a calibrated 68 % interval
    assert within2 >= 0.75, (within1, within2)  # 2x local sd: about a 1-sd (68 %) interval, or better
