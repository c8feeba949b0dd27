"""Self-calibration: fit a model's parameters to the reference (METHOD.md:
the paper fitted Table 2 on its calibration run with a gradient-based least
squares; so do we, bounded and positive, from the defaults).

The fit works in log-parameters (positive by construction; bounds are
factors of the starting value, ``BOUNDS`` of each parameter class), with
``scipy.optimize.least_squares`` on the residual estimate - reference [mm]
over the valid grid.  Everything that does not depend on the parameters is
done once (:func:`estimator.inputs.prepare_inputs`, the same step the
estimate runs: gap bridging, the line notch, anti-alias decimation to
~250 Hz, positions), so that one evaluation costs a few tens of milliseconds on a
30 km run.  The uncertainty is the Gauss-Newton covariance from the
Jacobian, with the residual variance corrected for the residual's own
correlation along the track (band-passed samples are not independent).

(Over 400 lines on purpose: the prepared problem, the joint fit of several
runs and the optimiser loop with its uncertainty are one algorithm sharing
private state; the input preparation and the gridding it uses live in
``inputs.py`` and ``gridding.py``.)
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
import scipy.optimize
import scipy.signal

from estimator.bands import bandpass
from estimator.gridding import BinMap
from estimator.inputs import prepare_inputs
from estimator.lines import notch_sos
from estimator.metrics import compare, shift
from estimator.models import VehicleParams, get_model
from estimator.profile import REV_NOTCH_WIDTH, EstimateConfig, Geometry, Profile
from schemas.errors import ParameterError

CAL_RATE_HZ = 250.0  # when the estimate itself runs at full rate


@dataclass(frozen=True)
class FittedParameter:
    name: str
    unit: str
    start: float
    value: float
    sd: float  # one standard deviation, same unit
    lower: float
    upper: float
    at_bound: bool

    def to_dict(self) -> dict[str, Any]:
        return {
            k: getattr(self, k)
            for k in ("name", "unit", "start", "value", "sd", "lower", "upper", "at_bound")
        }


@dataclass(frozen=True)
class CalibrationResult:
    """The fit: parameters with uncertainty, before/after figures."""

    model: str
    params: VehicleParams
    fitted: tuple[FittedParameter, ...]
    r_start: float
    r_fit: float
    rmse_start_mm: float
    rmse_fit_mm: float
    lag_m: float
    n_residuals: int
    n_effective: float
    evaluations: int
    elapsed_s: float
    success: bool
    message: str

    @property
    def at_bound(self) -> list[str]:
        return [f.name for f in self.fitted if f.at_bound]

    def to_dict(self) -> dict[str, Any]:
        return {
            "model": self.model,
            "params": self.params.to_dict(),
            "fitted": [f.to_dict() for f in self.fitted],
            "r_start": self.r_start,
            "r_fit": self.r_fit,
            "rmse_start_mm": self.rmse_start_mm,
            "rmse_fit_mm": self.rmse_fit_mm,
            "lag_m": self.lag_m,
            "n_residuals": self.n_residuals,
            "n_effective": self.n_effective,
            "evaluations": self.evaluations,
            "elapsed_s": self.elapsed_s,
            "success": self.success,
            "message": self.message,
            "at_bound": self.at_bound,
        }


class _Problem:
    """The parameter-independent part, prepared once."""

    def __init__(
        self,
        time_ns,
        forces_n,
        distance_m,
        speed_mps,
        geometry: Geometry,
        config: EstimateConfig,
        grid_profile: Profile,
        reference_mm: np.ndarray,
        start: VehicleParams,
    ) -> None:
        self.config, self.geometry = config, geometry
        x = prepare_inputs(
            np.asarray(time_ns),
            np.asarray(forces_n, dtype=np.float64),
            np.asarray(distance_m, dtype=np.float64),
            speed_mps,
            start,  # geometry (the bogie spacing) is not fitted
            config,
            model_rate_hz=config.model_rate_hz or CAL_RATE_HZ,
        )
        self.fs = x.fs_hz
        self.u = x.u
        self.dist = x.distance_m
        line_hz = x.line_hz
        # the grid (travel order) and where the comparison counts
        self.d0 = geometry.grid_origin_m(config.step_m)
        self._bins: dict[tuple[float, ...], BinMap] = {}
        sign = geometry.sign
        d_grid = sign * (grid_profile.chainage_m - geometry.start_chainage_m)
        order = np.argsort(d_grid)
        self.d_grid = d_grid[order]
        self.ref = np.asarray(reference_mm, dtype=np.float64)[order]
        self.ok = grid_profile.valid[order] & np.isfinite(self.ref)
        if self.ok.sum() < 100:
            raise ParameterError(
                f"only {int(self.ok.sum())} valid samples with a reference: too few to calibrate"
            )
        self.band = bandpass(config.band, config.step_m)
        self.rev_sos = (
            notch_sos(1.0 / config.wheel_circumference_m, 1.0 / config.step_m, REV_NOTCH_WIDTH)
            if config.use_notches and config.wheel_circumference_m is not None
            else None
        )
        self.line_hz = line_hz
        self.lag = 0
        self.windows: list[tuple[slice, slice, slice]] = []

    def set_windows(
        self,
        max_fit_m: float | None,
        n_windows: int = 4,
        warm_s: float = 20.0,
        margin_m: float = 150.0,
    ) -> None:
        """Fit on ``n_windows`` evenly spread stretches totalling ``max_fit_m`` of
        track (None or a shorter run: all of it).  Each window runs the model
        from ``warm_s`` earlier (the filters settle) and the band-pass over
        ``margin_m`` more on both sides (its edge transients)."""
        span = self.d_grid[-1] - self.d_grid[0]
        self.windows = []
        if max_fit_m is None or span <= 1.5 * max_fit_m:
            return
        core = max_fit_m / n_windows
        warm = int(warm_s * self.fs)
        for c in np.linspace(self.d_grid[0] + core, self.d_grid[-1] - core, n_windows):
            g0, g1 = np.searchsorted(self.d_grid, [c - core / 2, c + core / 2])
            e0, e1 = np.searchsorted(self.d_grid, [c - core / 2 - margin_m, c + core / 2 + margin_m])
            a = max(int(np.searchsorted(self.dist, self.d_grid[e0] - 20.0)) - warm, 0)
            b = min(
                int(np.searchsorted(self.dist, self.d_grid[min(e1, self.d_grid.size - 1)] + 20.0)),
                self.dist.size,
            )
            self.windows.append((slice(a, b), slice(e0, e1), slice(g0 - e0, g1 - e0)))

    def _raw(
        self,
        params: VehicleParams,
        u: np.ndarray,
        dist: np.ndarray,
        d_grid: np.ndarray,
        model=None,
    ) -> np.ndarray:
        spec = self.config.spec
        model = model or spec.design(params, self.fs, self.config.highpass_hz)
        y, _ = model.apply(u - u[:, :1])
        offs = self.geometry.iws_offset_m + spec.offsets_m(params)
        key = (dist.size, float(dist[0]), *offs.tolist())
        bins = self._bins.get(key)
        if bins is None:  # the samples' bins depend on the positions only: found once
            bins = self._bins[key] = BinMap.of([dist + off for off in offs], self.d0, self.config.step_m)
        means = bins.means([1e3 * row for row in y])
        k = np.round((d_grid - self.d0) / self.config.step_m).astype(np.int64) - bins.k0
        raw = means[np.clip(k, 0, means.size - 1)]
        if self.rev_sos is not None:
            raw = scipy.signal.sosfiltfilt(self.rev_sos, raw)
        return self.band.apply(raw, zero_phase=True)

    def estimate(self, params: VehicleParams, *, full: bool = False) -> np.ndarray:
        """The band-passed estimate on the grid; NaN outside the fit windows unless ``full``."""
        if full or not self.windows:
            return self._raw(params, self.u, self.dist, self.d_grid)
        out = np.full(self.d_grid.size, np.nan)
        model = self.config.spec.design(params, self.fs, self.config.highpass_hz)
        for ws, gs, core in self.windows:
            est = self._raw(params, self.u[:, ws], self.dist[ws], self.d_grid[gs], model)
            out[gs][core] = est[core]
        return out

    def residual(self, params: VehicleParams) -> np.ndarray:
        e = shift(self.estimate(params), self.lag) if self.lag else self.estimate(params)
        ok = self.ok & np.isfinite(e)
        return (e - self.ref)[ok]


class _Joint:
    """Several runs of one vehicle fitted together: residuals side by side, the
    grids concatenated with a NaN gap wider than any lag between runs."""

    GAP = 512  # grid samples (128 m at 0.25 m): more than the +/-10 m lag search

    def __init__(self, probs: list[_Problem]) -> None:
        self.probs = probs
        gap = np.zeros(self.GAP, dtype=bool)
        self.ok = np.concatenate([x for p in probs for x in (p.ok, gap)])
        self.ref = np.concatenate([x for p in probs for x in (p.ref, np.full(self.GAP, np.nan))])

    @property
    def lag(self) -> int:
        return self.probs[0].lag

    @lag.setter
    def lag(self, value: int) -> None:
        for p in self.probs:
            p.lag = value

    def set_windows(self, max_fit_m: float | None) -> None:
        for p in self.probs:
            p.set_windows(None if max_fit_m is None else max_fit_m / len(self.probs))

    def estimate(self, params: VehicleParams, *, full: bool = False) -> np.ndarray:
        gap = np.full(self.GAP, np.nan)
        return np.concatenate([x for p in self.probs for x in (p.estimate(params, full=full), gap)])

    def residual(self, params: VehicleParams) -> np.ndarray:
        return np.concatenate([p.residual(params) for p in self.probs])


@dataclass(frozen=True)
class CalibrationRun:
    """One run's inputs for :func:`calibrate_runs` (see :func:`calibrate` for the fields)."""

    time_ns: np.ndarray
    forces_n: np.ndarray
    distance_m: np.ndarray
    speed_mps: np.ndarray | None
    geometry: Geometry
    config: EstimateConfig
    grid_profile: Profile
    reference_mm: np.ndarray


