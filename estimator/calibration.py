"""Self-calibration: fit a model's parameters to the reference (METHOD.md:
the paper fitted Table 2 on its calibration run with a gradient-based least
squares; so do we, bounded and positive, from the defaults).

The fit works in log-parameters (positive by construction; bounds are
factors of the starting value, ``BOUNDS`` of each parameter class), with
``scipy.optimize.least_squares`` on the residual estimate - reference [mm]
over the valid grid.  Everything that does not depend on the parameters is
done once (:func:`estimator.inputs.prepare_inputs`, the same step the
estimate runs: gap bridging, the lines taken out, anti-alias decimation to
~250 Hz, positions), so that one evaluation costs a few tens of milliseconds on a
30 km run.

What makes one run's fit transfer to other speeds (issue #11):

- **Fit band.** A model fitted in D1 at 160 km/h has seen 1.8-14.8 Hz; at
  100 km/h D1 reaches down to 1.1 Hz, at 200 km/h up to 18.5 Hz.  The fit
  therefore runs in a wider wavelength band, D1's edges scaled by the run's
  speed over the speeds the parameters will be used at (``transfer_kmh``),
  so that the frequencies every target speed needs in D1 are fitted.
  The reported R and RMSE stay in the configured band (D1).
- **MAP, physically bounded.** Each fitted parameter has a log-normal prior
  centred on the model's default, wide enough that its physical range
  (``BOUNDS``) is +/- 2 sd, and the box of ``BOUNDS`` itself.  The data term
  is whitened by the residual's sd and its correlation along the track
  (band-passed samples are not independent: ``n_effective``).  A parameter
  the run does not inform is decided by its prior instead of wandering.
- **The static weight.** The mean of the four forces' sum is the weight on the
  instrumented bogie; for the models in ``BOGIE_MASS_KG`` (coach10) it is one more
  residual of the MAP, the model's bogie mass against it within ``WEIGHT_SD``: what
  the high-passed data cannot tell about the masses (the carbody on its secondary sits
  below D1 at 160 km/h and inside it at 100 km/h), the scale can.
- **Identifiability.** The posterior covariance (Gauss-Newton on the whitened
  data + prior, sandwich form) gives each parameter's local sd; the ratio of posterior to prior
  sd says how much this run informed it (1: not at all).  The local sd is
  not a calibrated sd (the posterior is not Gaussian: curved valleys, a second
  mode): the reported 68 / 95 % intervals scale it by the model's factors
  (``MODEL_INTERVAL_FACTORS``), measured on simulated vehicles drawn from the prior;
  ``intervals="profile"`` builds them from each parameter's profile likelihood instead
  (:func:`_profile_intervals`, per run, no factor, several times the fit's cost).  Parameters with a
  ratio above ``UNIDENTIFIED_RATIO`` are reported as unidentified, with the
  advice to add a run at a second speed.
- **Held-out check.** The fit uses windows of the run; R on the rest of the
  run (``r_holdout``) is a cross-validation of the calibration itself.
- **Multi-start, competing modes.** One run's posterior has a second mode where
  the primary and secondary suspensions swap roles; a single fit from the defaults
  can end in the worse one.  The fit is repeated from the first fit with the
  suspensions swapped (``SWAPS``), the lowest posterior cost kept (a start that comes back to
  an end already found, or is clearly worse than the best, is stopped early: ``_Watch``); the other optima
  within ``MODE_LEVELS`` are reported (``CalibrationResult.modes``) and each interval
  holds those within its likelihood-ratio level.

``bounded=False`` fits without prior and without the box (positive only),
to show what a parameter that runs to its bound would do.

(Over 400 lines on purpose: the prepared problem, the joint fit of several
runs and the optimiser loop with its uncertainty are one algorithm sharing
private state; the input preparation and the gridding it uses live in
``inputs.py`` and ``gridding.py``.)
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace
from typing import Any, Literal

import numpy as np
import scipy.optimize
import scipy.signal

from estimator.bands import BandPass, bandpass, bandpass_edges
from estimator.correction import (
    DEFAULT_SETTINGS,
    Equalizer,
    EqualizerFit,
    EqualizerSettings,
    basis_outputs,
    curvature,
    ridge_solve,
)
from estimator.gaps import bridge
from estimator.gridding import BinMap
from estimator.inputs import ModelInputs, prepare_inputs, start_level
from estimator.lines import notch_sos
from estimator.metrics import compare, shift
from estimator.models import VehicleParams, get_model
from estimator.profile import REV_NOTCH_WIDTH, EstimateConfig, Geometry, Profile
from schemas.errors import ParameterError

CAL_RATE_HZ = 250.0  # when the estimate itself runs at full rate
#: a parameter whose posterior sd is above this share of its prior sd is reported unidentified
UNIDENTIFIED_RATIO = 0.5
#: speeds [km/h] the calibrated parameters are meant for: the fit band covers D1 at all of them.
#: 50 (was 90, then 60): on a 160 km/h run the slowest target's block reaches 80 m (0.56 Hz),
#: below the carbody's modes on its secondary; the estimate's low-speed mask starts at the same
#: speed (``EstimateConfig.min_speed_mps``, tested): below it D1 reaches what no fit saw.  Chosen
#: by the worst case over both worlds and both dev seed sets: with the whole default (the line
#: cancellation, the equalizer) 60 / 55 / 50 / 45 gave 0.9713 / 0.9713 / 0.9713 / 0.9711 with the
#: mask at 45 km/h, and 50 with the mask at 50 km/h 0.9736 (docs/accuracy-log.md "The worst dev
#: runs"); before them 90 / 80 / 70 / 60 / 50 / 40: 0.964 / 0.965 / 0.965 / 0.965 / 0.966 / 0.964
#: (50 cost world B's cal160 and v200 up to 0.002 then, 0.0001 now; 40 lands world A dev2 in
#: another optimum) ("Calibration that transfers")
TRANSFER_KMH = (50.0, 220.0)
#: extend the fit band to shorter wavelengths too (False: only longer; OBJECTIVE "band")
EXTEND_SHORT = True
#: prior sd of each log-parameter: its BOUNDS span 4 sd
PRIOR_SPAN_SD = 4.0
#: an unidentified parameter "matters" at a speed when its uncertainty alone moves the estimate
#: there by more than this share of the reference's rms (about 0.005 of R)
TRANSFER_MATTERS = 0.1
#: what the fit minimises: "speeds" the configured band as each target speed sees it (the
#: slowest, the run's own, the fastest of ``transfer_kmh``), each relative to its reference,
#: side by side; "band" the residual in one band covering them all (``fit_band_m``); "d1" the
#: configured band only.  Chosen by the worst case over both worlds and two dev seed sets
#: (docs/accuracy-log.md "Decisions"): speeds 0.925, band 0.927 (a tie; next worst 0.953 against 0.927), d1 0.916
OBJECTIVE: Literal["speeds", "band", "d1"] = "speeds"
#: standard gravity [m/s^2]
G_MPS2 = 9.80665
#: the static weight on the instrumented bogie (the mean of the four measured forces' sum)
#: constrains the model's masses: sd of log(model's weight / measured weight).  An IWS is
#: calibrated in force to about 1-3 % per wheel (gain, taring offset) and the carbody's centre
#: of mass need not be midway between the bogies: 5 %, a physical tolerance, not tuned (on the
#: dev seeds 2 % was measured beside it: docs/accuracy-log.md "Decisions").  None: not used
WEIGHT_SD: float | None = 0.05
#: per model, the mass [kg] the instrumented bogie's four wheels carry at rest, as a sum of
#: its parameters (the carbody's share midway between its bogies).  Only the default model: the
#: paper's halfcoach3 is calibrated as the paper did (and halfcoach5 was not measured with it)
BOGIE_MASS_KG: dict[str, dict[str, float]] = {"coach10": {"m_w": 2.0, "m_b": 1.0, "m_c": 0.5}}


def bogie_mass_kg(model: str, params: VehicleParams) -> float | None:
    """The mass [kg] the instrumented bogie's wheels carry at rest in ``model`` with ``params``
    (None: the model has no such sum in ``BOGIE_MASS_KG``).

    Examples
    --------
    >>> from estimator.models import get_model
    >>> bogie_mass_kg("coach10", get_model("coach10").params_type())
    23480.0
    >>> bogie_mass_kg("halfcoach3", get_model("halfcoach3").params_type()) is None
    True
    """
    coef = BOGIE_MASS_KG.get(model)
    if coef is None:
        return None
    return float(sum(c * getattr(params, n) for n, c in coef.items()))


def static_load_n(forces_n: np.ndarray) -> float:
    """The static weight [N] on the instrumented bogie: the mean over the run of the four
    forces' sum (samples where one is missing left out; NaN if none is whole)."""
    f = np.asarray(forces_n, dtype=np.float64)
    total = f.sum(axis=0)
    ok = np.isfinite(total)
    return float(total[ok].mean()) if ok.any() else float("nan")


def target_speeds_kmh(speed_kmh: float, transfer_kmh: tuple[float, float]) -> tuple[float, ...]:
    """The speeds a run at ``speed_kmh`` is fitted for: both ends of ``transfer_kmh`` and the
    run's own speed (once, if it is an end), also where it lies outside them (a run at 80 km/h
    with the range starting at 90 is fitted in its own D1 too: it was clamped to 90 before).

    Examples
    --------
    >>> target_speeds_kmh(160.0, (90.0, 220.0))
    (90.0, 160.0, 220.0)
    >>> target_speeds_kmh(80.0, (90.0, 220.0))
    (80.0, 90.0, 220.0)
    """
    lo, hi = transfer_kmh
    return tuple(sorted({lo, speed_kmh, hi}))


def fit_band_m(
    band_m: tuple[float, float], speed_kmh: float, transfer_kmh: tuple[float, float] | None
) -> tuple[float, float]:
    """Wavelength band [m] a run at ``speed_kmh`` must be fitted in so that it
    covers the frequencies of ``band_m`` at every speed in ``transfer_kmh``
    (never narrower than ``band_m``; None: ``band_m`` itself).

    Examples
    --------
    >>> [round(x, 2) for x in fit_band_m((3.0, 25.0), 160.0, (100.0, 200.0))]
    [2.4, 40.0]
    """
    lo, hi = band_m
    if transfer_kmh is None:
        return lo, hi
    v_lo, v_hi = transfer_kmh
    lo_fit = min(lo, lo * speed_kmh / v_hi) if EXTEND_SHORT else lo
    return lo_fit, max(hi, hi * speed_kmh / v_lo)


#: the calibrated intervals, per model: the local sd of the log-parameter (Laplace at the MAP,
#: sandwich form) times these factors, with the competing modes of the multi-start in the hull,
#: covers the truth at the stated rate on simulated vehicles drawn from the prior.  Measured, not
#: Gaussian theory (the local sd is right for a linear model, within 1 % of the exact one, but the
#: posterior of one run is not Gaussian: curved valleys, competing modes), mode-aware (the factor
#: each case needs with its modes in the hull: ``samples/calibration_coverage.py``,
#: ``factor68_modes`` / ``factor95_modes``), with the multi-start of branch ``intervals``, rounded
#: up: halfcoach3 on 80 vehicles (seeds 1000-1079) 1.27 / 3.32 (on the first 20, 1.25 / 2.55: its
#: 95 % factor was 2.6 until the 60 more; 2.6 covers 88.7 % of the held-out 2000-2023, 3.4 94.6 %),
#: coach10 on 10 (1000-1009) 1.25 / 5.59.  coach10 on 30 (1000-1029) says 1.04 / 2.29, but its
#: held-out vehicles (100-109) need 1.27 / 4.07 (at 1.1 / 2.3: 58 / 93 %): its sets of 10-20 spread
#: wider than 30 vehicles determine, so its factors stay (docs/accuracy-log.md "Uncertainties"; held by
#: tests/test_calibration_coverage.py on other seeds).  Before the multi-start, one set for both,
#: the worse model's: 1.4 / 7.5
MODEL_INTERVAL_FACTORS: dict[str, dict[int, float]] = {
    "halfcoach3": {68: 1.3, 95: 3.4},
    "coach10": {68: 1.3, 95: 5.6},
}
#: a model not measured (halfcoach5): the larger factor of the measured models at each level
INTERVAL_FACTORS: dict[int, float] = {p: max(f[p] for f in MODEL_INTERVAL_FACTORS.values()) for p in (68, 95)}


