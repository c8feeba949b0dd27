"""Profile-likelihood intervals (``calibrate --intervals profile``): the profile search against
brute-force profiles of small problems whose answer is known, and on a calibration: the same
fit (parameters, R) with other intervals."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
import scipy.optimize

from estimator.calibration import MODE_LEVELS, PROFILE_TOL, FittedParameter, _profile_intervals
from samples.calibration_coverage import coverage_case


def _search(fun: Any, x_hat: np.ndarray, cov_scale: float = 1.0, box: float = 10.0) -> np.ndarray:
    jac = scipy.optimize.approx_fprime(x_hat, fun, 1e-7)
    cov = cov_scale * np.linalg.inv(jac.T @ jac)
    return _profile_intervals(fun, x_hat, jac, cov, np.full(x_hat.size, -box), np.full(x_hat.size, box))[0]


def _brute_profile_ends(cost: Any, grid: np.ndarray, level: float) -> tuple[float, float]:
    """Where the profile (``cost`` minimised over the rest for each point of ``grid``) first
    exceeds ``level`` either side of its minimum, linearly interpolated."""
    p = np.array([cost(t) for t in grid])
    p -= p.min()
    i = int(np.argmin(p))
    lo = np.flatnonzero(p[:i] > level)[-1]
    hi = i + np.flatnonzero(p[i:] > level)[0]

    def cross(a: int, b: int) -> float:
        return float(grid[a] + (level - p[a]) * (grid[b] - grid[a]) / (p[b] - p[a]))

    return cross(lo, lo + 1), cross(hi - 1, hi)


def test_profile_of_a_linear_problem_is_the_local_sd_scaled_by_the_sandwich() -> None:
    """Quadratic cost: the profile interval is x_hat -/+ sqrt(2 L) x the sd the covariance
    gives (1 and 1.96 sd), whatever the correlation; with the sandwich 4 x the curvature's
    covariance (a residual more correlated than its whitening says), twice as wide."""
    w = np.array([[2.0, 1.0, 0.0], [0.5, 3.0, -1.0], [0.0, 0.4, 1.5], [1.0, 0.0, 1.0]])
    b = np.array([1.0, -2.0, 0.5, 0.3])
    x_hat = np.linalg.lstsq(w, b, rcond=None)[0]

    def fun(x: np.ndarray) -> np.ndarray:
        return w @ x - b

    cov = np.linalg.inv(w.T @ w)
    for scale in (1.0, 4.0):
        out = _search(fun, x_hat, scale)
        for li, level in enumerate((68, 95)):
            half = np.sqrt(2 * MODE_LEVELS[level]) * np.sqrt(scale * np.diag(cov))
            np.testing.assert_allclose(out[:, li, 0], x_hat - half, atol=0.03 * half.max())
            np.testing.assert_allclose(out[:, li, 1], x_hat + half, atol=0.03 * half.max())


def test_profile_follows_a_curved_valley_where_the_local_sd_does_not() -> None:
    """Rosenbrock's banana, residuals (x0 - 1, 10 (x1 - x0^2)): the profile of x1 is skewed
    (about -0.1 to 3.8 at 68 %, where the local sd says 1 -/+ 2.0); each end equals the
    brute-force profile's (a dense grid of x0 for each x1) within the search's tolerance."""

    def fun(x: np.ndarray) -> np.ndarray:
        return np.array([x[0] - 1.0, 10.0 * (x[1] - x[0] ** 2)])

    out = _search(fun, np.array([1.0, 1.0]))
    x0s = np.linspace(-3.0, 3.0, 60001)

    def cost_x1(t: float) -> float:  # min over x0 with x1 = t
        return float(np.min(0.5 * ((x0s - 1.0) ** 2 + 100.0 * (t - x0s**2) ** 2)))

    grid = np.linspace(-1.5, 9.0, 2101)
    cost_of_grid = np.array([cost_x1(t) for t in grid])
    for li, level in enumerate((68, 95)):
        lvl = MODE_LEVELS[level]
        lo, hi = _brute_profile_ends(cost_x1, grid, lvl)
        # the search's ends on the brute force's profile: its signed root there within the
        # search's tolerance of the level's (PROFILE_TOL, plus 0.01 for the grid)
        tol = PROFILE_TOL * np.sqrt(2 * lvl) + 0.03
        for found in out[1, li]:
            rho = np.sqrt(2 * np.interp(found, grid, cost_of_grid))
            assert abs(rho - np.sqrt(2 * lvl)) < tol, (level, found, lo, hi)
        # (in x1: the lower side is steep, the upper flat, ~0.3 of cost per unit at 95 %)
        assert out[1, li, 0] == pytest.approx(lo, abs=0.1) and out[1, li, 1] == pytest.approx(hi, abs=0.3)
        # x0's profile is exactly 1 -/+ sqrt(2 L) (x1 = x0^2 takes up the rest)
        np.testing.assert_allclose(out[0, li], 1.0 + np.sqrt(2 * lvl) * np.array([-1, 1]), atol=0.05)
    assert out[1, 0, 0] > -0.3 and out[1, 0, 1] > 3.5  # not the local 1 -/+ 2.0


def test_profile_end_stops_at_the_box() -> None:
    """A parameter the data barely bound: its profile reaches the box first, and ends there."""

    def fun(x: np.ndarray) -> np.ndarray:
        return np.array([0.1 * x[0], x[1] - x[0] * 0.01])

    out = _search(fun, np.zeros(2), box=3.0)
    assert out[0, 1, 0] == pytest.approx(-3.0, abs=1e-5) and out[0, 1, 1] == pytest.approx(3.0, abs=1e-5)


def test_profile_interval_holds_a_competing_mode_within_what_is_left_of_its_level() -> None:
    """A competing mode at delta 1.0 over the best is outside the 68 % level (0.5) and inside
    the 95 % one (1.92): the 95 % interval reaches sqrt(2 (1.92 - 1.0)) of its local sd past it."""
    f = FittedParameter(
        "k", "N/m", 1.0, 2.0, 0.2, 0.1, 100.0, False, 0.1, 0.1,
        modes=((8.0, 0.1, 1.0),), profile=((1.8, 2.3), (1.6, 2.6)),
    )  # fmt: skip
    assert f.interval(68) == (1.8, 2.3)
    lo, hi = f.interval(95)
    assert lo == 1.6 and hi == pytest.approx(8.0 * np.exp(np.sqrt(2 * (1.92 - 1.0)) * 0.1))


def test_profile_intervals_leave_the_fit_unchanged_and_nest() -> None:
    """A halfcoach3 calibration (a simulated vehicle, 1.2 km): the same parameters with either
    intervals; each profile interval holds its value and the 68 % sits inside the 95 %."""
    a = coverage_case("halfcoach3", 3, n_samples=30_000)
    b = coverage_case("halfcoach3", 3, n_samples=30_000, intervals="profile")
    assert a.intervals == "factors" and b.intervals == "profile" and b.profile_evaluations > 0
    np.testing.assert_array_equal(a.x_fit, b.x_fit)
    np.testing.assert_array_equal(a.sd_log, b.sd_log)
    assert b.width68 is not None and b.width95 is not None
    assert np.all(b.width68 > 0.3) and np.all(b.width95 >= b.width68)


def test_the_command_offers_every_interval_method_and_nothing_else() -> None:
    from estimator.calibration import INTERVAL_METHODS
    from trackforce.cli import Intervals

    assert tuple(m.value for m in Intervals) == INTERVAL_METHODS