def calibrate(
    time_ns: np.ndarray,
    forces_n: np.ndarray,
    distance_m: np.ndarray,
    speed_mps: np.ndarray | None,
    geometry: Geometry,
    config: EstimateConfig,
    grid_profile: Profile,
    reference_mm: np.ndarray,
    start: VehicleParams | None = None,
    names: tuple[str, ...] | None = None,
    max_evaluations: int = 400,
    ftol: float = 1e-5,
    max_fit_m: float | None = 12000.0,
) -> CalibrationResult:
    """Fit ``names`` (default: the model's fitted set) of ``start`` (default:
    the model's defaults) so that the estimate matches ``reference_mm``.

    ``grid_profile`` is an estimate of the same run (any parameters) that
    gives the grid and the valid mask; ``reference_mm`` is the band-passed
    reference on that grid.  On a run longer than 1.5 ``max_fit_m`` the fit
    uses four evenly spread windows totalling ``max_fit_m`` (None: all; 8 km windows were measured to land in a worse optimum than 12 km);
    the figures before and after are on the whole run.

    Examples
    --------
    See ``trackforce.stages.calibrate.calibrate_run`` for the whole chain from a run folder.
    """
    run = CalibrationRun(
        time_ns, forces_n, distance_m, speed_mps, geometry, config, grid_profile, reference_mm
    )
    return calibrate_runs([run], start, names, max_evaluations, ftol, max_fit_m)