def interval_factors(model: str) -> dict[int, float]:
    """The calibrated interval factors of ``model`` (68 and 95 %: x the local sd of the log).

    Examples
    --------
    >>> interval_factors("coach10")[95] > interval_factors("halfcoach3")[95]
    True
    >>> interval_factors("halfcoach5") == INTERVAL_FACTORS
    True
    """
    return MODEL_INTERVAL_FACTORS.get(model, INTERVAL_FACTORS)


#: per model, the parameter pairs whose exchange is the fit's known second mode: primary and
#: secondary suspension swapping roles (halfcoach3 seed 6 fits k1 x0.21, k2 x7.9 where the truth
#: is k1 x0.83, k2 x0.17 at the same cost: docs/accuracy-log.md "Uncertainties").  The multi-start
#: fits from the first fit with both pairs and with the stiffnesses alone exchanged (as factors
#: of the defaults, i.e. per bogie for coach10, whose defaults are close per bogie)
SWAPS: dict[str, tuple[tuple[str, str], ...]] = {
    "halfcoach3": (("k1", "k2"), ("c1", "c2")),
    "halfcoach5": (("k_p", "k_s"), ("c_p", "c_s")),
    "coach10": (("k_p", "k_s"), ("c_p", "c_s")),
}
#: starts drawn from the prior besides the defaults and the swaps (seeded: a fit is repeatable)
PRIOR_STARTS = 0
#: a mode whose negative log posterior is within this of the best's is a competing mode, at the
#: likelihood-ratio levels of one parameter: 0.5 (68 %) and 1.92 (95 %, chi2(1) / 2).  The data term
#: is whitened to unit variance per effective sample (``n_effective``), so the cost is in units of
#: a log likelihood; an interval holds every competing mode within its level
MODE_LEVELS: dict[int, float] = {68: 0.5, 95: 1.92}
#: two ends of the multi-start are one mode when every log-parameter is within this many local sd
#: (or 2 % of its value, where the local sd is tiny)
SAME_MODE_SD = 1.0
#: ends of the loose multi-start passes within this of the best's cost are refined at full
#: tolerance (the loose pass stops at a relative cost change of 1e-3)
REFINE_MARGIN = 10.0
#: a loose start is abandoned when this many times its recent decrease per iteration would still
#: leave it more than ``REFINE_MARGIN`` above the best cost (it would not be refined): on the
#: traced starts (coach10 1000-1004, 1028 of the coverage case, the dev cal160 runs) the cost
#: left to fall was at most 3.2 times the larger of the last two decreases in a loose pass and 6.2
#: in a refinement
ABANDON_DECREASE = 10.0
#: how ``calibrate`` builds the 68 / 95 % intervals: "factors" the local sd scaled by the model's
#: measured factors (``MODEL_INTERVAL_FACTORS``, the default), "profile" the profile likelihood of
#: each parameter (:func:`_profile_intervals`: per vehicle, no factor; several constrained refits
#: per parameter, so several times the fit's cost: docs/accuracy-log.md "Uncertainties")
IntervalMethod = Literal["factors", "profile"]
INTERVAL_METHODS: tuple[str, ...] = ("factors", "profile")
#: the profile's end is found when its signed root sqrt(2 (cost - best)) is within this of the
#: level's (relative, plus the absolute 0.02: a cost within ~0.05 of the level at 95 %)
PROFILE_TOL = 0.03
#: constrained refits per level and end before the profile's end is taken where it stands
PROFILE_STEPS = 8
#: Gauss-Newton steps of one constrained refit at most, and the cost gain below which it stops
#: (in units of a log likelihood: the levels are 0.5 and 1.92)
PROFILE_ITERATIONS = 20
PROFILE_GAIN = 2e-3
#: a refit this far below the fit's own cost restarts the profile from it (in a log likelihood)
PROFILE_LOWER = 0.05


@dataclass(frozen=True)
class FittedParameter:
    name: str
    unit: str
    start: float
    value: float
    #: local sd (curvature of the posterior at the MAP, sandwich form), same unit; NOT a
    #: calibrated 1 sd: :meth:`interval` is (the local sd of the log-parameter, scaled)
    sd: float
    lower: float
    upper: float
    at_bound: bool
    #: posterior sd / prior sd of the log-parameter: 0 = pinned by the data, 1 = the data said nothing
    prior_ratio: float = float("nan")
    #: local sd of log(value) (``sd / value``; nan: not computed)
    sd_log: float = float("nan")
    #: the competing modes of the fit (``CalibrationResult.modes``): (value, local sd of its log,
    #: its cost above the best's) each; an interval holds those within its ``MODE_LEVELS``
    modes: tuple[tuple[float, float, float], ...] = ()
    #: the calibrated factors of its model, 68 and 95 % (:func:`interval_factors`; None: ``INTERVAL_FACTORS``)
    factors: tuple[float, float] | None = None
    #: the profile-likelihood intervals, 68 and 95 % (same unit; None: the intervals are the
    #: scaled local sd's, ``factors``): :func:`_profile_intervals`
    profile: tuple[tuple[float, float], tuple[float, float]] | None = None

    @property
    def identified(self) -> bool:
        """False when the data barely narrowed the prior (no prior, unbounded fit: True)."""
        return not bool(self.prior_ratio > UNIDENTIFIED_RATIO)

    def interval(self, percent: int) -> tuple[float, float]:
        """The calibrated ``percent`` % interval (68 or 95), same unit: value * exp(-/+ factor
        * sd_log), log-symmetric (the fit is in log-parameters), inside [lower, upper].

        Examples
        --------
        >>> f = FittedParameter("k", "N/m", 1.0, 2.0, 0.2, 0.1, 10.0, False, 0.1, 0.1)
        >>> lo, hi = f.interval(68)
        >>> round(lo * hi, 6) == 4.0  # log-symmetric around the value
        True
        """
        if percent not in INTERVAL_FACTORS:
            raise ParameterError(f"interval of {percent} %: only {sorted(INTERVAL_FACTORS)} are calibrated")
        sd_log = self.sd_log if np.isfinite(self.sd_log) else self.sd / self.value
        if self.profile is not None:
            # the profile's interval, and each competing mode's own region at what is left of the
            # level above its cost (its local quadratic: sqrt(2 (level - delta)) local sd)
            lo, hi = self.profile[(68, 95).index(percent)]
            lvl = MODE_LEVELS[percent]
            for v, s, d in self.modes:
                if d <= lvl:
                    w = float(np.sqrt(2.0 * (lvl - d))) * s
                    lo, hi = min(lo, v * np.exp(-w)), max(hi, v * np.exp(w))
            return float(max(lo, self.lower)), float(min(hi, self.upper))
        f = INTERVAL_FACTORS[percent] if self.factors is None else self.factors[(68, 95).index(percent)]
        # the best mode's local interval, and every competing mode's within this level (a
        # likelihood-ratio region holds all of them: the data cannot exclude one)
        ends = [(self.value, sd_log)] + [(v, s) for v, s, d in self.modes if d <= MODE_LEVELS[percent]]
        return (
            float(max(min(v * np.exp(-f * s) for v, s in ends), self.lower)),
            float(min(max(v * np.exp(f * s) for v, s in ends), self.upper)),
        )

    def to_dict(self) -> dict[str, Any]:
        return (
            {
                k: getattr(self, k)
                for k in ("name", "unit", "start", "value", "sd", "lower", "upper", "at_bound", "prior_ratio")
            }
            | {"sd_log": self.sd_log, "identified": self.identified}
            | {"modes": [list(m) for m in self.modes]}
            | {f"interval_{p}": list(self.interval(p)) for p in INTERVAL_FACTORS}
            | {"interval_method": "factors" if self.profile is None else "profile"}
        )


@dataclass(frozen=True)
class TransferCheck:
    """What the fitted parameters' uncertainty does to the estimate at one target speed:
    the rms change of the estimate in the configured band as that speed sees it, relative to
    the reference's rms there (0.1: R can move by ~0.005), from the posterior covariance scaled
    to the calibrated 68 % intervals (``INTERVAL_FACTORS``; every parameter marginalised) and
    from each parameter alone."""

    speed_kmh: float
    relative_sd: float
    by_parameter: dict[str, float]

    def to_dict(self) -> dict[str, Any]:
        return {
            "speed_kmh": self.speed_kmh,
            "relative_sd": self.relative_sd,
            "by_parameter": self.by_parameter,
        }


@dataclass(frozen=True)
class FitStart:
    """One start of the multi-start and where it ended: its name ("defaults", "swap k1-k2",
    "prior draw 1", ...), its negative log posterior at the end (whitened data + prior + weight,
    the same whitening for every start) and the fitted log-parameters (relative to the defaults)."""

    name: str
    cost: float
    x: tuple[float, ...]
    evaluations: int
    #: why it was not fitted to the end ("": it was): "= NAME" it started at NAME's end, "back to
    #: NAME" it came within ``SAME_MODE_SD`` local sd of NAME's end, "worse by C" it was abandoned
    #: ``C`` above the best (:class:`_Watch`)
    stopped: str = ""

    def to_dict(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "cost": self.cost,
            "x": list(self.x),
            "evaluations": self.evaluations,
            "stopped": self.stopped,
        }


