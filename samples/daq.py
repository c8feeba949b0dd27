"""What the DAQ adds to the true signals: offsets, gain errors, white noise,
dropouts, a narrow-band line near 8 Hz, a once-per-wheel-revolution line,
speed noise, GNSS noise, optical reference noise.  Every parameter drawn
here is returned so that it can be written to truth.json."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import scipy.signal

FORCE_NOISE_KN = 0.30
FORCE_OFFSET_KN = 1.0  # uniform +/- this
FORCE_GAIN_SD = 0.01
LINE_8HZ_HZ = 8.0
LINE_8HZ_RMS_KN = 0.5
OOR_AMP_KN = (0.2, 0.6)  # uniform range, first harmonic
DROPOUTS_PER_KM = 1.5
DROPOUT_MS = (5.0, 300.0)
SPEED_NOISE_KMH = 0.2
GNSS_NOISE_M = 1.5
GNSS_BIAS_M = 2.0
REFERENCE_NOISE_MM = 0.10  # white, per 0.25 m sample
REFERENCE_ERROR_MM = 0.15  # correlated TG error (its own inertial/optical error)
REFERENCE_ERROR_CORRELATION_M = 2.0
# the IWS reading depends on where across the tread the wheel touches: lateral
# wheelset motion (kinematic, driven by the alignment) modulates each wheel's
# calibration; mirrored wheels, so the first-order parts cancel in L + R
LATERAL_RMS_MM = 2.5
CONICITY = 0.15
# mean, sd of |dQ/Q| per mm; an assumption (no published figure at hand), hence opt-in
POSITION_SENSITIVITY_PER_MM = (0.0015, 0.001)
WHEEL_DIAMETER_ERROR = 0.003


@dataclass
class ForceErrors:
    offset_kn: float
    gain: float
    noise_kn: float
    line_8hz_coupling: float
    oor_amp_kn: float
    oor_phase_rad: float
    position_sensitivity_per_mm: float = 0.0


@dataclass
class SensorErrors:
    enabled: bool
    forces: dict[str, ForceErrors] = field(default_factory=dict)
    line_8hz_hz: float = LINE_8HZ_HZ
    line_8hz_rms_kn: float = 0.0
    dropouts_s: list[tuple[float, float]] = field(default_factory=list)
    speed_noise_kmh: float = 0.0
    gnss_noise_m: float = 0.0
    gnss_bias_m: float = 0.0
    reference_noise_mm: float = 0.0
    reference_error_mm: float = 0.0
    reference_error_correlation_m: float = REFERENCE_ERROR_CORRELATION_M
    lateral_rms_mm: float = 0.0
    lateral_wavelength_m: float = 0.0
    wheel_diameter_error: float = 0.0

    def to_dict(self) -> dict:
        return {
            "enabled": self.enabled,
            "forces": {k: vars(v) for k, v in self.forces.items()},
            "line_8hz": {
                "centre_hz": self.line_8hz_hz,
                "rms_kn": self.line_8hz_rms_kn,
                "shape": (
                    "band-limited noise, 2nd-order Butterworth band-pass +/-0.15 Hz, "
                    "common source, per-channel coupling"
                ),
            },
            "once_per_rev": (
                "amp * (sin(theta + phase) + 0.3 sin(2 theta + 2 phase)), theta = wheel "
                "rotation angle from true distance and true diameter"
            ),
            "dropouts_s": [list(d) for d in self.dropouts_s],
            "dropouts_channels": "all four force channels (telemetry frame loss)",
            "speed_noise_kmh": self.speed_noise_kmh,
            "gnss_noise_m": self.gnss_noise_m,
            "gnss_bias_m": self.gnss_bias_m,
            "reference_noise_mm": self.reference_noise_mm,
            "reference_error": {
                "sd_mm": self.reference_error_mm,
                "correlation_length_m": self.reference_error_correlation_m,
                "shape": "Gaussian, exponential correlation, independent per rail",
            },
            "contact_position": {
                "lateral_rms_mm": self.lateral_rms_mm,
                "kinematic_wavelength_m": self.lateral_wavelength_m,
                "conicity": CONICITY,
                "model": "Q_meas += +/- s * y(x) * Q (+ left, - right), y = lateral wheelset "
                "displacement, narrow-band around the kinematic (Klingel) wavelength",
            },
            "wheel_diameter_error": self.wheel_diameter_error,
        }


def draw_errors(
    enabled: bool,
    duration_s: float,
    length_km: float,
    rng: np.random.Generator,
    channels: tuple[str, ...],
    contact_position: bool = False,
) -> SensorErrors:
    """Draw every DAQ error parameter; all zero when ``enabled`` is False."""
    if not enabled:
        return SensorErrors(False, {c: ForceErrors(0.0, 1.0, 0.0, 0.0, 0.0, 0.0) for c in channels})
    forces = {}
    for c in channels:
        forces[c] = ForceErrors(
            offset_kn=round(float(rng.uniform(-FORCE_OFFSET_KN, FORCE_OFFSET_KN)), 4),
            gain=round(float(1.0 + np.clip(rng.normal(0, FORCE_GAIN_SD), -0.03, 0.03)), 5),
            noise_kn=FORCE_NOISE_KN,
            line_8hz_coupling=round(float(rng.uniform(0.6, 1.4)), 3),
            oor_amp_kn=round(float(rng.uniform(*OOR_AMP_KN)), 3),
            oor_phase_rad=round(float(rng.uniform(0, 2 * np.pi)), 4),
            position_sensitivity_per_mm=round(abs(float(rng.normal(*POSITION_SENSITIVITY_PER_MM))), 5),
        )
    n_drop = int(rng.poisson(DROPOUTS_PER_KM * length_km))
    drops = []
    for _ in range(n_drop):
        t0 = float(rng.uniform(0.02 * duration_s, 0.98 * duration_s))
        dur = float(rng.uniform(*DROPOUT_MS)) / 1000
        drops.append((round(t0, 3), round(t0 + dur, 3)))
    return SensorErrors(
        True,
        forces,
        line_8hz_hz=round(float(LINE_8HZ_HZ + rng.uniform(-0.2, 0.2)), 3),
        line_8hz_rms_kn=LINE_8HZ_RMS_KN,
        dropouts_s=sorted(drops),
        speed_noise_kmh=SPEED_NOISE_KMH,
        gnss_noise_m=GNSS_NOISE_M,
        gnss_bias_m=GNSS_BIAS_M,
        reference_noise_mm=REFERENCE_NOISE_MM,
        reference_error_mm=REFERENCE_ERROR_MM,
        lateral_rms_mm=LATERAL_RMS_MM if contact_position else 0.0,
        lateral_wavelength_m=round(kinematic_wavelength_m(), 3),
        wheel_diameter_error=WHEEL_DIAMETER_ERROR,
    )


def narrow_band(n: int, fs_hz: float, centre_hz: float, rms: float, rng: np.random.Generator) -> np.ndarray:
    """Band-limited noise around centre_hz with a given rms, shape (n,)."""
    if rms == 0.0 or n < 10:
        return np.zeros(n)
    sos = scipy.signal.butter(
        2, [centre_hz - 0.15, centre_hz + 0.15], btype="bandpass", fs=fs_hz, output="sos"
    )
    # run in from a 30 s lead-in so the line is stationary from the first sample
    lead = int(30 * fs_hz)
    x = scipy.signal.sosfilt(sos, rng.standard_normal(n + lead))[lead:]
    return x * (rms / max(np.std(x), 1e-12))


def kinematic_wavelength_m(wheel_radius_m: float = 0.46, b0_m: float = 0.75) -> float:
    """Klingel wavelength of a wheelset, 2 pi sqrt(r0 b0 / conicity) [m]."""
    return float(2 * np.pi * np.sqrt(wheel_radius_m * b0_m / CONICITY))


def lateral_motion(n: int, dx_m: float, rms_mm: float, wavelength_m: float, rng) -> np.ndarray:
    """Lateral wheelset displacement along the track [mm], narrow-band around
    the kinematic wavelength (relative bandwidth ~25 %), shape (n,)."""
    from samples.profile import synthesise

    if rms_mm == 0.0:
        return np.zeros(n)
    w0 = 2 * np.pi / wavelength_m
    y = synthesise(
        lambda w: np.exp(-0.5 * ((w - w0) / (0.25 * w0)) ** 2),
        n,
        dx_m,
        rng,
        wavelength_min_m=wavelength_m / 2,
        wavelength_max_m=wavelength_m * 3,
    )
    return y * (rms_mm / max(float(np.std(y)), 1e-12))


def correlated_error(n: int, dx_m: float, sd: float, correlation_m: float, rng) -> np.ndarray:
    """Gaussian error with exponential correlation and standard deviation sd."""
    from samples.profile import synthesise

    if sd == 0.0 or n < 4:
        return np.zeros(n)
    e = synthesise(
        lambda w: 2 * correlation_m / np.pi / (1 + (w * correlation_m) ** 2),
        n,
        dx_m,
        rng,
        wavelength_min_m=2 * dx_m,
        wavelength_max_m=max(n * dx_m, 4 * dx_m),
    )
    return e * (sd / max(float(np.std(e)), 1e-12))


def apply_force_errors(
    q_kn: np.ndarray,
    e: ForceErrors,
    common_8hz_kn: np.ndarray,
    theta_rad: np.ndarray,
    rng: np.random.Generator,
    lateral_mm: np.ndarray | None = None,
    side: float = 1.0,
) -> np.ndarray:
    """Measured force [kN] from the true force [kN], shape (n,).

    ``lateral_mm``: lateral displacement of this wheel's wheelset [mm];
    ``side``: +1 for a left wheel, -1 for a right one (mirrored bridges).
    """
    if e.gain == 1.0 and e.offset_kn == 0.0 and e.noise_kn == 0.0 and e.oor_amp_kn == 0.0:
        return q_kn.copy()
    ph = theta_rad + e.oor_phase_rad
    oor = e.oor_amp_kn * (np.sin(ph) + 0.3 * np.sin(2 * ph))
    gain: float | np.ndarray = e.gain
    if lateral_mm is not None and e.position_sensitivity_per_mm:
        gain = e.gain * (1.0 + side * e.position_sensitivity_per_mm * lateral_mm)
    return (
        gain * q_kn
        + e.offset_kn
        + e.noise_kn * rng.standard_normal(q_kn.size)
        + e.line_8hz_coupling * common_8hz_kn
        + oor
    )


def dropout_mask(t_s: np.ndarray, drops: list[tuple[float, float]]) -> np.ndarray:
    """True where a sample falls inside a dropout burst, shape like t_s."""
    mask = np.zeros(t_s.size, dtype=bool)
    for t0, t1 in drops:
        i0, i1 = np.searchsorted(t_s, [t0, t1])
        mask[i0:i1] = True
    return mask


def slow_noise(n: int, fs_hz: float, sd: float, corner_hz: float, rng: np.random.Generator) -> np.ndarray:
    """Low-pass Gaussian noise with standard deviation sd, shape (n,)."""
    if sd == 0.0 or n < 10:
        return np.zeros(n)
    sos = scipy.signal.butter(1, corner_hz, fs=fs_hz, output="sos")
    lead = int(5 / corner_hz * fs_hz)
    x = scipy.signal.sosfilt(sos, rng.standard_normal(n + lead))[lead:]
    return x * (sd / max(np.std(x), 1e-12))