def calibrate_runs(
    runs: list[CalibrationRun],
    start: VehicleParams | None = None,
    names: tuple[str, ...] | None = None,
    max_evaluations: int = 400,
    ftol: float = 1e-5,
    max_fit_m: float | None = 12000.0,
) -> CalibrationResult:
    """Fit one parameter set to several runs of the same vehicle at once (e.g.
    at two speeds, which pins down the low end of the band better than one).

    The runs share the model, the band and the lag; the fit windows
    (``max_fit_m`` in total) are shared out between them; R and RMSE are
    pooled over all runs.
    """
    if not runs:
        raise ParameterError("no run to calibrate on")
    t0 = time.perf_counter()
    config = runs[0].config
    if any(r.config.model != config.model or r.config.band != config.band for r in runs):
        raise ParameterError("runs calibrated together must use one model and one band")
    spec = get_model(config.model)
    start = start or spec.params_type()
    names = names or spec.fitted
    unknown = [n for n in names if n not in spec.params_type.names()]
    if unknown:
        raise ParameterError(f"cannot fit {unknown}: model {spec.name} has {list(spec.params_type.names())}")
    probs = [
        _Problem(
            r.time_ns,
            r.forces_n,
            r.distance_m,
            r.speed_mps,
            r.geometry,
            r.config,
            r.grid_profile,
            r.reference_mm,
            start,
        )
        for r in runs
    ]
    prob: _Problem | _Joint = probs[0] if len(probs) == 1 else _Joint(probs)
    p0 = start.to_dict()
    x0 = np.zeros(len(names))
    lo = np.log([start.BOUNDS[n][0] for n in names])
    hi = np.log([start.BOUNDS[n][1] for n in names])

    def params_of(x: np.ndarray) -> VehicleParams:
        return replace(  # type: ignore[type-var]
            start, **{n: float(p0[n] * np.exp(v)) for n, v in zip(names, x, strict=True)}
        )

    n_eval = 0

    def fun(x: np.ndarray) -> np.ndarray:
        nonlocal n_eval
        n_eval += 1
        try:
            return prob.residual(params_of(x))
        except ParameterError:  # an unstable corner of the box: a large, finite penalty
            return np.full(n_res, 1e3)

    def figures(p: VehicleParams) -> tuple[float, float]:  # on the whole run
        c = compare(
            np.where(prob.ok, prob.ref, np.nan),
            prob.estimate(p, full=True),
            config.step_m,
            max_lag_m=10.0,
        )
        return c.r, c.rmse_mm

    r_start, rmse_start = figures(start)
    prob.set_windows(max_fit_m)
    n_res = prob.residual(start).size
    opts = dict(
        bounds=(lo, hi),
        diff_step=1e-3,
        max_nfev=max_evaluations,
        method="trf",
        ftol=ftol,
        xtol=ftol,
        gtol=ftol,
    )
    res = scipy.optimize.least_squares(fun, x0, **opts)
    # re-check the alignment with the fitted model; refit once if it moved
    c = compare(
        np.where(prob.ok, prob.ref, np.nan),
        prob.estimate(params_of(res.x), full=True),
        config.step_m,
        max_lag_m=10.0,
    )
    lag = int(round(c.lag_m / config.step_m))
    if lag != 0:
        prob.lag = lag
        n_res = prob.residual(params_of(res.x)).size
        res = scipy.optimize.least_squares(fun, res.x, **opts)
    fitted = params_of(res.x)
    r_fit, rmse_fit = figures(fitted)
    m = res.fun.size
    n_eff = _effective_samples(res.fun)
    s2 = 2 * res.cost / max(n_eff - len(names), 1.0)
    try:
        cov = s2 * np.linalg.pinv(res.jac.T @ res.jac)
        sd_x = np.sqrt(np.clip(np.diag(cov), 0, None))
    except np.linalg.LinAlgError:
        sd_x = np.full(len(names), np.inf)
    out = []
    for i, n in enumerate(names):
        v = float(p0[n] * np.exp(res.x[i]))
        at = bool(min(res.x[i] - lo[i], hi[i] - res.x[i]) < 1e-3)
        out.append(
            FittedParameter(
                n,
                start.unit(n),
                float(p0[n]),
                v,
                float(v * sd_x[i]),
                float(p0[n] * np.exp(lo[i])),
                float(p0[n] * np.exp(hi[i])),
                at,
            )
        )
    return CalibrationResult(
        model=spec.name,
        params=fitted,
        fitted=tuple(out),
        r_start=r_start,
        r_fit=r_fit,
        rmse_start_mm=rmse_start,
        rmse_fit_mm=rmse_fit,
        lag_m=prob.lag * config.step_m,
        n_residuals=m,
        n_effective=n_eff,
        evaluations=n_eval,
        elapsed_s=time.perf_counter() - t0,
        success=bool(res.success),
        message=str(res.message),
    )


def _effective_samples(r: np.ndarray, max_lag: int = 400) -> float:
    """m / (1 + 2 sum rho_k): the number of independent residuals."""
    r = r - r.mean()
    m = r.size
    f = np.fft.rfft(r, 2 * m)
    ac = np.fft.irfft(f * np.conj(f))[: max_lag + 1]
    if ac[0] <= 0:
        return float(m)
    rho = ac / ac[0]
    # sum up to the first negative autocorrelation (the initial positive sequence)
    neg = np.flatnonzero(rho[1:] < 0)
    k = neg[0] + 1 if neg.size else rho.size
    return float(m / max(1.0 + 2 * rho[1:k].sum(), 1.0))
