"""From forces in time to a longitudinal-level profile in distance: the settings
(:class:`EstimateConfig`), where the run sits on the line (:class:`Geometry`),
the result (:class:`Profile`) and the filter plan both ways of computing it share.

    forces (4, n) --model inputs (sum, or front/rear sums)--> [narrow lines out, time]
    --model + 0.1 Hz high-pass (time)--> rail level under each output point (t)
    odometry --> travelled distance of each output point --> 0.25 m bins (averaged:
    the anti-alias) --> mean of the outputs --> [once-per-revolution notch, distance]
    --> EN 13848 band-pass in distance --> profile [mm]

The band-pass runs in the distance domain, so it is fixed in wavelength
whatever the speed; the model runs in time, where its dynamics are.

Two ways to run: batch (:func:`estimator.batch.estimate_profile`, zero-phase
filters, no delay) and streaming (:class:`estimator.streaming.StreamingEstimator`,
causal, chunk by chunk with carried filter state; ``estimate_profile(...,
causal=True)`` is the causal computation over the whole record at once,
:func:`estimator.batch.causal_profile`, which the streaming one reproduces).  The input preparation
is :mod:`estimator.inputs`, the distance bins :mod:`estimator.gridding`, the
reference's filter :mod:`estimator.reference`.  Streaming has a delay, reported in
metres and measured (:func:`estimator.causal_band.delay_from_bins_m`); its
band-pass is the batch's magnitude run causally (:attr:`estimator.bands.BandPass.causal_sos`).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Literal

import numpy as np
import scipy.signal

from estimator.bands import Band, bandpass
from estimator.correction import Equalizer
from estimator.filter_cache import model_filter
from estimator.linear import HIGHPASS_HZ
from estimator.lines import CANCEL_WIDTH_HZ, LineHandling, LineMethod, notch_sos
from estimator.models import DEFAULT_MODEL, ModelSpec, TimeFilter, VehicleParams, get_model
from schemas.errors import ParameterError

if TYPE_CHECKING:
    import pyarrow as pa

REV_NOTCH_WIDTH = 0.04  # cycles/m (-3 dB); the line is exactly periodic in odometer metres


@dataclass(frozen=True)
class EstimateConfig:
    """Settings of the processing chain (SI units).

    notches: True / False turns both line removals on / off (``lines``, if
    given, decides the time-domain one alone); None = each by the model's default: the narrow lines in time (~8 Hz) by
    ``ModelSpec.lines_default``, the once-per-revolution line in distance by
    ``ModelSpec.notches_default`` (docs/accuracy-log.md "Lines").  line_hz: the
    time-domain line to take out, "auto" = track them in the forces (up to
    three, all along), a number: that one, None: none; line_method,
    line_width_hz: how (:class:`estimator.lines.LineHandling`);
    wheel_circumference_m: the once-per-revolution line's wavelength in
    odometer metres (None: not notched).
    """

    model: str = DEFAULT_MODEL
    band: Band = Band.D1
    step_m: float = 0.25
    highpass_hz: float = HIGHPASS_HZ
    # below this speed (50 km/h) D1's longest wavelength (25 m) is under 0.56 Hz, below
    # anything the calibration fits (its slowest target speed, TRANSFER_KMH[0] of
    # estimator.calibration: the two are equal, tested): masked, and the filters restart
    # after it.  Was 45 km/h (with the fit from 60): 50 with the fit from 50 raised the worst
    # case over both worlds' dev seed sets 0.9713 -> 0.9736 (world B dev2 stop160 0.9713 ->
    # 0.9740) for 0.8-1.7 points more masked on the stop runs (docs/accuracy-log.md "The worst dev
    # runs"; docs/estimator.md "Stops and low speed")
    min_speed_mps: float = 50.0 / 3.6
    max_gap_s: float = 0.05  # NaN dropouts up to this long are bridged, longer are masked
    # and so is this long after a masked dropout (the model rings from the fill), when
    # ``gap_settle`` is "fixed" and in the causal/streaming path; "model" (batch): the
    # model's own settling time instead, also at the run's start and where its look-back
    # (coach10's rear bogie) meets the dropout (estimator.inputs.model_settle_s)
    gap_settle_s: float = 1.0
    gap_settle: Literal["model", "fixed"] = "model"
    # bridged dropouts are filled by an autoregressive interpolation with this
    # memory [s] (0: a straight line; estimator.gaps.fill_gaps)
    gap_ar_s: float = 0.05
    # batch ("model" settling): the masked settling lasts until the model's slowest
    # mode is down to this share of a wrong start (estimator.inputs.model_settle_s):
    # 0.1 = half the time to 1 %; the bins between the two carry no more error than
    # the rest of the run (dev seeds, both worlds: docs/accuracy-log.md "Restarts")
    settle_share: float = 0.1
    notches: bool | None = None
    lines: bool | None = None
    line_hz: float | Literal["auto"] | None = "auto"
    # how the time-domain lines are taken out (estimator.lines.LineHandling): a notch or
    # a tracked cancellation, this wide, whole or by the line's share (docs/accuracy-log.md "Lines")
    line_method: LineMethod = "cancel"
    line_width_hz: float = CANCEL_WIDTH_HZ
    # batch: the model runs at about this rate (None: the recording's)
    model_rate_hz: float | None = 250.0
    # batch: undo the 0.1 Hz high-pass's phase with a backward pass
    zero_phase_highpass: bool = False
    wheel_circumference_m: float | None = None
    # the calibrated output correction G(f) applied to the model's output in time (batch:
    # zero-phase; causal and streaming: its causal part)
    # (estimator.correction; None: none, the model alone)
    equalizer: Equalizer | None = None

    def __post_init__(self) -> None:
        get_model(self.model)
        if not (np.isfinite(self.step_m) and self.step_m > 0):
            raise ParameterError(f"step_m {self.step_m!r} must be > 0")
        if not self.min_speed_mps >= 0:
            raise ParameterError(f"min_speed_mps {self.min_speed_mps!r} must be >= 0")
        if self.model_rate_hz is not None and not self.model_rate_hz >= 50.0:
            raise ParameterError(f"model_rate_hz {self.model_rate_hz!r} must be >= 50 Hz (or None)")
        if not self.gap_settle_s >= 0:
            raise ParameterError(f"gap_settle_s {self.gap_settle_s!r} must be >= 0")
        if self.gap_settle not in ("model", "fixed"):
            raise ParameterError(f"gap_settle {self.gap_settle!r} must be 'model' or 'fixed'")
        if not self.gap_ar_s >= 0:
            raise ParameterError(f"gap_ar_s {self.gap_ar_s!r} must be >= 0")
        if not 0 < self.settle_share < 1:
            raise ParameterError(f"settle_share {self.settle_share!r} must be in (0, 1)")
        if not self.max_gap_s >= 0:
            raise ParameterError(f"max_gap_s {self.max_gap_s!r} must be >= 0")
        LineHandling(self.line_method, self.line_width_hz)  # checks them
        if self.wheel_circumference_m is not None and not self.wheel_circumference_m > 2 * self.step_m:
            raise ParameterError(
                f"wheel circumference {self.wheel_circumference_m!r} m must be > {2 * self.step_m} m"
            )

    @property
    def spec(self) -> ModelSpec:
        return get_model(self.model)

    @property
    def line_handling(self) -> LineHandling:
        return LineHandling(self.line_method, self.line_width_hz)

    @property
    def use_lines(self) -> bool:
        """Whether the time-domain lines are taken out (``lines``, else ``notches``, else the model's default)."""
        if self.lines is not None:
            return self.lines
        return self.spec.lines_default if self.notches is None else self.notches

    @property
    def use_notches(self) -> bool:
        """Whether the once-per-revolution line is notched (``notches``, else the model's default)."""
        return self.spec.notches_default if self.notches is None else self.notches

    def to_dict(self) -> dict[str, Any]:
        return {
            "model": self.model,
            "band": self.band.value,
            "step_m": self.step_m,
            "highpass_hz": self.highpass_hz,
            "min_speed_mps": self.min_speed_mps,
            "max_gap_s": self.max_gap_s,
            "gap_settle_s": self.gap_settle_s,
            "gap_settle": self.gap_settle,
            "gap_ar_s": self.gap_ar_s,
            "settle_share": self.settle_share,
            "lines": self.use_lines,
            "notches": self.use_notches,
            "line_hz": self.line_hz,
            "line_method": self.line_method,
            "line_width_hz": self.line_width_hz,
            "wheel_circumference_m": self.wheel_circumference_m,
            "model_rate_hz": self.model_rate_hz,
            "equalizer": None if self.equalizer is None else self.equalizer.to_dict(),
        }


def line_settings(lines: bool | None = None, handling: LineHandling | None = None) -> dict[str, Any]:
    """:class:`EstimateConfig` keywords for a choice of line handling: ``lines``
    on / off (None: the default), ``handling`` its method and width (None: the
    defaults)."""
    out: dict[str, Any] = {} if lines is None else {"lines": lines}
    if handling is not None:
        out |= {"line_method": handling.method, "line_width_hz": handling.width_hz}
    return out


@dataclass(frozen=True)
class Geometry:
    """Where the measurement sits on the line."""

    start_chainage_m: float = 0.0
    direction: str = "increasing"
    iws_offset_m: float = 0.0  # bogie centre ahead of the odometry/TG reference point

    def __post_init__(self) -> None:
        if self.direction not in ("increasing", "decreasing"):
            raise ParameterError(f"direction must be 'increasing' or 'decreasing', got {self.direction!r}")

    @property
    def sign(self) -> float:
        return 1.0 if self.direction == "increasing" else -1.0

    def grid_origin_m(self, step_m: float) -> float:
        """Travelled distance d0 such that chainage(d0 + k step) is a multiple of step."""
        return float((-self.sign * self.start_chainage_m) % step_m)

    def chainage(self, distance_m: np.ndarray) -> np.ndarray:
        return self.start_chainage_m + self.sign * distance_m


@dataclass(frozen=True)
class Profile:
    """A profile on a uniform chainage grid (increasing); arrays shape (n,).

    estimate_mm is NaN where ``valid`` is False.  delay_m: the known delay of
    a causal run (0 for zero-phase batch).  masked_estimate_mm: the
    estimator's level where ``valid`` is False (NaN elsewhere; NaN everywhere
    where not kept, as in a causal or streaming run; batch: the model's own
    output band-passed without the masked stretches filled) -- not an
    estimate of the track (the model settling, its response to bridged
    inputs), only where to look for candidate defects that the mask would
    hide (:mod:`estimator.defects`).
    """

    chainage_m: np.ndarray
    time_ns: np.ndarray
    speed_mps: np.ndarray
    valid: np.ndarray
    estimate_mm: np.ndarray
    config: EstimateConfig
    params: dict[str, float]
    notes: list[str] = field(default_factory=list)
    delay_m: float = 0.0
    line_hz: float | None = None
    masked_estimate_mm: np.ndarray | None = None

    @property
    def masked_share(self) -> float:
        return float(1.0 - self.valid.mean()) if self.valid.size else 1.0

    def outside_speeds(self, lo_kmh: float, hi_kmh: float) -> tuple[float, float]:
        """The shares of the assessed (valid) profile run below ``lo_kmh`` and above
        ``hi_kmh``: where a calibration fitted for those speeds is extrapolated
        (``trackforce estimate`` warns; docs/accuracy.md "Speeds and calibration speeds").

        Examples
        --------
        >>> import numpy as np
        >>> p = Profile(np.arange(4.0), np.arange(4), np.array([40.0, 50, 60, 70]) / 3.6,
        ...             np.array([True, True, True, False]), np.zeros(4), EstimateConfig(), {})
        >>> [round(x, 3) for x in p.outside_speeds(45.0, 55.0)]
        [0.333, 0.333]
        """
        if not lo_kmh <= hi_kmh:
            raise ParameterError(f"speed range {lo_kmh!r}-{hi_kmh!r} km/h must have lo <= hi")
        v = self.speed_mps[self.valid] * 3.6
        if not v.size:
            return 0.0, 0.0
        return float(np.mean(v < lo_kmh)), float(np.mean(v > hi_kmh))

    def to_arrow(
        self, reference_mm: np.ndarray | None = None, metadata: dict[bytes, bytes] | None = None
    ) -> pa.Table:
        """The profile table (``schemas.tables.PROFILE_SCHEMA``): the estimate,
        the band-passed reference on the same grid (NaN: none) and the
        residual |reference| - |estimate|; ``metadata``: the schema's."""
        import pyarrow as pa

        from estimator.metrics import residual_mm
        from schemas.tables import PROFILE_SCHEMA

        ref = np.full(self.chainage_m.shape, np.nan) if reference_mm is None else reference_mm
        schema = PROFILE_SCHEMA if metadata is None else PROFILE_SCHEMA.with_metadata(metadata)
        return pa.Table.from_arrays(
            [
                pa.array(self.chainage_m),
                pa.array(self.time_ns),
                pa.array(self.speed_mps),
                pa.array(self.valid),
                pa.array(self.estimate_mm),
                pa.array(ref),
                pa.array(residual_mm(ref, self.estimate_mm)),
                pa.array(
                    np.full(self.chainage_m.shape, np.nan)
                    if self.masked_estimate_mm is None
                    else self.masked_estimate_mm
                ),
            ],
            schema=schema,
        )


@dataclass(frozen=True)
class Plan:
    spec: ModelSpec
    model: TimeFilter
    offsets_m: np.ndarray  # per output, relative to the odometry reference, +forward
    line_sos: np.ndarray | None
    rev_sos: np.ndarray | None
    band_sos: np.ndarray
    edge_bins: int
    d0: float
    notes: tuple[str, ...]


def make_plan(
    params: VehicleParams,
    geometry: Geometry,
    config: EstimateConfig,
    fs: float,
    line_hz: float | None,
) -> Plan:
    spec = config.spec
    model = model_filter(spec, params, fs, config.highpass_hz)
    notes = []
    line_sos = rev_sos = None
    if config.use_lines and line_hz is not None:
        line_sos = notch_sos(line_hz, fs, config.line_width_hz)
        notes.append(f"a {line_hz:.2f} Hz line in the forces taken out ({config.line_handling.summary()})")
    if config.use_notches:
        if config.wheel_circumference_m is not None:
            rev_sos = notch_sos(1.0 / config.wheel_circumference_m, 1.0 / config.step_m, REV_NOTCH_WIDTH)
            notes.append(f"notched the once-per-revolution line at {config.wheel_circumference_m:.3f} m")
        else:
            notes.append("wheel circumference unknown (no tacho): once-per-revolution line not notched")
    band_sos = bandpass(config.band, config.step_m).causal_sos
    edge = int(np.ceil(config.band.wavelengths_m[1] / config.step_m))
    return Plan(
        spec,
        model,
        geometry.iws_offset_m + spec.offsets_m(params),
        line_sos,
        rev_sos,
        band_sos,
        edge,
        geometry.grid_origin_m(config.step_m),
        tuple(notes),
    )


def causal_delay_m(config: EstimateConfig) -> float:
    """Group delay [m] of the causal distance-domain filters at the band's
    centre wavelength (geometric mean of its edges)."""
    lo, hi = config.band.wavelengths_m
    fc = 1.0 / np.sqrt(lo * hi)  # cycles/m
    sos = bandpass(config.band, config.step_m).causal_sos
    w = np.array([2 * np.pi * fc * config.step_m])

    def ph(s):
        return np.unwrap(np.angle(scipy.signal.sosfreqz(s, worN=np.concatenate([w * 0.999, w * 1.001]))[1]))  # noqa: E731

    gd = -(ph(sos)[1] - ph(sos)[0]) / (w[0] * 0.002)
    if config.use_notches and config.wheel_circumference_m is not None:
        rs = notch_sos(1.0 / config.wheel_circumference_m, 1.0 / config.step_m, REV_NOTCH_WIDTH)
        gd += -(ph(rs)[1] - ph(rs)[0]) / (w[0] * 0.002)
    return float(gd * config.step_m)


def check_inputs(
    time_ns: np.ndarray, forces_n: np.ndarray, distance_m: np.ndarray, speed_mps: np.ndarray | None
) -> None:
    n = time_ns.size
    if (
        forces_n.shape != (4, n)
        or distance_m.shape != (n,)
        or (speed_mps is not None and speed_mps.shape != (n,))
    ):
        raise ParameterError(
            f"forces {forces_n.shape} (need (4, n)), distance {distance_m.shape}, "
            f"speed {None if speed_mps is None else speed_mps.shape} and time ({n},) disagree"
        )


def check_length(distance_m: np.ndarray, config: EstimateConfig) -> None:
    hi = config.band.wavelengths_m[1]
    span = float(np.nanmax(distance_m) - np.nanmin(distance_m)) if distance_m.size else 0.0
    if not span >= 4 * hi:
        raise ParameterError(
            f"run covers {span:.1f} m: too short for band {config.band.value} "
            f"(needs >= {4 * hi:.0f} m, four of its longest wavelengths)"
        )


def finish_profile(
    geometry,
    config,
    params,
    d_grid,
    t_rel,
    speed,
    valid,
    est,
    t0_ns,
    notes,
    delay_m,
    line_hz,
    masked_level=None,
) -> Profile:
    chain = geometry.chainage(d_grid)
    order = slice(None) if geometry.sign > 0 else slice(None, None, -1)
    valid = valid & np.isfinite(est)
    if valid.size and valid.mean() < 1.0:
        notes.append(f"{1 - valid.mean():.1%} of the profile masked (standstill/low speed/gaps/ends)")
    time_out = np.where(np.isfinite(t_rel), t_rel, -1).astype(np.int64) + int(t0_ns)
    return Profile(
        chainage_m=chain[order],
        time_ns=time_out[order],
        speed_mps=speed[order],
        valid=valid[order],
        estimate_mm=np.where(valid, est, np.nan)[order],
        # the estimator's level where masked, for candidate defects: only where the caller
        # gives one (batch: the model's unfilled output); None: not kept (NaN)
        masked_estimate_mm=np.where(~valid, np.nan if masked_level is None else masked_level, np.nan)[order],
        config=config,
        params=params.to_dict(),
        notes=notes,
        delay_m=delay_m,
        line_hz=line_hz,
    )
