"""How often the calibration's intervals cover the truth, on simulated vehicles.

    .venv/bin/python -m samples.calibration_coverage --models halfcoach3,coach10 --seeds 1000:1040

A vehicle is drawn from the calibration's own prior (each fitted log-parameter
normal around the model's default with sd = its BOUNDS span / PRIOR_SPAN_SD,
truncated to BOUNDS: exactly the MAP's prior); the reference is the rail level
the estimator's model with those true parameters reads from a force record
(the only case where a "true" parameter exists: estimator parameters are
effective ones, not a simulator's), plus correlated noise (a 2 m moving average
of white noise, 15 % of the level's rms); for a model whose masses the static
weight constrains (``BOGIE_MASS_KG``), the measured weight is the true vehicle's
times a log-normal force error of ``WEIGHT_SD``, as the MAP assumes.  The run is calibrated in D1 from the
defaults and each fitted parameter's error in log space is compared with its
reported local sd.  The command prints, per model and pooled, the coverage at
1x and 2x the local sd and at the calibrated intervals (``interval_factors``),
and the factors that would cover 68 % and 95 % of the cases on these seeds.
``--diagnose`` adds the linearised checks of :class:`Diagnosis`; ``--single-start``
calibrates without the multi-start (the fit before it); ``--from-truth`` fits each
case once more with the truth as one more start and reports ``worse_minimum``, the
share of vehicles whose fit ended above the optimum the truth start reaches.

How ``MODEL_INTERVAL_FACTORS`` was measured (docs/accuracy-log.md "Uncertainties"), with the
multi-start: ``--models halfcoach3 --seeds 1000:1020`` then ``--seeds 1020:1080`` (80 vehicles)
and ``--models coach10 --seeds 1000:1010``, each model's ``factor68_modes`` / ``factor95_modes``
rounded up (before the multi-start: 1.4 / 7.5, the worse model's on seeds 0-39, 1000-1039 and
1000-1029 without the multi-start; coach10's 1010-1029 were measured too and did not move its
factors).  ``--save FILE`` keeps the cases (``load_cases``) and ``--saved FILE...`` re-reads them at
the current factors without fitting again.  The slow test ``tests/test_calibration_coverage.py``
holds them on other seeds (halfcoach3 100-123 and 2000-2023, coach10 100-109).
"""

from __future__ import annotations

# ruff: noqa: E402
if __name__ == "__main__":  # the command: one BLAS thread, set before numpy loads, as `trackforce`
    from trackforce.threads import set_one_thread  # (on 2 shared cores OpenBLAS's pool cost 3 x CPU)

    set_one_thread()

import argparse
import contextlib
import json
import time
from collections.abc import Iterator
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

import estimator.calibration as cal
from estimator.batch import estimate_profile
from estimator.calibration import (
    G_MPS2,
    INTERVAL_FACTORS,
    MODE_LEVELS,
    MODEL_INTERVAL_FACTORS,
    PRIOR_SPAN_SD,
    _Problem,
    bogie_mass_kg,
    calibrate,
    interval_factors,
    prior_draw,
)
from estimator.models import get_model
from estimator.profile import EstimateConfig, Geometry
from schemas.atomic import write_text

#: samples at 1 kHz of one case's force record (100 s at ~40 m/s: ~4 km of track)
N_SAMPLES = 100_000
#: reference noise: its rms relative to the level's, and its correlation length [grid samples]
NOISE_REL, NOISE_LEN = 0.15, 8