@dataclass(frozen=True)
class CompetingMode:
    """Another optimum of the fit, as good as the best within ``MODE_LEVELS[95]`` of its negative
    log posterior: the data cannot exclude it.  ``differs``: the parameters on which it differs
    from the best by more than 2 local sd (best's value, this one's); ``tells_apart``: per target
    speed [km/h], the rms difference of the two parameter sets' estimates there relative to the
    reference's rms (where it is large, a run at that speed would tell them apart)."""

    start: str
    delta_cost: float
    params: dict[str, float]
    differs: dict[str, tuple[float, float]]
    tells_apart: dict[float, float]

    def describe(self) -> str:
        diff = ", ".join(
            f"{n} {a:.3g} vs {b:.3g}" for n, a, b in ((n, *ab) for n, ab in self.differs.items())
        )
        apart = ", ".join(f"{d:.1%} at {v:.0f} km/h" for v, d in sorted(self.tells_apart.items()))
        return (
            f"a competing mode (from {self.start}), cost +{self.delta_cost:.2f} over the best: "
            f"{diff or 'within 2 local sd'}; the two estimates differ by {apart} (rms, of the reference's)"
        )

    def to_dict(self) -> dict[str, Any]:
        return {
            "start": self.start,
            "delta_cost": self.delta_cost,
            "params": self.params,
            "differs": {n: list(ab) for n, ab in self.differs.items()},
            "tells_apart": {f"{v:g}": d for v, d in self.tells_apart.items()},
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
    #: R in the configured band on the parts of the run(s) the fit did not use (nan: it used all)
    r_holdout: float = float("nan")
    #: the wavelength band the fit ran in [m]
    fit_band_m: tuple[float, float] = (float("nan"), float("nan"))
    bounded: bool = True
    #: the weakest combinations of log-parameters (least informed by the data), as text
    weak_directions: tuple[str, ...] = ()
    #: per target speed: how much the parameters' uncertainty moves the estimate there
    transfer: tuple[TransferCheck, ...] = ()
    #: the calibration runs' median speeds [km/h]
    run_speeds_kmh: tuple[float, ...] = ()
    #: the speeds [km/h] the parameters were fitted for (``transfer_kmh``; None: the run's own band only)
    transfer_kmh: tuple[float, float] | None = None
    #: the mass on the instrumented bogie [kg]: measured (static weight / g), the fitted
    #: model's (``BOGIE_MASS_KG``); None: the fit did not use the weight
    weight_kg: tuple[float, float] | None = None
    #: the output correction fitted after the parameters (None: none; :func:`fit_equalizer_runs`)
    equalizer: EqualizerFit | None = None
    #: the multi-start: every start and where it ended (the best is ``params``)
    starts: tuple[FitStart, ...] = ()
    #: the other optima within ``MODE_LEVELS[95]`` of the best's cost (the intervals hold them)
    modes: tuple[CompetingMode, ...] = ()
    #: how the intervals were built (``IntervalMethod``) and what the profile cost (its
    #: evaluations and wall time [s], not in ``evaluations`` / ``elapsed_s``: the fit's own)
    intervals: str = "factors"
    profile_evaluations: int = 0
    profile_s: float = 0.0
    #: how far below the fit's cost the profile's lowest refit came (<= 0; the intervals are
    #: the likelihood ratio to that point: the fit had stopped short in a flat valley)
    profile_below: float = 0.0

    @property
    def interval_factors(self) -> dict[int, float]:
        """The calibrated interval factors the intervals of this fit use (its model's)."""
        return interval_factors(self.model)

    def matters_elsewhere(self, identified: bool = False) -> dict[str, list[float]]:
        """Unidentified parameters (``identified``: the identified ones) whose uncertainty alone
        moves the estimate at a target speed away from the calibration runs' by more than
        ``TRANSFER_MATTERS`` -> those speeds."""
        out: dict[str, list[float]] = {}
        names = [f.name for f in self.fitted if f.identified] if identified else self.unidentified
        for t in self.transfer:
            if any(abs(t.speed_kmh - v) < 10.0 for v in self.run_speeds_kmh):
                continue
            for name in names:
                if t.by_parameter.get(name, 0.0) > TRANSFER_MATTERS:
                    out.setdefault(name, []).append(t.speed_kmh)
        return out

    @property
    def at_bound(self) -> list[str]:
        return [f.name for f in self.fitted if f.at_bound]

    @property
    def unidentified(self) -> list[str]:
        return [f.name for f in self.fitted if not f.identified]

    def warnings(self) -> list[str]:
        """What a user should know before using these parameters at other speeds."""
        out = []
        matters = self.matters_elsewhere()
        if matters:
            where = "; ".join(f"{n} at {', '.join(f'{v:.0f}' for v in vs)} km/h" for n, vs in matters.items())
            v_run = ", ".join(f"{v:.0f}" for v in self.run_speeds_kmh)
            out.append(
                f"{', '.join(matters)} not identified by the calibration run(s) at {v_run} km/h (they "
                f"are decided by their prior, around the model's defaults) and they matter at other speeds ({where}: their "
                f"uncertainty moves the estimate by more than {TRANSFER_MATTERS:.0%} rms). Fix: "
                f"calibrate on a second run at another speed together with this one, e.g. "
                f"`trackforce calibrate RUN_160 RUN_100 --out VEHICLE.toml`."
            )
        sensitive = self.matters_elsewhere(identified=True)
        if sensitive:
            # identified, yet still uncertain enough to move the estimate elsewhere: the run saw it
            # at its own speed, where it matters less than at the other one
            by_speed = {t.speed_kmh: t.by_parameter for t in self.transfer}
            together = {t.speed_kmh: t.relative_sd for t in self.transfer}
            where = "; ".join(
                f"{n} at " + ", ".join(f"{v:.0f} km/h by {by_speed[v][n]:.1%}" for v in vs)
                for n, vs in sensitive.items()
            )
            v_run = ", ".join(f"{v:.0f}" for v in self.run_speeds_kmh)
            # the speed where one of them moves the estimate most: a run there pins it
            far = max(((v, by_speed[v][n]) for n, vs in sensitive.items() for v in vs), key=lambda x: x[1])[0]
            out.append(
                f"{', '.join(sensitive)} identified by the calibration run(s) at {v_run} km/h, but "
                f"their uncertainty alone still moves the estimate at other speeds by more than "
                f"{TRANSFER_MATTERS:.0%} rms ({where}; at the 68 % interval, each with the others held; "
                f"all together, as the posterior correlates them, {together[far]:.1%} at {far:.0f} km/h): "
                f"R there may fall by ~0.005 or more. Fix: calibrate on a run at {far:.0f} km/h together with this one, "
                f"e.g. `trackforce calibrate RUN_{self.run_speeds_kmh[0]:.0f} RUN_{far:.0f} --out VEHICLE.toml`."
            )
        rest = [n for n in self.unidentified if n not in matters]
        if rest and not self.transfer:
            out.append(
                f"{', '.join(rest)} not identified by this calibration (the run barely "
                f"narrowed their prior: it decides them, around the model's defaults). They may shape the "
                f"estimate at other speeds: calibrate on runs at two speeds, e.g. "
                f"`trackforce calibrate RUN_160 RUN_100`."
            )
        if self.at_bound:
            out.append(
                f"{', '.join(self.at_bound)} at a physical bound: the model makes up for what it lacks"
            )
        if self.profile_below < -PROFILE_LOWER:
            out.append(
                f"the profile likelihood found parameters {-self.profile_below:.2f} below the fit's cost "
                "(the fit stopped short in a flat valley): the profile intervals are relative to that point"
            )
        for mode in self.modes:
            # the speed away from the run's own where the two estimates part most
            other = [
                kv
                for kv in mode.tells_apart.items()
                if all(abs(kv[0] - v) >= 10.0 for v in self.run_speeds_kmh)
            ]
            fast = max(other, key=lambda kv: kv[1], default=None)
            hint = (
                f" A run at {fast[0]:.0f} km/h would tell them apart (calibrate on it together with this one)."
                if fast is not None and fast[1] > TRANSFER_MATTERS
                else " This run cannot tell them apart; the intervals hold both."
            )
            out.append(mode.describe() + "." + hint)
        return out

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
            "unidentified": self.unidentified,
            "r_holdout": self.r_holdout,
            "fit_band_m": list(self.fit_band_m),
            "bounded": self.bounded,
            "weak_directions": list(self.weak_directions),
            "transfer": [t.to_dict() for t in self.transfer],
            "run_speeds_kmh": list(self.run_speeds_kmh),
            "transfer_kmh": None if self.transfer_kmh is None else list(self.transfer_kmh),
            "weight_kg": None if self.weight_kg is None else list(self.weight_kg),
            "unidentified_matters_at_kmh": self.matters_elsewhere(),
            "identified_matters_at_kmh": self.matters_elsewhere(identified=True),
            "warnings": self.warnings(),
            "equalizer": None if self.equalizer is None else self.equalizer.to_dict(),
            "starts": [x.to_dict() for x in self.starts],
            "modes": [x.to_dict() for x in self.modes],
            "intervals": self.intervals,
            "profile_evaluations": self.profile_evaluations,
            "profile_s": self.profile_s,
            "profile_below": self.profile_below,
        }