@dataclass(frozen=True)
class CoverageCase:
    """One calibrated simulated vehicle: per fitted parameter, the true and fitted
    log-parameters (relative to the default), the local sd of the fitted one and
    whether the calibrated 68 / 95 % intervals hold the true value."""

    model: str
    seed: int
    names: tuple[str, ...]
    x_true: np.ndarray
    x_fit: np.ndarray
    sd_log: np.ndarray
    in68: np.ndarray
    in95: np.ndarray
    elapsed_s: float
    diagnosis: Diagnosis | None = None
    #: competing modes the fit reported (within MODE_LEVELS[95] of its best cost)
    n_modes: int = 0
    #: the best cost of the multi-start's own starts minus that of the fit from the truth (a
    #: start added for this: > 0 means the fit missed a better optimum; nan: not run)
    missed_by: float = float("nan")
    #: the competing modes' log-parameters (relative to the default), their local sd and their
    #: cost above the best's, as the intervals see them (``FittedParameter.modes``)
    modes: tuple[tuple[np.ndarray, np.ndarray, float], ...] = ()
    #: how the intervals were built (``estimator.calibration.IntervalMethod``): "factors" the
    #: local sd scaled (``at_factors`` re-reads them at other factors), "profile" the profile likelihood
    intervals: str = "factors"
    #: per parameter, the 68 and 95 % intervals' half-widths in log space over the local sd
    #: (nan: not kept): how wide the intervals were in units of the local sd, vehicle by vehicle
    width68: np.ndarray | None = None
    width95: np.ndarray | None = None
    #: the profile's evaluations and wall time [s] (0: factors)
    profile_evaluations: int = 0
    profile_s: float = 0.0

    @property
    def z(self) -> np.ndarray:
        """|fitted - true| / local sd, per parameter."""
        return np.abs(self.x_fit - self.x_true) / self.sd_log

    def factor_needed(self, percent: int) -> np.ndarray:
        """Per parameter, the smallest factor f for which the ``percent`` % interval (the hull of
        the best's and the competing modes' within ``MODE_LEVELS[percent]``, each value *
        exp(-/+ f x its local sd)) holds the truth: the mode-aware counterpart of :attr:`z`
        (without competing modes, it is ``z``).  The box does not enter: the truth is inside it."""
        ends = [(self.x_fit, self.sd_log)] + [(x, s) for x, s, d in self.modes if d <= MODE_LEVELS[percent]]
        below = np.min([(x - self.x_true) / s for x, s in ends], axis=0)  # lower end reaches it
        above = np.min([(self.x_true - x) / s for x, s in ends], axis=0)  # upper end reaches it
        return np.clip(np.maximum(below, above), 0.0, None)


def _forces(seed: int, n: int, fs: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    t = (np.arange(n) * (1e9 / fs)).astype(np.int64)
    v = 40.0 + 3.0 * np.sin(np.arange(n) / fs / 11.0)
    d = np.cumsum(v) / fs
    base = rng.standard_normal(n).cumsum() / 20.0
    f = 55e3 + 3e3 * (base[None, :] + 0.3 * rng.standard_normal((4, n)).cumsum(axis=1) / 20.0)
    return t, f, d, v


def coverage_case(
    model: str,
    seed: int,
    n_samples: int = N_SAMPLES,
    diagnose: bool = False,
    multi_start: bool = True,
    from_truth: bool = False,
    intervals: str = "factors",
) -> CoverageCase:
    """Draw a vehicle of ``model`` from the prior (``seed``), simulate its reference, calibrate.
    ``diagnose``: also the linearised checks of :class:`Diagnosis` (``case.diagnosis``);
    ``multi_start``: the calibration's multi-start (False: the single fit from the defaults);
    ``from_truth``: also fit again with the truth as one more start, to measure whether the fit
    missed a better optimum (``case.missed_by``; the coverage is the first fit's); ``intervals``:
    how the calibration builds them (``estimator.calibration.IntervalMethod``)."""
    spec = get_model(model)
    start = spec.params_type()
    names = tuple(spec.fitted)
    lo = np.log([start.BOUNDS[k][0] for k in names])
    hi = np.log([start.BOUNDS[k][1] for k in names])
    rng = np.random.default_rng(100 + seed)
    x_true = prior_draw(rng, (hi - lo) / PRIOR_SPAN_SD, lo, hi)
    true = replace(  # type: ignore[type-var]
        start, **{k: float(getattr(start, k) * np.exp(x)) for k, x in zip(names, x_true, strict=True)}
    )
    t, f, d, v = _forces(seed, n_samples, 1000.0)
    cfg = EstimateConfig(model=model, line_hz=None)
    grid = estimate_profile(t, f, d, v, start, Geometry(), cfg)
    # the calibration's own forward model with the true parameters (grid increasing)
    forward = _Problem(t, f, d, v, Geometry(), cfg, grid, np.zeros(grid.chainage_m.size), start, None, None)
    level = forward.estimate(true, full=True)
    kernel = np.ones(NOISE_LEN) / np.sqrt(NOISE_LEN)
    noise = np.convolve(rng.standard_normal(level.size), kernel, mode="same")
    ref = np.where(grid.valid, level + NOISE_REL * np.nanstd(level) * noise, np.nan)
    # the static weight the forces would show: the true vehicle's, with the IWS's force error
    # drawn as the MAP assumes it (models without a weight in BOGIE_MASS_KG: none, no draw)
    mass = bogie_mass_kg(model, true)
    load = (
        mass * G_MPS2 * float(np.exp(cal.WEIGHT_SD * rng.standard_normal()))
        if mass is not None and cal.WEIGHT_SD
        else None
    )
    t0 = time.perf_counter()
    spy: contextlib.AbstractContextManager[dict[str, Any]] = (
        _capture() if diagnose else contextlib.nullcontext({})
    )

    def fit(extra: tuple[tuple[str, Any], ...] = (), multi: bool = multi_start) -> Any:
        return calibrate(
            t,
            f,
            d,
            v,
            Geometry(),
            cfg,
            grid,
            ref,
            start=start,
            transfer_kmh=None,
            max_fit_m=None,
            static_load=load,
            multi_start=multi,
            extra_starts=extra,
            intervals=intervals if not extra else "factors",  # type: ignore[arg-type]
        )

    with spy as seen:
        res = fit()
    elapsed = time.perf_counter() - t0
    missed = float("nan")
    if from_truth:  # the same first pass (same whitening): the costs of both calls compare
        ends = {x.name: x.cost for x in fit((("truth", true),), True).starts}
        own = min(c for n, c in ends.items() if n != "truth") if multi_start else ends["defaults"]
        missed = own - ends["truth"]
    x_fit = np.log([fp.value / fp.start for fp in res.fitted])
    true_v = np.array([getattr(true, k) for k in names])

    def inside(p: int) -> np.ndarray:
        iv = np.array([fp.interval(p) for fp in res.fitted])
        return (iv[:, 0] <= true_v) & (true_v <= iv[:, 1])

    def width(p: int) -> np.ndarray:
        iv = np.log(np.array([fp.interval(p) for fp in res.fitted]))
        return 0.5 * (iv[:, 1] - iv[:, 0]) / np.array([fp.sd_log for fp in res.fitted])

    return CoverageCase(
        model,
        seed,
        names,
        x_true,
        x_fit,
        np.array([fp.sd_log for fp in res.fitted]),
        inside(68),
        inside(95),
        elapsed,
        _diagnosis(seen, x_true, x_fit, (hi - lo) / PRIOR_SPAN_SD, NOISE_REL * np.nanstd(level), true)
        if diagnose
        else None,
        len(res.modes),
        missed,
        tuple(
            (
                np.log([fp.modes[i][0] / fp.start for fp in res.fitted]),
                np.array([fp.modes[i][1] for fp in res.fitted]),
                float(res.fitted[0].modes[i][2]),
            )
            for i in range(len(res.fitted[0].modes) if res.fitted else 0)
        ),
        res.intervals,
        width(68),
        width(95),
        res.profile_evaluations,
        res.profile_s,
    )


@dataclass(frozen=True)
class Diagnosis:
    """Why a case's error is what it is, in the linear (Laplace) picture, from the fit's own
    whitened Jacobian ``J`` at the MAP, its prior precision ``P`` and the known noise:

    - ``sd_exact``: the local sd the sandwich should give, with the noise's true covariance
      (the moving average's) in place of the Newey-West estimate from the residual;
    - ``error_linear``: the error the linear model predicts from this case's own noise and
      truth, A^-1 (-J' e - P x_true), A = J'J + P (e: the whitened residual at the truth)."""

    sd_exact: np.ndarray
    error_linear: np.ndarray


@contextlib.contextmanager
def _capture() -> Iterator[dict[str, Any]]:
    """Record the fit's whitened Jacobian, whitening and problem (diagnostics only: wraps a
    private function of estimator.calibration for the duration)."""
    seen: dict[str, Any] = {}
    original = cal._transfer_checks

    def spy(prob, jd, segments, cov, whiten, names):  # type: ignore[no-untyped-def]
        seen.update(prob=prob, jd=np.array(jd), whiten=whiten)
        return original(prob, jd, segments, cov, whiten, names)

    cal._transfer_checks = spy
    try:
        yield seen
    finally:
        cal._transfer_checks = original


def _diagnosis(
    seen: dict[str, Any],
    x_true: np.ndarray,
    x_fit: np.ndarray,
    sd_prior: np.ndarray,
    noise_sd: float,
    true: Any,
) -> Diagnosis:
    jd, w = seen["jd"], seen["whiten"]
    prec = np.diag(1.0 / sd_prior**2)
    a_inv = np.linalg.inv(jd.T @ jd + prec)
    m = jd.shape[0]
    s = np.zeros_like(prec)  # J' Cov(e) J for the moving-average noise (whitened)
    for lag in range(-(NOISE_LEN - 1), NOISE_LEN):
        g = (NOISE_LEN - abs(lag)) / NOISE_LEN * (w * noise_sd) ** 2
        a, b = (jd[: m - lag], jd[lag:]) if lag >= 0 else (jd[-lag:], jd[: m + lag])
        s += g * a.T @ b
    sd_exact = np.sqrt(np.diag(a_inv @ (0.5 * (s + s.T) + prec) @ a_inv))
    e = w * seen["prob"].residual(true)  # the model is exact: the residual at the truth is the noise
    lin = a_inv @ (-jd.T @ e - prec @ x_true) if e.size == m else np.full(x_fit.size, np.nan)
    return Diagnosis(sd_exact, lin)


def summary(cases: list[CoverageCase]) -> dict[str, float]:
    """Coverage at 1x / 2x local sd and at the calibrated intervals; the factors that cover 68 / 95 %."""
    z = np.concatenate([c.z for c in cases])
    return (
        {
            "cases": float(z.size),
            "vehicles": float(len(cases)),
            "within_1x": float(np.mean(z <= 1.0)),
            "within_2x": float(np.mean(z <= 2.0)),
            "in68": float(np.mean(np.concatenate([c.in68 for c in cases]))),
            "in95": float(np.mean(np.concatenate([c.in95 for c in cases]))),
            "factor68": float(np.quantile(z, 0.68)),
            "factor95": float(np.quantile(z, 0.95)),
            "vehicles_with_modes": float(np.mean([c.n_modes > 0 for c in cases])),
            # the factors that would make the intervals as built (with the competing modes) cover
            # 68 / 95 % of these cases: what MODEL_INTERVAL_FACTORS is derived from
            "factor68_modes": float(np.quantile(np.concatenate([c.factor_needed(68) for c in cases]), 0.68)),
            "factor95_modes": float(np.quantile(np.concatenate([c.factor_needed(95) for c in cases]), 0.95)),
            "seconds_per_fit": float(np.mean([c.elapsed_s for c in cases])),
        }
        | _width_summary(cases)
        | _diagnosis_summary(cases)
        | _missed_summary(cases)
    )


def _width_summary(cases: list[CoverageCase]) -> dict[str, float]:
    """The intervals' median half-width in local sd (log space) and, for the profile, its cost
    per vehicle (evaluations, seconds), where the cases kept them."""
    w = [c for c in cases if c.width68 is not None and c.width95 is not None]
    out: dict[str, float] = {}
    if w:
        out["width68_median"] = float(np.median(np.concatenate([c.width68 for c in w])))  # type: ignore[misc]
        out["width95_median"] = float(np.median(np.concatenate([c.width95 for c in w])))  # type: ignore[misc]
    prof = [c for c in cases if c.intervals == "profile"]
    if prof:
        out["profile_evaluations"] = float(np.mean([c.profile_evaluations for c in prof]))
        out["profile_s_per_fit"] = float(np.mean([c.profile_s for c in prof]))
    return out


def case_to_dict(c: CoverageCase) -> dict[str, Any]:
    """A case as JSON data (what the coverage and the factors are computed from)."""
    return {
        "model": c.model,
        "seed": c.seed,
        "names": list(c.names),
        "x_true": c.x_true.tolist(),
        "x_fit": c.x_fit.tolist(),
        "sd_log": c.sd_log.tolist(),
        "in68": c.in68.tolist(),
        "in95": c.in95.tolist(),
        "elapsed_s": c.elapsed_s,
        "n_modes": c.n_modes,
        "modes": [[x.tolist(), sd.tolist(), d] for x, sd, d in c.modes],
        "intervals": c.intervals,
        "width68": None if c.width68 is None else c.width68.tolist(),
        "width95": None if c.width95 is None else c.width95.tolist(),
        "profile_evaluations": c.profile_evaluations,
        "profile_s": c.profile_s,
    }


def load_cases(path: Path) -> list[CoverageCase]:
    """The cases ``--save`` wrote (their coverage can be recomputed at other factors)."""
    out = []
    for d in json.loads(path.read_text()):
        arr = {k: np.array(d[k], dtype=float) for k in ("x_true", "x_fit", "sd_log")}
        out.append(
            CoverageCase(
                d["model"], d["seed"], tuple(d["names"]), arr["x_true"], arr["x_fit"], arr["sd_log"],
                np.array(d["in68"], bool), np.array(d["in95"], bool), d["elapsed_s"], None, d["n_modes"],
                modes=tuple((np.array(x), np.array(sd), float(dd)) for x, sd, dd in d["modes"]),
                intervals=d.get("intervals", "factors"),
                width68=None if d.get("width68") is None else np.array(d["width68"], float),
                width95=None if d.get("width95") is None else np.array(d["width95"], float),
                profile_evaluations=d.get("profile_evaluations", 0), profile_s=d.get("profile_s", 0.0),
            )
        )  # fmt: skip
    return out


def coverage_spread(
    cases: list[CoverageCase], percent: int, factor: float | None = None, draws: int = 2000
) -> tuple[float, float]:
    """The 1 / 99 % of the coverage of the ``percent`` % interval built with ``factor`` (None:
    each case's model's, :func:`interval_factors`), over bootstrap resamples of the vehicles (a
    vehicle's parameters are correlated: resampled whole; a profile case, with ``factor`` None:
    its own intervals)."""
    hit = [
        (c.in68 if percent == 68 else c.in95)
        if c.intervals != "factors" and factor is None  # a profile case: as measured
        else c.factor_needed(percent) <= (factor or interval_factors(c.model)[percent])
        for c in cases
    ]
    rng = np.random.default_rng(0)
    cov = [
        np.mean(np.concatenate([hit[i] for i in rng.integers(0, len(hit), len(hit))])) for _ in range(draws)
    ]
    return float(np.quantile(cov, 0.01)), float(np.quantile(cov, 0.99))


def at_factors(c: CoverageCase, factors: dict[int, float] | None = None) -> CoverageCase:
    """``c`` with ``in68`` / ``in95`` recomputed for the intervals built with ``factors`` (None: its
    model's current :func:`interval_factors`): how saved cases are re-read after the factors moved
    (the truth is inside the box, so the box's clip does not enter)."""
    if c.intervals != "factors":  # a profile interval has no factor: as it was measured
        return c
    f = factors or interval_factors(c.model)
    return replace(c, in68=c.factor_needed(68) <= f[68], in95=c.factor_needed(95) <= f[95])


def factor_spread(cases: list[CoverageCase], percent: int, draws: int = 2000) -> tuple[float, float]:
    """The 5 / 95 % of the mode-aware factor for ``percent`` % (``factor68_modes`` /
    ``factor95_modes`` of :func:`summary`) over bootstrap resamples of the vehicles: how well
    these vehicles determine it."""
    need = [c.factor_needed(percent) for c in cases]
    rng = np.random.default_rng(0)
    q = [
        np.quantile(np.concatenate([need[i] for i in rng.integers(0, len(need), len(need))]), percent / 100)
        for _ in range(draws)
    ]
    return float(np.quantile(q, 0.05)), float(np.quantile(q, 0.95))


def _missed_summary(cases: list[CoverageCase]) -> dict[str, float]:
    """The share of vehicles whose fit ended in a worse optimum than the fit from the truth finds
    (by more than 0.5 of cost, the 68 % likelihood-ratio level), where that was run."""
    m = np.array([c.missed_by for c in cases if np.isfinite(c.missed_by)])
    return {"worse_minimum": float(np.mean(m > 0.5))} if m.size else {}


def _diagnosis_summary(cases: list[CoverageCase]) -> dict[str, float]:
    """Local sd / exact linearised sd (median, 5 and 95 %); coverage of the linear prediction;
    the share of vehicles whose error leaves the linear prediction by > 2 local sd somewhere
    (a curved valley or a second mode)."""
    ds = [(c, c.diagnosis) for c in cases if c.diagnosis is not None]
    if not ds:
        return {}
    ratio = np.concatenate([c.sd_log / d.sd_exact for c, d in ds])
    z_lin = np.concatenate([np.abs(d.error_linear) / c.sd_log for c, d in ds])
    off = [np.nanmax(np.abs(c.x_fit - c.x_true - d.error_linear) / c.sd_log) > 2.0 for c, d in ds]
    return {
        "sd_over_exact_median": float(np.median(ratio)),
        "sd_over_exact_p5": float(np.quantile(ratio, 0.05)),
        "sd_over_exact_p95": float(np.quantile(ratio, 0.95)),
        "linear_within_1x": float(np.mean(z_lin <= 1.0)),
        "linear_within_2x": float(np.mean(z_lin <= 2.0)),
        "vehicles_off_linear": float(np.mean(off)),
    }


def _report(by_model: dict[str, list[CoverageCase]]) -> None:
    """Print per model and pooled: :func:`summary`, the coverage's bootstrap spread at the
    current factors and the mode-aware factors' bootstrap spread."""
    every = [c for cs in by_model.values() for c in cs]
    for name, cs in [*by_model.items(), ("pooled", every)]:
        print(name, {k: round(v, 3) for k, v in summary(cs).items()}, flush=True)
        if any(c.intervals == "profile" for c in cs):  # the same fits, with the scaled local sd
            s = summary([at_factors(replace(c, intervals="factors")) for c in cs])
            print(f"{name}, the same fits at the factors: in68 {s['in68']:.3f}, in95 {s['in95']:.3f}")
        for p in (68, 95):
            lo, hi = coverage_spread(cs, p)
            flo, fhi = factor_spread(cs, p)
            print(
                f"{name}: coverage of the {p} % interval, 1-99 % of the bootstrap over vehicles: "
                f"{lo:.3f}-{hi:.3f}; the mode-aware factor for {p} %, 5-95 %: {flo:.2f}-{fhi:.2f}"
            )


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--models", default="halfcoach3,coach10")
    ap.add_argument("--seeds", default="1000:1040", help="first:last+1")
    ap.add_argument("--diagnose", action="store_true", help="also the linearised checks (Diagnosis)")
    ap.add_argument("--single-start", action="store_true", help="no multi-start (the fit before it)")
    ap.add_argument(
        "--from-truth",
        action="store_true",
        help="also fit from the truth: did the fit miss a better optimum?",
    )
    ap.add_argument(
        "--intervals",
        choices=["factors", "profile"],
        default="factors",
        help="how the calibration builds the intervals (profile: the profile likelihood)",
    )
    ap.add_argument("--save", type=Path, default=None, help="write the cases as JSON (load_cases reads it)")
    ap.add_argument(
        "--saved",
        type=Path,
        nargs="+",
        default=None,
        help="fit nothing: re-read the cases these --save files hold, at the current factors",
    )
    a = ap.parse_args(argv)
    print(f"calibrated intervals: local sd x {MODEL_INTERVAL_FACTORS} (other models {INTERVAL_FACTORS})")
    by_model: dict[str, list[CoverageCase]] = {}
    if a.saved is not None:
        for path in a.saved:
            for c in load_cases(path):
                by_model.setdefault(c.model, []).append(at_factors(c))
        _report(by_model)
        return
    s0, s1 = (int(x) for x in a.seeds.split(":"))
    every: list[CoverageCase] = []
    for model in a.models.split(","):
        cases = by_model.setdefault(model, [])
        for seed in range(s0, s1):
            c = coverage_case(
                model,
                seed,
                diagnose=a.diagnose,
                multi_start=not a.single_start,
                from_truth=a.from_truth,
                intervals=a.intervals,
            )
            cases.append(c)
            print(
                f"{model} seed {seed}: {c.elapsed_s:.1f} s, |error| / local sd {np.round(c.z, 2).tolist()}, "
                f"modes {c.n_modes}, in68 {int(c.in68.sum())}/{c.in68.size}, in95 {int(c.in95.sum())}/{c.in95.size}"
                + (f", missed by {c.missed_by:.2f}" if np.isfinite(c.missed_by) else "")
                + (
                    f", profile {c.profile_evaluations} evaluations in {c.profile_s:.1f} s"
                    if c.intervals == "profile"
                    else ""
                ),
                flush=True,
            )
            if a.save is not None:
                write_text(a.save, json.dumps([case_to_dict(x) for x in every + cases]))
        every += cases
    _report(by_model)


if __name__ == "__main__":
    main()