def cal_rate_hz(config: EstimateConfig) -> float:
    """The rate the calibration runs the model at: the estimate's (``CAL_RATE_HZ`` when that is the recording's)."""
    return config.model_rate_hz or CAL_RATE_HZ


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
        reference_level_mm: np.ndarray | None = None,
        transfer_kmh: tuple[float, float] | None = TRANSFER_KMH,
        prepared: ModelInputs | None = None,
    ) -> None:
        self.config, self.geometry = config, geometry
        x = (
            prepared
            if prepared is not None
            else prepare_inputs(
                np.asarray(time_ns),
                np.asarray(forces_n, dtype=np.float64),
                np.asarray(distance_m, dtype=np.float64),
                speed_mps,
                start,  # geometry (the bogie spacing) is not fitted
                config,
                model_rate_hz=cal_rate_hz(config),
            )
        )
        self.fs = x.fs_hz
        self.u = x.u
        self.dist = x.distance_m
        spec = config.spec
        # a model that looks back in distance (coach10's rear bogie) gets its inputs
        # re-expanded when the fit moves its geometry (l_b): keep the measured rows
        self._history_m = spec.history_m(start) if spec.uses_history else 0.0
        self._u_measured = x.u[: x.u.shape[0] // 2] if spec.uses_history else None
        self._u_cache: tuple[float, np.ndarray] | None = None
        line_hz = x.line_hz
        # the grid (travel order) and where the comparison counts
        self.d0 = geometry.grid_origin_m(config.step_m)
        self._bins: dict[tuple[float, ...], BinMap] = {}
        sign = geometry.sign
        d_grid = sign * (grid_profile.chainage_m - geometry.start_chainage_m)
        order = np.argsort(d_grid)
        self.d_grid = d_grid[order]
        #: the reference in the configured band (the figures) and in the fit band (the residuals)
        self.ref_band = np.asarray(reference_mm, dtype=np.float64)[order]
        self.ok_band = grid_profile.valid[order] & np.isfinite(self.ref_band)
        if self.ok_band.sum() < 100:
            raise ParameterError(
                f"only {int(self.ok_band.sum())} valid samples with a reference: too few to calibrate"
            )
        self.report_band = bandpass(config.band, config.step_m)
        valid_v = grid_profile.speed_mps[grid_profile.valid]
        self.speed_kmh = float(np.nanmedian(valid_v) * 3.6) if valid_v.size else float("nan")
        edges = config.band.wavelengths_m
        if reference_level_mm is not None and np.isfinite(self.speed_kmh) and OBJECTIVE != "d1":
            edges = fit_band_m(edges, self.speed_kmh, transfer_kmh)
        self.fit_band_m = edges
        #: per target speed: the configured band as that speed sees it, here (OBJECTIVE "speeds")
        self.targets: list[tuple[BandPass, np.ndarray]] = []
        self.target_kmh: tuple[float, ...] = ()
        if edges != config.band.wavelengths_m:
            assert reference_level_mm is not None and transfer_kmh is not None
            self.band = bandpass_edges(*edges, config.step_m)
            level = np.asarray(reference_level_mm, dtype=np.float64)[order]
            have = np.isfinite(level)
            filled, _ = bridge(level, level.size)
            self.ref = np.where(have, self.band.apply(filled, zero_phase=True), np.nan)
            # the wider band's filter edges reach further: mask them as the estimate's are
            edge = int(np.ceil(edges[1] / config.step_m))
            ok = grid_profile.valid[order] & np.isfinite(self.ref)
            ok[:edge] = False
            ok[-edge:] = False
            if OBJECTIVE == "speeds":
                self.target_kmh = target_speeds_kmh(self.speed_kmh, transfer_kmh)
                lo, hi = config.band.wavelengths_m
                for v in self.target_kmh:
                    bp = bandpass_edges(lo * self.speed_kmh / v, hi * self.speed_kmh / v, config.step_m)
                    ref_t = np.where(have, bp.apply(filled, zero_phase=True), np.nan)
                    self.targets.append((bp, ref_t))
                    ok &= np.isfinite(ref_t)
                # each target speed counts alike: its residual relative to its reference's size
                self.target_w = np.array([1.0 / np.std(r[ok]) for _, r in self.targets])
                self.target_w *= float(np.std(self.ref[ok]))
            self.ok = ok
        else:
            self.band = self.report_band
            self.ref, self.ok = self.ref_band, self.ok_band
        self.rev_sos = (
            notch_sos(1.0 / config.wheel_circumference_m, 1.0 / config.step_m, REV_NOTCH_WIDTH)
            if config.use_notches and config.wheel_circumference_m is not None
            else None
        )
        self.line_hz = line_hz
        #: the reference level on the grid before any band-pass (None: not given; the equalizer)
        self.ref_level = None if reference_level_mm is None else np.asarray(reference_level_mm, float)[order]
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

    def inputs(self, params: VehicleParams) -> np.ndarray:
        """The model's inputs for ``params`` (re-expanded if their look-back differs)."""
        if self._u_measured is None:
            return self.u
        back = self.config.spec.history_m(params)
        if abs(back - self._history_m) < 1e-9:
            return self.u
        if self._u_cache is None or self._u_cache[0] != back:
            u = self.config.spec.expand(self._u_measured, self.dist, params)
            self._u_cache = (back, u - start_level(u, self.fs, self.config.highpass_hz))
        return self._u_cache[1]

    def _raw(
        self,
        params: VehicleParams,
        u: np.ndarray,
        dist: np.ndarray,
        d_grid: np.ndarray,
        model=None,
        band=None,
    ) -> np.ndarray:
        return (band or self.band).apply(self._level(params, u, dist, d_grid, model), zero_phase=True)

    def _level(
        self, params: VehicleParams, u: np.ndarray, dist: np.ndarray, d_grid: np.ndarray, model=None
    ) -> np.ndarray:
        """The model's rail level on ``d_grid`` before the band-pass [mm]."""
        return self._grid_level(params, self._outputs(params, u, model), dist, d_grid)

    def _outputs(self, params: VehicleParams, u: np.ndarray, model=None) -> np.ndarray:
        """The model's outputs y (n_out, n) [m] in time, from a steady start."""
        model = model or self.config.spec.design(params, self.fs, self.config.highpass_hz)
        y, _ = model.apply(u - start_level(u, self.fs, self.config.highpass_hz))
        return y

    def _grid_level(
        self, params: VehicleParams, y: np.ndarray, dist: np.ndarray, d_grid: np.ndarray
    ) -> np.ndarray:
        """Outputs y (n_out, n) [m] at the samples' travelled distances ``dist`` as the
        rail level on ``d_grid`` [mm] (binned, averaged over the outputs, rev notch)."""
        spec = self.config.spec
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
        return raw

    def estimate(self, params: VehicleParams, *, full: bool = False, report: bool = False) -> np.ndarray:
        """The band-passed estimate on the grid (the fit band; ``report``: the
        configured band, whole run); NaN outside the fit windows unless ``full``."""
        u = self.inputs(params)
        if report:
            return self._raw(params, u, self.dist, self.d_grid, band=self.report_band)
        if full or not self.windows:
            return self._raw(params, u, self.dist, self.d_grid)
        out = np.full(self.d_grid.size, np.nan)
        model = self.config.spec.design(params, self.fs, self.config.highpass_hz)
        for ws, gs, core in self.windows:
            est = self._raw(params, u[:, ws], self.dist[ws], self.d_grid[gs], model)
            out[gs][core] = est[core]
        return out

    def estimate_targets(self, params: VehicleParams) -> list[np.ndarray]:
        """The estimate in each target speed's band (:attr:`targets`), NaN outside the fit windows."""
        u = self.inputs(params)
        bands = [bp for bp, _ in self.targets]
        if not self.windows:
            level = self._level(params, u, self.dist, self.d_grid)
            return [bp.apply(level, zero_phase=True) for bp in bands]
        out = [np.full(self.d_grid.size, np.nan) for _ in bands]
        model = self.config.spec.design(params, self.fs, self.config.highpass_hz)
        for ws, gs, core in self.windows:
            level = self._level(params, u[:, ws], self.dist[ws], self.d_grid[gs], model)
            for o, bp in zip(out, bands, strict=True):
                o[gs][core] = bp.apply(level, zero_phase=True)[core]
        return out

    @property
    def blocks(self) -> int:
        """How many aligned copies of the grid the residual holds (one per target speed)."""
        return max(len(self.targets), 1)

    def residual(self, params: VehicleParams) -> np.ndarray:
        """Estimate - reference [mm] on the valid grid; with target speeds, one
        block per target (same grid points, aligned), each weighted alike."""
        if self.targets:
            es = [shift(e, self.lag) if self.lag else e for e in self.estimate_targets(params)]
            ok = self.ok & np.all([np.isfinite(e) for e in es], axis=0)
            return np.concatenate(
                [w * (e - r)[ok] for w, e, (_, r) in zip(self.target_w, es, self.targets, strict=True)]
            )
        e = shift(self.estimate(params), self.lag) if self.lag else self.estimate(params)
        ok = self.ok & np.isfinite(e)
        return (e - self.ref)[ok]

    def segments(self, size: int) -> list[tuple[int, int, int]]:
        """(start, length, blocks) of this problem's part of a residual of ``size``."""
        return [(0, size, self.blocks)]

    def fitted_mask(self) -> np.ndarray:
        """True on the grid points the fit windows use (all, without windows)."""
        m = np.zeros(self.d_grid.size, bool)
        if not self.windows:
            m[:] = True
        for _, gs, core in self.windows:
            m[np.arange(gs.start, gs.stop)[core]] = True
        return m

    def equalizer_columns(self, params: VehicleParams, settings: EqualizerSettings) -> _EqColumns:
        """The estimate with ``params`` and its equalizer basis columns
        (:func:`estimator.correction.basis_outputs` on the model's outputs, each gridded
        like the estimate), whole run, in the equalizer's band (``settings``' Hz at
        this run's median speed) and in the configured band, aligned by :attr:`lag`."""
        u = self.inputs(params)
        y = self._outputs(params, u)
        levels = [self._grid_level(params, y, self.dist, self.d_grid)] + [
            self._grid_level(params, b, self.dist, self.d_grid)
            for b in basis_outputs(settings.edges_hz, self.fs, y)
        ]
        v_mps = self.speed_kmh / 3.6
        lo_m, hi_m = v_mps / settings.hi_hz, v_mps / settings.lo_hz
        if self.ref_level is not None and lo_m > 2 * self.config.step_m:
            band = bandpass_edges(lo_m, hi_m, self.config.step_m)
            have = np.isfinite(self.ref_level)
            ref = np.where(have, band.apply(bridge(self.ref_level, self.ref_level.size)[0]), np.nan)
            ok = self.ok_band.copy() & np.isfinite(ref)
            edge = int(np.ceil(hi_m / self.config.step_m))
            ok[:edge] = False
            ok[-edge:] = False
        else:  # no reference level: the calibration's own fit band
            band, ref, ok = self.band, self.ref, self.ok.copy()

        def columns(bp: BandPass) -> np.ndarray:
            out = np.vstack([bp.apply(v, zero_phase=True) for v in levels])
            return np.vstack([shift(r, self.lag) for r in out]) if self.lag else out

        obj, rep = columns(band), columns(self.report_band)
        ok &= np.isfinite(obj).all(axis=0)
        # the configured band as each target speed sees it (OBJECTIVE "speeds"), each weighted
        # as the parametric fit weights it; none without targets
        tgt = (
            np.stack([columns(bp) for bp, _ in self.targets])
            if self.targets and settings.objective == "speeds"
            else np.zeros((0, len(levels), ref.size))
        )
        ref_t = np.stack([r for _, r in self.targets]) if tgt.shape[0] else np.zeros((0, ref.size))
        ok_t = self.ok & np.isfinite(ref_t).all(axis=0) & np.isfinite(tgt).all(axis=(0, 1))
        return _EqColumns(
            ref,
            obj[0],
            obj[1:].T,
            ok,
            self.ref_band,
            rep[0],
            rep[1:].T,
            self.ok_band.copy(),
            self.fitted_mask(),
            int(np.ceil(hi_m / self.config.step_m)),
            ref_t,
            tgt[:, 0],
            np.transpose(tgt[:, 1:], (0, 2, 1)),
            ok_t,
            np.asarray(self.target_w if tgt.shape[0] else np.zeros(0), dtype=np.float64),
        )


class _Joint:
    """Several runs of one vehicle fitted together: residuals side by side, the
    grids concatenated with a NaN gap wider than any lag between runs."""

    GAP = 512  # grid samples (128 m at 0.25 m): more than the +/-10 m lag search

    def __init__(self, probs: list[_Problem]) -> None:
        self.probs = probs
        gap = np.zeros(self.GAP, dtype=bool)
        nan = np.full(self.GAP, np.nan)
        self.ok = np.concatenate([x for p in probs for x in (p.ok, gap)])
        self.ref = np.concatenate([x for p in probs for x in (p.ref, nan)])
        self.ok_band = np.concatenate([x for p in probs for x in (p.ok_band, gap)])
        self.ref_band = np.concatenate([x for p in probs for x in (p.ref_band, nan)])
        self.fit_band_m = (min(p.fit_band_m[0] for p in probs), max(p.fit_band_m[1] for p in probs))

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

    def estimate(self, params: VehicleParams, *, full: bool = False, report: bool = False) -> np.ndarray:
        gap = np.full(self.GAP, np.nan)
        return np.concatenate(
            [x for p in self.probs for x in (p.estimate(params, full=full, report=report), gap)]
        )

    def fitted_mask(self) -> np.ndarray:
        gap = np.zeros(self.GAP, dtype=bool)
        return np.concatenate([x for p in self.probs for x in (p.fitted_mask(), gap)])

    def residual(self, params: VehicleParams) -> np.ndarray:
        parts = [p.residual(params) for p in self.probs]
        self._sizes = [x.size for x in parts]
        return np.concatenate(parts)

    def segments(self, size: int) -> list[tuple[int, int, int]]:
        starts = np.concatenate([[0], np.cumsum(self._sizes)[:-1]])
        return [(int(a), n, p.blocks) for a, n, p in zip(starts, self._sizes, self.probs, strict=True)]


@dataclass(frozen=True)
class CalibrationRun:
    """One run's inputs for :func:`calibrate_runs` (see :func:`calibrate` for the fields)."""

    time_ns: np.ndarray | None  # None (the four arrays) when ``prepared`` is given
    forces_n: np.ndarray | None
    distance_m: np.ndarray | None
    speed_mps: np.ndarray | None
    geometry: Geometry
    config: EstimateConfig
    grid_profile: Profile
    reference_mm: np.ndarray
    #: the reference level on the grid before any band-pass (lets the fit run in a wider band)
    reference_level_mm: np.ndarray | None = None
    #: the run's inputs already prepared at :func:`cal_rate_hz` (memory: a long
    #: recording need not be held through the fit)
    prepared: ModelInputs | None = None
    #: the static weight on the instrumented bogie [N] (:func:`static_load_n` of the raw
    #: forces; None: the masses are fitted without it)
    static_load_n: float | None = None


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
    *,
    bounded: bool = True,
    transfer_kmh: tuple[float, float] | None = TRANSFER_KMH,
    reference_level_mm: np.ndarray | None = None,
    static_load: float | None = None,
    multi_start: bool = True,
    extra_starts: tuple[tuple[str, VehicleParams], ...] = (),
    intervals: IntervalMethod = "factors",
) -> CalibrationResult:
    """Fit ``names`` (default: the model's fitted set) of ``start`` (default:
    the model's defaults) so that the estimate matches ``reference_mm``.

    ``grid_profile`` is an estimate of the same run (any parameters) that
    gives the grid and the valid mask; ``reference_mm`` is the band-passed
    reference on that grid; ``reference_level_mm`` the same before the
    band-pass (without it the fit runs in the configured band); ``static_load`` the static
    weight on the instrumented bogie [N] (:data:`WEIGHT_SD`).  On a run longer than 1.5 ``max_fit_m`` the fit
    uses four evenly spread windows totalling ``max_fit_m`` (None: all; 8 km windows were measured to land in a worse optimum than 12 km);
    the figures before and after are on the whole run.

    Examples
    --------
    See ``trackforce.stages.calibrate.calibrate_run`` for the whole chain from a run folder.
    """
    run = CalibrationRun(
        time_ns,
        forces_n,
        distance_m,
        speed_mps,
        geometry,
        config,
        grid_profile,
        reference_mm,
        reference_level_mm,
        static_load_n=static_load,
    )
    return calibrate_runs(
        [run],
        start,
        names,
        max_evaluations,
        ftol,
        max_fit_m,
        bounded=bounded,
        transfer_kmh=transfer_kmh,
        multi_start=multi_start,
        extra_starts=extra_starts,
        intervals=intervals,
    )


def calibrate_runs(
    runs: list[CalibrationRun],
    start: VehicleParams | None = None,
    names: tuple[str, ...] | None = None,
    max_evaluations: int = 400,
    ftol: float = 1e-5,
    max_fit_m: float | None = 12000.0,
    *,
    bounded: bool = True,
    transfer_kmh: tuple[float, float] | None = TRANSFER_KMH,
    init: VehicleParams | None = None,
    multi_start: bool = True,
    extra_starts: tuple[tuple[str, VehicleParams], ...] = (),
    intervals: IntervalMethod = "factors",
) -> CalibrationResult:
    """Fit one parameter set to several runs of the same vehicle at once (e.g.
    at two speeds, which pins down the low end of the band better than one).

    The runs share the model, the band and the lag; the fit windows
    (``max_fit_m`` in total) are shared out between them; R and RMSE are
    pooled over all runs.  ``bounded``: MAP with the physical prior and box
    (module docstring); False: plain least squares, positive only.
    ``transfer_kmh``: the speeds the result is for (the fit band covers D1 at
    all of them; None: fit in the configured band).  ``multi_start`` (MAP only): also fit
    from the first fit's swapped modes (``SWAPS``) and ``PRIOR_STARTS`` prior draws, keep the
    lowest posterior cost, and report the other optima within ``MODE_LEVELS[95]`` as competing
    modes (``CalibrationResult.modes``; the intervals hold them).  ``extra_starts``: more
    named starts for it (e.g. a simulated vehicle's truth, to measure how often the others miss).
    ``intervals`` (MAP only): "factors" the local sd scaled by the model's measured factors,
    "profile" each parameter's profile likelihood (:func:`_profile_intervals`; the fit itself,
    its parameters and R, are the same either way).
    """
    if not runs:
        raise ParameterError("no run to calibrate on")
    if intervals not in INTERVAL_METHODS:
        raise ParameterError(f"intervals {intervals!r}: one of {list(INTERVAL_METHODS)}")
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
    probs = _problems(runs, start, transfer_kmh)
    prob: _Problem | _Joint = probs[0] if len(probs) == 1 else _Joint(probs)
    p0 = start.to_dict()
    k = len(names)
    # the optimiser's first point (the prior stays centred on ``start``)
    x0 = np.zeros(k) if init is None else np.log([getattr(init, n) / p0[n] for n in names])
    lo = np.log([start.BOUNDS[n][0] for n in names])
    hi = np.log([start.BOUNDS[n][1] for n in names])
    # the prior: log-normal around the default, the physical range (BOUNDS) is +/- 2 sd
    sd_prior = (hi - lo) / PRIOR_SPAN_SD
    centre = np.zeros(k)  # the default itself (BOUNDS need not be symmetric around it)
    if not bounded:
        lo, hi = np.full(k, -np.inf), np.full(k, np.inf)

    def params_of(x: np.ndarray) -> VehicleParams:
        return replace(  # type: ignore[type-var]
            start, **{n: float(p0[n] * np.exp(v)) for n, v in zip(names, x, strict=True)}
        )

    # the static weight: the measured mean force on the instrumented bogie pins its masses' sum
    loads = [r.static_load_n for r in runs if r.static_load_n is not None and r.static_load_n > 0]
    coef = BOGIE_MASS_KG.get(spec.name, {})
    mass_kg = float(np.mean(loads)) / G_MPS2 if bounded and WEIGHT_SD and loads and coef else None

    def weight_rows(x: np.ndarray) -> list[np.ndarray]:
        """The weight's residual, (log model mass - log measured) / WEIGHT_SD (none without it)."""
        model = bogie_mass_kg(spec.name, params_of(x))
        if mass_kg is None or WEIGHT_SD is None or model is None:
            return []
        return [np.array([np.log(model / mass_kg) / WEIGHT_SD])]

    def weight_precision(x: np.ndarray) -> np.ndarray:
        """The weight's information on the log-parameters (k, k), at ``x``."""
        if mass_kg is None or WEIGHT_SD is None:
            return np.zeros((k, k))
        p = params_of(x)
        total = bogie_mass_kg(spec.name, p)
        assert total is not None
        g = np.array([coef.get(n, 0.0) * getattr(p, n) / total for n in names]) / WEIGHT_SD
        return np.outer(g, g)

    n_eval = 0
    whiten = 1.0  # 1 / (residual sd * sqrt(m / n_effective)): the data term in units of its noise

    def fun(x: np.ndarray) -> np.ndarray:
        nonlocal n_eval
        n_eval += 1
        try:
            r = prob.residual(params_of(x))
        except ParameterError:  # an unstable corner: a large, finite penalty
            r = np.full(n_res, 1e3)
        if r.size != n_res:
            # the valid overlap moved with a parameter: the points no longer line
            # up with the Jacobian's rows, so this corner is penalised like an
            # unstable one (was np.resize: silently misaligned residuals)
            r = np.full(n_res, 1e3)
        if not bounded:
            return r
        return np.concatenate([whiten * r, (x - centre) / sd_prior, *weight_rows(x)])

    def figures(p: VehicleParams, mask: np.ndarray | None = None) -> tuple[float, float]:
        ok = prob.ok_band if mask is None else prob.ok_band & mask
        c = compare(
            np.where(ok, prob.ref_band, np.nan), prob.estimate(p, report=True), config.step_m, max_lag_m=10.0
        )
        return c.r, c.rmse_mm

    def set_whiten(x: np.ndarray) -> None:
        nonlocal whiten
        r = prob.residual(params_of(x))
        n_eff = _effective_blocks(r, prob.segments(r.size))
        whiten = 1.0 / max(float(np.sqrt(np.mean(r**2) * r.size / n_eff)), 1e-12)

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
    set_whiten(x0)
    # a first, looser pass (the noise level, hence the prior's weight, is a guess from the start)
    first = opts | dict(ftol=1e-3, xtol=1e-3, gtol=1e-3) if bounded else opts
    w_used = whiten
    res = scipy.optimize.least_squares(fun, x0, **first)
    # re-check the alignment with the fitted model; refit if it moved or the noise level did
    c = compare(
        np.where(prob.ok, prob.ref, np.nan),
        prob.estimate(params_of(res.x), full=True),
        config.step_m,
        max_lag_m=10.0,
    )
    lag = int(round(c.lag_m / config.step_m))
    w_first = whiten
    if bounded:
        prob.lag = lag
        set_whiten(res.x)
    if lag != 0 or (bounded and abs(np.log(whiten / w_first)) > np.log(1.5)):
        # the alignment or the noise level (hence the prior's weight) moved: refit from here
        prob.lag = lag
        n_res = prob.residual(params_of(res.x)).size
        set_whiten(res.x)
        w_used = whiten
        # with the multi-start, loosely too: it is refined with the other ends if it is among the best
        multi = bounded and multi_start
        res = scipy.optimize.least_squares(fun, res.x, **(first if multi else opts))
    max_lag = int(np.ceil(2 * prob.fit_band_m[1] / config.step_m))

    def posterior_cov(r: Any) -> np.ndarray:
        """The local posterior covariance at the fit ``r``, sandwich form: A^-1 (S + P) A^-1,
        A = Jd'Jd + P, S the long-run covariance of the data scores (the residual is correlated
        along the track; S = Jd'Jd when the whitening is exact, and then this is (Jd'Jd + P)^-1)."""
        j, f = np.asarray(r.jac)[:n_res], np.asarray(r.fun)[:n_res]
        prec = np.diag(1.0 / sd_prior**2) + weight_precision(r.x)
        a_inv = np.linalg.pinv(j.T @ j + prec)
        return a_inv @ (_score_covariance(j, f, max_lag, prob.segments(j.shape[0])) + prec) @ a_inv

    found: list[tuple[FitStart, Any, bool]] = []
    if bounded and multi_start:
        # the multi-start, all with this whitening and lag (their costs compare): the swapped
        # modes of the first fit and prior draws, each loosely, then the best few refined
        # (:class:`_Watch`: a start that comes back to an end already found, or is clearly
        # worse than the best, is stopped there)
        w_used = whiten
        sd_first = np.sqrt(np.clip(np.diag(posterior_cov(res)), 0, None))
        res.cost = float(0.5 * np.sum(fun(res.x) ** 2))  # with this whitening (the first pass had its own)
        best = [float(res.cost)]
        ends: list[tuple[str, Any, str]] = [("defaults", res, "")]
        more = [(n, np.log([getattr(q, a) / p0[a] for a in names])) for n, q in extra_starts]
        own = _starts(spec.name, names, res.x, lo, hi, sd_prior, PRIOR_STARTS)
        for name, xs in own + [(n, np.clip(x, lo + 1e-6, hi - 1e-6)) for n, x in more]:
            twin = next((e for e, r, _ in ends if _same_mode(xs, r.x, sd_first)), None)
            if twin is not None and name in dict(own):  # (an extra start is always fitted)
                # the start is (within the first fit's local sd) an end already found: same point
                ends.append((name, _Skipped(xs, float(0.5 * np.sum(fun(xs) ** 2))), f"= {twin}"))
                continue
            n_before = n_eval
            watch = _Watch([(e, r.x) for e, r, why in ends if not why], sd_first, best)
            r = scipy.optimize.least_squares(fun, xs, callback=watch, **first)
            r.nfev_total = n_eval - n_before
            best[0] = min(best[0], float(r.cost))
            ends.append((name, r, watch.stopped))
        costs = [float(r.cost) for _, r, _ in ends]
        best_loose = min(costs)
        # refine the best first: an end that comes back to a refined one stops there (same mode)
        order = sorted(range(len(ends)), key=lambda i: costs[i])
        done: list[tuple[str, np.ndarray, np.ndarray]] = []  # the refined ends: (name, x, local sd)
        for i in order:
            name, r, why = ends[i]
            c0 = costs[i]
            refine = not why and c0 <= best_loose + REFINE_MARGIN
            if refine:
                n_before, loose = n_eval, getattr(r, "nfev_total", 0)
                watch = _Watch([(e, x) for e, x, _ in done], None, None, sds=[sd for _, _, sd in done])
                r = scipy.optimize.least_squares(fun, r.x, callback=watch, **opts)
                c0 = float(r.cost)
                r.nfev_total = loose + n_eval - n_before
                why = watch.stopped
                refine = not why
            if refine:
                done.append((name, np.asarray(r.x), np.sqrt(np.clip(np.diag(posterior_cov(r)), 0, None))))
            fs = FitStart(name, c0, tuple(float(v) for v in r.x), int(getattr(r, "nfev_total", r.nfev)), why)
            found.append((fs, r, refine))
        # the best of the refined ends (an unrefined one came back to an end or is far worse)
        found.sort(key=lambda fr: (not fr[2], fr[0].cost))
        res = found[0][1]
    fitted = params_of(res.x)
    r_fit, rmse_fit = figures(fitted)
    fitted_mask = prob.fitted_mask()
    r_holdout = (
        figures(fitted, ~fitted_mask)[0] if (~fitted_mask & prob.ok_band).sum() > 400 else float("nan")
    )
    data = prob.residual(fitted)
    m = data.size
    segs = prob.segments(m)
    n_eff = _effective_blocks(data, segs)
    jac = np.asarray(res.jac)
    weak: list[str] = []
    jd = jac[:n_res]  # the data rows (whitened when bounded)
    rd = np.asarray(res.fun)[:n_res]

    modes: list[CompetingMode] = []
    mode_sd: list[tuple[np.ndarray, np.ndarray, float]] = []  # (x, local sd of x, delta cost)
    profile_x: np.ndarray | None = None  # (k, 2 levels, 2 ends) log-parameters
    profile_n, profile_s, profile_below = 0, 0.0, 0.0
    if bounded:
        cov = posterior_cov(res)
        sd_x = np.sqrt(np.clip(np.diag(cov), 0, None))
        # the competing modes: other ends of the multi-start within MODE_LEVELS[95] of the best
        best_cost = found[0][0].cost if found else float("nan")
        for fs, r, refined in found[1:]:
            delta = fs.cost - best_cost
            if not refined or delta > MODE_LEVELS[95]:
                break
            x = np.asarray(r.x)
            if any(_same_mode(x, y, sd) for y, sd, _ in [(res.x, sd_x, 0.0), *mode_sd]):
                continue
            sd_m = np.sqrt(np.clip(np.diag(posterior_cov(r)), 0, None))
            mode_sd.append((x, sd_m, delta))
            p_m = params_of(x)
            differs = {
                n: (float(getattr(fitted, n)), float(getattr(p_m, n)))
                for i, n in enumerate(names)
                if abs(x[i] - res.x[i]) > 2.0 * max(sd_x[i], sd_m[i])
            }
            modes.append(
                CompetingMode(fs.name, float(delta), p_m.to_dict(), differs, _estimate_gap(prob, fitted, p_m))
            )
        ratio = sd_x / sd_prior
        jp = jd * sd_prior[None, :]  # data information in prior units
        w, vecs = np.linalg.eigh(jp.T @ jp)
        for j in np.argsort(w)[:3]:
            if w[j] >= 1.0:  # the data know this combination better than the prior
                continue
            comp = ", ".join(
                f"{names[i]} {vecs[i, j]:+.2f}"
                for i in np.argsort(-np.abs(vecs[:, j]))
                if abs(vecs[i, j]) >= 0.3
            )
            weak.append(f"{comp} (data/prior information {w[j]:.2g})")
        # the estimate's spread at the calibrated 68 % level (the local covariance is too narrow)
        transfer = _transfer_checks(prob, jd, segs, cov * interval_factors(spec.name)[68] ** 2, w_used, names)
        if intervals == "profile":
            p_t0, p_n0 = time.perf_counter(), n_eval
            profile_x, profile_below = _profile_intervals(fun, np.asarray(res.x), jac, cov, lo, hi)
            profile_n, profile_s = n_eval - p_n0, time.perf_counter() - p_t0
    else:
        h_inv = np.linalg.pinv(jd.T @ jd)
        cov = h_inv @ _score_covariance(jd, rd, max_lag, segs) @ h_inv
        sd_x = np.sqrt(np.clip(np.diag(cov), 0, None))
        ratio = np.full(k, np.nan)
        transfer = ()
    out = []
    for i, n in enumerate(names):
        v = float(p0[n] * np.exp(res.x[i]))
        at = bool(bounded and min(res.x[i] - lo[i], hi[i] - res.x[i]) < 1e-3)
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
                float(ratio[i]),
                float(sd_x[i]),
                tuple((float(p0[n] * np.exp(x[i])), float(sd[i]), float(d)) for x, sd, d in mode_sd),
                (interval_factors(spec.name)[68], interval_factors(spec.name)[95]),
                None
                if profile_x is None
                else tuple(  # type: ignore[arg-type]
                    (float(p0[n] * np.exp(a)), float(p0[n] * np.exp(b))) for a, b in profile_x[i]
                ),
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
        evaluations=n_eval - profile_n,
        elapsed_s=time.perf_counter() - t0 - profile_s,
        success=bool(res.success),
        message=str(res.message),
        r_holdout=float(r_holdout),
        fit_band_m=tuple(float(x) for x in prob.fit_band_m),  # type: ignore[arg-type]
        bounded=bounded,
        weak_directions=tuple(weak),
        transfer=transfer,
        run_speeds_kmh=tuple(p.speed_kmh for p in (prob.probs if isinstance(prob, _Joint) else [prob])),
        transfer_kmh=transfer_kmh if prob.fit_band_m != config.band.wavelengths_m else None,
        weight_kg=None if mass_kg is None else (mass_kg, float(bogie_mass_kg(spec.name, fitted) or 0.0)),
        starts=tuple(fs for fs, _, _ in found),
        modes=tuple(modes),
        intervals="profile" if profile_x is not None else "factors",
        profile_evaluations=profile_n,
        profile_s=profile_s,
        profile_below=profile_below,
    )


@dataclass(frozen=True)
class _EqColumns:
    """One run's equalizer problem (:meth:`_Problem.equalizer_columns`): reference,
    estimate (m,) and basis columns (m, 2 n) in the equalizer's band and in the
    configured band, where each is valid, the points the parametric fit used,
    the equalizer band's longest wavelength in bins (the guard between folds)."""

    ref: np.ndarray
    est: np.ndarray
    cols: np.ndarray
    ok: np.ndarray
    ref_band: np.ndarray
    est_band: np.ndarray
    cols_band: np.ndarray
    ok_band: np.ndarray
    fitted: np.ndarray
    guard: int
    #: the same in each target speed's band (objective "speeds"; none: 0 rows):
    #: reference and estimate (b, m), columns (b, m, 2 n), where valid (m,), weights (b,)
    ref_t: np.ndarray
    est_t: np.ndarray
    cols_t: np.ndarray
    ok_t: np.ndarray
    w_t: np.ndarray


def fit_equalizer_runs(
    runs: list[CalibrationRun],
    params: VehicleParams,
    lag_m: float = 0.0,
    settings: EqualizerSettings | None = None,
    max_fit_m: float | None = 12000.0,
    transfer_kmh: tuple[float, float] | None = TRANSFER_KMH,
    folds: int = 4,
) -> EqualizerFit:
    """After the parametric fit on ``runs`` (its ``params`` and ``lag_m``; the same
    ``max_fit_m`` and ``transfer_kmh``: the same windows), fit the equalizer
    (:mod:`estimator.correction`) on the points the fit used, by ridge least squares
    in the equalizer's band, and check it in the configured band on held-out points:
    the calibration's held-out windows (``r_holdout``'s), or, where the fit used the
    whole run, ``folds`` contiguous folds along each run, each predicted by a fit on
    the others (less a guard of the band's longest wavelength on both sides)."""
    settings = settings or DEFAULT_SETTINGS
    if not runs:
        raise ParameterError("no run to fit an equalizer on")
    step = runs[0].config.step_m
    probs = _problems(runs, params, transfer_kmh)
    v_mps = float(np.mean([p.speed_kmh for p in probs])) / 3.6
    asked, edges = settings, settings.edges_hz
    if settings.split is not None:  # bands no wider than v / L Hz (the fit's settings: what was asked)
        spec = runs[0].config.spec
        length = (spec.history_m(params) or None) if settings.split == "geometry" else float(settings.split)
        edges = settings.split_edges(v_mps, length)
        settings = replace(settings, n_bands=len(edges) - 1, lo_hz=edges[0], hi_hz=edges[-1], edges=edges)
    parts = []
    for p in probs:
        p.set_windows(None if max_fit_m is None else max_fit_m / len(probs))
        p.lag = int(round(lag_m / step))
        parts.append(p.equalizer_columns(params, settings))
    windows = any(p.windows for p in probs)
    gap = _Joint.GAP

    def cat(name: str, fill: float | bool) -> np.ndarray:
        pieces = []
        for c in parts:
            v = getattr(c, name)
            pad = np.full((gap,) + v.shape[1:], fill, dtype=v.dtype)
            pieces += [v, pad]
        return np.concatenate(pieces)

    ref, est, cols, ok = cat("ref", np.nan), cat("est", np.nan), cat("cols", np.nan), cat("ok", False)
    # the fit's blocks (b, M), (b, M, 2 n), weights (b,): the equalizer's band, or the targets' bands
    speeds = settings.objective == "speeds" and all(c.ref_t.shape[0] for c in parts)
    if speeds:
        if len({c.ref_t.shape[0] for c in parts}) != 1:
            raise ParameterError("equalizer objective 'speeds': the runs have different target speeds")

        def cat_t(name: str) -> np.ndarray:
            pieces = []
            for c in parts:
                v = getattr(c, name)
                pieces += [v, np.full((v.shape[0], gap) + v.shape[2:], np.nan)]
            return np.concatenate(pieces, axis=1)

        blk_ref, blk_est, blk_cols = cat_t("ref_t"), cat_t("est_t"), cat_t("cols_t")
        ok = cat("ok_t", False)
        blk_w = np.mean([c.w_t for c in parts], axis=0)
    else:
        blk_ref, blk_est, blk_cols, blk_w = ref[None], est[None], cols[None], np.ones(1)
    ref_b, est_b, cols_b = cat("ref_band", np.nan), cat("est_band", np.nan), cat("cols_band", np.nan)
    ok_b, fitted = cat("ok_band", False), cat("fitted", False)

    segs, start = [], 0  # each run's points in the concatenation
    for c in parts:
        m = np.zeros(ref.size, bool)
        m[start : start + c.ref.size] = True
        segs.append(m)
        start += c.ref.size + gap

    def solve(train: np.ndarray, smooth: float | None) -> tuple[np.ndarray, np.ndarray, float]:
        """The ridge fit on the ``train`` points (noise per effective sample: each run's own)."""
        r0 = (blk_w[:, None] * (blk_ref[:, train] - blk_est[:, train])).ravel()
        x = (blk_w[:, None, None] * blk_cols[:, train]).reshape(-1, blk_cols.shape[2])
        # the blocks see the same track: as many independent samples as one block's, on average
        n_eff = sum(
            float(
                np.mean(
                    [_effective_samples((r - e)[train & seg]) for r, e in zip(blk_ref, blk_est, strict=True)]
                )
            )
            for seg in segs
            if (train & seg).sum() > 50
        )
        fit = ridge_solve(x, r0, settings.prior_sd, n_eff, smooth, curv)
        return fit.coefficients, fit.sd, fit.n_effective

    def r_of(mask: np.ndarray, e: np.ndarray) -> float:
        return compare(np.where(mask, ref_b, np.nan), e, step, max_lag_m=10.0).r

    def fold_masks(points: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
        """(test, train) masks: ``folds`` contiguous folds of each run's ``points``, the
        training points without the test fold and a guard of the band's longest wavelength."""
        out = []
        for seg, part in zip(segs, parts, strict=True):
            idx = np.flatnonzero(seg & points)
            if idx.size < folds * 100:
                continue
            for chunk in np.array_split(idx, folds):
                a, b = int(chunk[0]), int(chunk[-1]) + 1
                test = np.zeros(ref.size, bool)
                test[a:b] = True
                guard = test.copy()
                guard[max(a - part.guard, 0) : b + part.guard] = True
                out.append((test, ~guard))
        return out

    # the curvature prior in linear Hz, on the scale v / smooth_m at the runs' speed
    curv = (
        None
        if settings.smooth_m is None
        else curvature(settings.edges_hz, v_mps / settings.smooth_m, settings.prior_sd)
    )
    train = ok & fitted
    smooth: float | None = None
    smooth_cv: list[tuple[float, float]] = []
    if len(settings.smooth_sd) == 1:
        smooth = settings.smooth_sd[0]
    elif settings.smooth_sd:  # the candidate whose fits predict held-out folds best (the fit's own band)
        cv_folds = fold_masks(train)
        for cand in settings.smooth_sd:
            err, n = 0.0, 0
            for test, keep in cv_folds:
                c_f, _, _ = solve(train & keep, cand)
                t = test & train
                res = blk_w[:, None] * (blk_ref[:, t] - blk_est[:, t] - blk_cols[:, t] @ c_f)
                err += float(np.sum(res**2))
                n += int(res.size)
            smooth_cv.append((float(cand), float(np.sqrt(err / max(n, 1)))))
        if cv_folds:
            smooth = min(smooth_cv, key=lambda x: x[1])[0]
    smooth = None if smooth is None or not np.isfinite(smooth) else smooth
    coef, sd, n_eff = solve(train, smooth)
    after_b = est_b + cols_b @ coef
    if windows:
        held = ok_b & ~fitted
        r_before, r_after, how, k = r_of(held, est_b), r_of(held, after_b), "windows", 0
    else:
        pred = est_b.copy()
        held = np.zeros(ref.size, bool)
        for test, keep in fold_masks(ok_b):
            c_f, _, _ = solve(ok & keep, smooth)
            pred[test] = est_b[test] + cols_b[test] @ c_f
            held |= test & ok_b
        r_before, r_after, how, k = r_of(held, est_b), r_of(held, pred), "folds", folds
    eq = Equalizer.of(edges, coef)
    return EqualizerFit(
        equalizer=eq,
        settings=asked,
        sd=tuple(float(x) for x in sd),
        r_fit_before=r_of(ok_b & fitted, est_b),
        r_fit_after=r_of(ok_b & fitted, after_b),
        r_holdout_before=float(r_before),
        r_holdout_after=float(r_after),
        holdout=how,
        folds=k,
        n_effective=float(n_eff),
        smooth_sd=smooth,
        smooth_cv=tuple(smooth_cv),
    )


def _problems(
    runs: list[CalibrationRun], start: VehicleParams, transfer_kmh: tuple[float, float] | None
) -> list[_Problem]:
    """The runs' prepared problems (:class:`_Problem`), ``start`` giving what is not fitted."""
    return [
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
            r.reference_level_mm,
            transfer_kmh,
            r.prepared,
        )
        for r in runs
    ]


def prior_draw(rng: np.random.Generator, sd: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Log-parameters from N(0, sd) truncated to [lo, hi] (rejection, per component): the MAP's prior."""
    x = sd * rng.standard_normal(sd.size)
    while np.any(out := (x < lo) | (x > hi)):
        x = np.where(out, sd * rng.standard_normal(sd.size), x)
    return x


def _starts(
    model: str,
    names: tuple[str, ...],
    x_fit: np.ndarray,
    lo: np.ndarray,
    hi: np.ndarray,
    sd_prior: np.ndarray,
    n_draws: int,
) -> list[tuple[str, np.ndarray]]:
    """The multi-start's other starts (log-parameters): ``x_fit`` with all of the model's
    ``SWAPS`` pairs exchanged at once, then the first pair (the stiffnesses) alone, and
    ``n_draws`` draws of the prior (seeded), each inside the box.  (The dampings alone, measured
    on halfcoach3 seeds 0-3 and coach10 1004: never better than these, by more than 0.7 of cost.)

    Examples
    --------
    >>> x = np.array([0.1, -0.2, 0.3, 0.0])
    >>> lo, hi = np.full(4, -2.0), np.full(4, 2.0)
    >>> [n for n, _ in _starts("halfcoach3", ("k1", "c1", "k2", "c2"), x, lo, hi, np.ones(4), 1)]
    ['swap k1-k2, c1-c2', 'swap k1-k2', 'prior draw 1']
    """
    pairs = [(names.index(a), names.index(b)) for a, b in SWAPS.get(model, ()) if a in names and b in names]
    sets = [pairs] + ([pairs[:1]] if len(pairs) > 1 else []) if pairs else []
    eps = 1e-6
    out = []
    for group in sets:
        x = x_fit.copy()
        for i, j in group:
            x[i], x[j] = x_fit[j], x_fit[i]
        label = ", ".join(f"{names[i]}-{names[j]}" for i, j in group)
        out.append((f"swap {label}", np.clip(x, lo + eps, hi - eps)))
    rng = np.random.default_rng(0)
    for d in range(n_draws):
        out.append((f"prior draw {d + 1}", np.clip(prior_draw(rng, sd_prior, lo, hi), lo + eps, hi - eps)))
    return out


def _profile_intervals(
    fun: Any,
    x_hat: np.ndarray,
    jac: np.ndarray,
    cov: np.ndarray,
    lo: np.ndarray,
    hi: np.ndarray,
    c_ref: float | None = None,
) -> tuple[np.ndarray, float]:
    """Each log-parameter's profile-likelihood interval at 68 and 95 %: (k, 2, 2) [level, end],
    and how far below the fit's cost the lowest refit came (<= 0).

    ``fun`` is the fit's residual (whitened data, prior, weight: its half sum of squares is the
    negative log posterior ``C``), ``x_hat`` its optimum, ``jac`` the residual's Jacobian there
    (all rows), ``cov`` the local posterior covariance (sandwich form), ``lo`` / ``hi`` the box.
    The profile of parameter i, P(t) = min C over the others with x_i = t (each point a
    constrained refit from the nearest point found), ends where sqrt(2 (P - C(x_hat))) reaches
    sqrt(2 L lambda_i), L the level's (``MODE_LEVELS``: the likelihood-ratio levels of one
    parameter) and lambda_i = cov_ii / (A^-1)_ii, A = J'J: the data term is a whitened,
    correlated residual, not an exact likelihood, so the ratio's scale is the sandwich's over the
    curvature's (an adjusted profile; where C is quadratic the interval is x_hat_i -/+ 1 | 1.96
    local sd).  What it adds to the local sd: the profile follows curved valleys and skew, per
    vehicle.  The level is found on that signed root, near linear in t (secant, bisection where
    the secant stalls; ``PROFILE_STEPS`` refits at most per level and end, within
    ``PROFILE_TOL``); an end that reaches the box stops there.  Where a refit comes lower
    than the fit's own cost by more than ``PROFILE_LOWER`` (the fit stopped short in a flat
    valley), the profile is searched again from that lowest cost (``c_ref``): the likelihood
    ratio is to the best point known."""
    k = x_hat.size
    c_fit = 0.5 * float(np.sum(np.asarray(fun(x_hat)) ** 2))
    c_hat = c_fit if c_ref is None else c_ref
    low = [c_hat]  # the lowest cost of any refit
    a_inv = np.linalg.pinv(jac.T @ jac)
    out = np.empty((k, 2, 2))
    eps = 1e-6
    for i in range(k):
        others = np.arange(k) != i
        h = float(np.sqrt(max(a_inv[i, i], 1e-30)))
        lam = float(np.clip(cov[i, i] / a_inv[i, i], 1e-6, 1e6)) if a_inv[i, i] > 0 else 1.0
        slope = a_inv[others, i] / max(a_inv[i, i], 1e-30)  # the others' linear response to x_i
        lo_o, hi_o = lo[others] + eps, hi[others] - eps

        for e, sign in enumerate((-1.0, 1.0)):
            room = float(x_hat[i] - lo[i] if sign < 0 else hi[i] - x_hat[i]) - eps
            # the path along this end: distance d from x_hat_i -> (signed root, the others)
            rho0 = float(np.sqrt(2.0 * max(c_fit - c_hat, 0.0)))
            path: list[tuple[float, float, np.ndarray]] = [(0.0, rho0, x_hat[others].copy())]
            j_path = jac[:, others]  # the refits' Jacobian, carried along the path
            for li, level in enumerate((68, 95)):
                if li and out[i, 0, e] == x_hat[i] + sign * room:  # 68 % reached the box: 95 % too
                    out[i, li, e] = out[i, 0, e]
                    continue
                target = float(np.sqrt(2.0 * MODE_LEVELS[level] * lam))
                # the quadratic guess, then secant / bisection on the path's points
                d = target * h if len(path) == 1 else _profile_step(path, target, [])
                sides: list[bool] = []
                end = None
                for _ in range(PROFILE_STEPS):
                    d = float(np.clip(d, 1e-9, room))
                    near = min(path, key=lambda p: abs(p[0] - d))
                    # from the nearest point's others, as they are and moved along the linear response
                    starts = [near[2], near[2] + slope * sign * (d - near[0])]
                    t = x_hat[i] + sign * d
                    c, y, j_path = _profile_point(fun, x_hat, i, t, starts, lo_o, hi_o, j_path)
                    low[0] = min(low[0], c)
                    rho = float(np.sqrt(2.0 * max(c - c_hat, 0.0)))
                    close = abs(rho - target) <= PROFILE_TOL * target + 0.02 or (d >= room and rho < target)
                    if close:  # an end: refitted to first order (a fresh Jacobian), then judged
                        c, y, j_path = _profile_point(fun, x_hat, i, t, [y], lo_o, hi_o, j_path, True)
                        low[0] = min(low[0], c)
                        rho = float(np.sqrt(2.0 * max(c - c_hat, 0.0)))
                    path.append((d, rho, y))
                    path.sort(key=lambda p: p[0])
                    if abs(rho - target) <= PROFILE_TOL * target + 0.02 or (d >= room and rho < target):
                        end = d  # at the level (within the tolerance), or at the box
                        break
                    sides.append(rho > target)
                    d = _profile_step(path, target, sides)
                if end is None:  # out of steps: linear between the points that bracket the level
                    end = min(_profile_step(path, target, [], extrapolate=False), room)
                out[i, li, e] = x_hat[i] + sign * end
        out[i] = np.sort(out[i], axis=1)
    if c_ref is None and low[0] < c_fit - PROFILE_LOWER:  # again, from the lowest cost found
        out, _ = _profile_intervals(fun, x_hat, jac, cov, lo, hi, low[0])
    return out, min(low[0] - c_fit, 0.0)


def _profile_point(
    fun: Any,
    x_hat: np.ndarray,
    i: int,
    t: float,
    starts: list[np.ndarray],
    lo: np.ndarray,
    hi: np.ndarray,
    jac: np.ndarray,
    polish: bool = False,
) -> tuple[float, np.ndarray, np.ndarray]:
    """The profile's cost P(t) at x_i = ``t``: the others (``lo`` /
    ``hi`` their box) refitted from the better of ``starts`` by Gauss-Newton with the
    Jacobian ``jac`` of the others' columns carried along the profile's path (Broyden updates:
    one evaluation per step; the MAP's own at the path's start), a finite-difference Jacobian
    (the fit's step, absolute) where a step fails and, with ``polish``, at the end (a first-order
    check: the refit goes on while it gains more than ``PROFILE_GAIN``).  Returns the cost, the
    others and the Jacobian there."""
    others = np.arange(x_hat.size) != i

    def g(y: np.ndarray) -> np.ndarray:
        x = x_hat.copy()
        x[others], x[i] = y, t
        return np.asarray(fun(x))

    def fd(y: np.ndarray, r0: np.ndarray) -> np.ndarray:
        cols = []
        for j in range(y.size):
            step = 1e-3 * max(1.0, abs(float(y[j])))
            yj = y.copy()
            yj[j] = yj[j] + step if yj[j] + step <= hi[j] else yj[j] - step
            cols.append((g(yj) - r0) / (yj[j] - y[j]))
        return np.column_stack(cols)

    cands = [np.clip(y, lo, hi) for y in starts]
    rs = [g(y) for y in cands]
    best = int(np.argmin([float(r @ r) for r in rs]))
    y0 = cands[best]
    if not polish:  # an intermediate point of the search: Gauss-Newton on the carried Jacobian
        y, r = y0, rs[best]
        c = 0.5 * float(r @ r)
        j_cur = np.array(jac, dtype=float)
        fresh = False
        for _ in range(PROFILE_ITERATIONS):
            grad = j_cur.T @ r
            # an active bound whose gradient pushes out stays where it is
            free = ~(((y <= lo + 1e-9) & (grad > 0)) | ((y >= hi - 1e-9) & (grad < 0)))
            if not free.any():
                break
            jf = j_cur[:, free]
            a = jf.T @ jf
            dy = np.zeros_like(y)
            dy[free] = -np.linalg.solve(a + 1e-9 * np.diag(np.diag(a) + 1e-12), jf.T @ r)
            dy = np.clip(y + dy, lo, hi) - y
            if not np.any(dy) or c - 0.5 * float(np.sum((r + j_cur @ dy) ** 2)) < PROFILE_GAIN:
                break
            r_new = g(y + dy)
            c_new = 0.5 * float(r_new @ r_new)
            if c_new >= c:  # the carried Jacobian misled the step: once a fresh one, else stop
                if fresh:
                    break
                j_cur, fresh = fd(y, r), True
                continue
            j_cur = j_cur + np.outer(r_new - r - j_cur @ dy, dy) / float(dy @ dy)  # Broyden
            y, r, c, fresh = y + dy, r_new, c_new, False
        return c, y, j_cur
    # an end: refitted to convergence (trust region, bounds), forward differences with the fit's
    # step in absolute terms (least_squares' own relative step vanishes at a log-parameter near 0),
    # in z = y - y0 + 1 (its first trust radius and xtol scale with |z|)
    shift = y0 - 1.0
    last: list[tuple[np.ndarray, np.ndarray]] = []

    def gz(z: np.ndarray) -> np.ndarray:
        r = g(z + shift)
        last[:] = [(z.copy(), r)]
        return r

    def jz(z: np.ndarray) -> np.ndarray:
        r0 = last[0][1] if last and np.array_equal(last[0][0], z) else g(z + shift)
        return fd(z + shift, r0)

    res = scipy.optimize.least_squares(
        gz,
        np.ones(y0.size),
        jac=jz,
        bounds=(lo - shift, hi - shift),
        method="trf",
        ftol=1e-8,
        xtol=1e-8,
        gtol=1e-8,
        max_nfev=PROFILE_ITERATIONS,
    )
    y = np.asarray(res.x) + shift
    c = float(res.cost)
    j_cur = np.asarray(res.jac)
    return c, y, j_cur


def _profile_step(
    path: list[tuple[float, float, np.ndarray]], target: float, sides: list[bool], extrapolate: bool = True
) -> float:
    """The next distance at which to evaluate the profile whose signed root should reach
    ``target``, from the ``path``'s points (distance, root, the others; sorted by distance) and
    the ``sides`` of the target the last points fell on: where a bracket exists, the secant
    through its ends, or its middle when the last two points fell on the same side (a secant
    that stalls); without one (``extrapolate``), through the last two points, at most 4 x the
    last distance (twice it where the root did not rise); else the last distance.

    Examples
    --------
    >>> z = np.zeros(1)
    >>> _profile_step([(0.0, 0.0, z), (1.0, 2.0, z)], 1.0, [])
    0.5
    >>> _profile_step([(0.0, 0.0, z), (1.0, 0.5, z)], 1.0, [])
    2.0
    >>> _profile_step([(0.0, 0.0, z), (0.2, 0.1, z), (2.0, 10.0, z)], 1.0, [False, False])
    1.1
    """
    for (d0, r0, _), (d1, r1, _) in zip(path, path[1:], strict=False):
        if r0 <= target <= r1 and r1 > r0:
            if len(sides) >= 2 and sides[-1] == sides[-2]:
                return 0.5 * (d0 + d1)
            return d0 + (target - r0) * (d1 - d0) / (r1 - r0)
    (d0, r0, _), (d1, r1, _) = path[-2], path[-1]
    if not extrapolate or r1 >= target:
        return d1
    if r1 <= r0 + 1e-9:
        return 2.0 * d1
    return min(d1 + (target - r1) * (d1 - d0) / (r1 - r0), 4.0 * d1)


class _Skipped:
    """A start not fitted (it is an end already found): its point and cost, as a fit's result."""

    def __init__(self, x: np.ndarray, cost: float) -> None:
        self.x, self.cost, self.nfev, self.success, self.message = x, cost, 1, True, "skipped"


class _Watch:
    """A ``least_squares`` callback that stops a start early (``StopIteration``; ``stopped`` says
    why): when it comes within ``SAME_MODE_SD`` local sd (``sd``, or ``sds`` per end) of an end
    already found (it would end there: one mode, fitted once), or, given the ``best`` cost so far
    (a one-element list, updated by the caller), when even ``ABANDON_DECREASE`` times its recent
    decrease per iteration (the larger of the last two) would leave it above the best by more
    than ``REFINE_MARGIN`` (it would end unrefined: clearly worse)."""

    def __init__(
        self,
        ends: list[tuple[str, np.ndarray]],
        sd: np.ndarray | None,
        best: list[float] | None,
        sds: list[np.ndarray] | None = None,
    ) -> None:
        self.ends, self.best = ends, best
        self.sds = sds if sds is not None else [sd] * len(ends)
        self.costs: list[float] = []
        self.stopped = ""

    def __call__(self, intermediate_result: Any) -> None:
        x, cost = np.asarray(intermediate_result.x), float(intermediate_result.cost)
        for (name, y), sd in zip(self.ends, self.sds, strict=True):
            if sd is not None and _same_mode(x, y, sd):
                self.stopped = f"back to {name}"
                raise StopIteration
        self.costs.append(cost)
        if self.best is not None and len(self.costs) >= 3:
            c = self.costs
            drop = max(c[-2] - c[-1], c[-3] - c[-2])
            gap = cost - self.best[0]
            if gap > REFINE_MARGIN + ABANDON_DECREASE * max(drop, 0.0):
                self.stopped = f"worse by {gap:.1f}"
                raise StopIteration


def _same_mode(x: np.ndarray, y: np.ndarray, sd: np.ndarray) -> bool:
    """True when the log-parameters ``x`` and ``y`` are one optimum: within ``SAME_MODE_SD``
    local sd (``sd`` of y; at least 2 %) in every component."""
    return bool(np.all(np.abs(x - y) <= SAME_MODE_SD * np.maximum(sd, 0.02)))


def _estimate_gap(prob: _Problem | _Joint, a: VehicleParams, b: VehicleParams) -> dict[float, float]:
    """Per target speed [km/h]: the rms difference of the estimates with ``a`` and ``b`` in the
    configured band as that speed sees it, relative to the reference's rms there, on the fit's
    points (no target speeds: the fit band at the run's own speed)."""
    probs = prob.probs if isinstance(prob, _Joint) else [prob]
    gaps: dict[float, list[float]] = {}
    for p in probs:
        if p.targets:
            pairs = zip(p.estimate_targets(a), p.estimate_targets(b), p.targets, p.target_kmh, strict=True)
            for ea, eb, (_, ref), v in pairs:
                ok = p.ok & np.isfinite(ea) & np.isfinite(eb)
                gaps.setdefault(v, []).append(float(np.std((ea - eb)[ok]) / np.std(ref[p.ok])))
        else:
            ea, eb = p.estimate(a), p.estimate(b)
            ok = p.ok & np.isfinite(ea) & np.isfinite(eb)
            gaps.setdefault(round(p.speed_kmh, 1), []).append(
                float(np.std((ea - eb)[ok]) / np.std(p.ref[p.ok]))
            )
    return {v: float(np.mean(g)) for v, g in gaps.items()}


def _transfer_checks(
    prob: _Problem | _Joint,
    jd: np.ndarray,
    segments: list[tuple[int, int, int]],
    cov: np.ndarray,
    whiten: float,
    names: tuple[str, ...],
) -> tuple[TransferCheck, ...]:
    """The posterior's effect on the estimate at each target speed (the fit's blocks of
    ``jd``, whitened and weighted like the residual): marginal over every parameter, and each
    parameter alone (its sd times its sensitivity), relative to the reference's rms."""
    probs = prob.probs if isinstance(prob, _Joint) else [prob]
    by_speed: dict[float, list[tuple[np.ndarray, np.ndarray]]] = {}
    for p, (a, n, blocks) in zip(probs, segments, strict=True):
        if not p.targets:
            return ()
        m1 = n // blocks
        scale = whiten * float(np.std(p.ref[p.ok]))  # the reference's rms in residual units
        for b, v in enumerate(p.target_kmh):
            jb = jd[a + b * m1 : a + (b + 1) * m1] / scale
            marginal = np.einsum("ij,jk,ik->i", jb, cov, jb)  # var of the estimate per point
            alone = (jb**2).mean(axis=0) * np.diag(cov)
            by_speed.setdefault(v, []).append((np.array([marginal.mean()]), alone))
    out = []
    for v, parts in sorted(by_speed.items()):
        marg = float(np.sqrt(np.mean([m[0] for m, _ in parts])))
        alone = np.sqrt(np.mean([a for _, a in parts], axis=0))
        out.append(TransferCheck(v, marg, {n: round(float(x), 4) for n, x in zip(names, alone, strict=True)}))
    return tuple(out)


def _block_scores(jac: np.ndarray, r: np.ndarray, segments: list[tuple[int, int, int]]) -> list[np.ndarray]:
    """The scores jac_i r_i of each segment, its aligned blocks (the same grid points in
    several bands) summed position by position: their errors are one error, not several."""
    out = []
    for a, n, blocks in segments:
        m1 = n // blocks
        g = jac[a : a + m1] * r[a : a + m1, None]
        for b in range(1, blocks):
            i = a + b * m1
            g = g + jac[i : i + m1] * r[i : i + m1, None]
        out.append(g)
    return out


def _effective_blocks(r: np.ndarray, segments: list[tuple[int, int, int]]) -> float:
    """Independent residuals of a residual made of segments of aligned blocks: each
    segment counts as one of its blocks (the others repeat its error in other bands)."""
    return float(sum(_effective_samples(r[a : a + n // b]) for a, n, b in segments))


def _score_covariance(
    jac: np.ndarray, r: np.ndarray, max_lag: int, segments: list[tuple[int, int, int]] | None = None
) -> np.ndarray:
    """Long-run covariance of the scores g_i = jac_i r_i (Bartlett window up to
    ``max_lag``, Newey-West): what J' Cov(r) J is when r is correlated along the track.
    ``segments`` (start, length, aligned blocks): the scores are summed over a segment's
    blocks first and the segments are independent."""
    if segments is not None:
        return sum(
            (_score_covariance(g, np.ones(g.shape[0]), max_lag) for g in _block_scores(jac, r, segments)),
            np.zeros((jac.shape[1], jac.shape[1])),
        )
    g = jac * r[:, None]  # (m, k)
    m = g.shape[0]
    nfft = 1 << int(np.ceil(np.log2(2 * m)))
    f = np.fft.rfft(g, nfft, axis=0)  # (nfft/2+1, k)
    lags = np.arange(max_lag + 1)
    w = 1.0 - lags / (max_lag + 1.0)
    out = np.zeros((g.shape[1], g.shape[1]))
    for a in range(g.shape[1]):
        xc = np.fft.irfft(f[:, a : a + 1] * np.conj(f), nfft, axis=0)  # (nfft, k): sum_i g_a[i+l] g_b[i]
        pos = xc[: max_lag + 1]  # lag l >= 0
        neg = xc[::-1][:max_lag][:, :]  # lag -1, -2, ...
        out[a] = w[0] * pos[0] + (w[1:, None] * (pos[1:] + neg[:max_lag])).sum(axis=0)
    return 0.5 * (out + out.T)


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
