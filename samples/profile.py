"""Track geometry for the reference simulator: random rail profiles drawn from
published irregularity spectra, isolated defects, and a plan layout (curves).

Spectrum convention
-------------------
Every spectrum here is a *one-sided* PSD in angular spatial frequency
Omega [rad/m], in m^2/(rad/m): the variance of the profile is
``integral_0^inf S(Omega) dOmega``.  The vertical spectrum describes the
track's *mean* longitudinal level (the average of the two rails, which is
what a bogie model sees); the cross-level spectrum describes the difference
``z_L - z_R`` between the two rails.  Left and right rails are then
``z_mean +/- c / 2``.

Sources: German high-speed spectra (low / high interference) and the US FRA
track classes 1-6 in the form tabulated by Zhai, *Vehicle-Track Coupled
Dynamics* (Springer 2020, ch. 3) and by Claus & Schiehlen (1998).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.fft

#: One-sided vertical spectra and their cross-level partners.
GERMAN = {
    # name: (Av [m rad], Ac [m rad])
    "german-low": (4.032e-7, 4.032e-7),
    "german-high": (1.080e-6, 1.080e-6),
}
GERMAN_WC = 0.8246  # rad/m
GERMAN_WR = 0.0206  # rad/m
GERMAN_WS = 0.4380  # rad/m

FRA_K = 0.25
FRA_WC = 0.8245  # rad/m
#: FRA class -> (Av [cm^2 rad/m], Ws [rad/m] of the cross-level spectrum)
FRA = {
    "fra1": (1.2107, 0.6046),
    "fra2": (1.0181, 0.9308),
    "fra3": (0.6816, 0.8520),
    "fra4": (0.5376, 1.1312),
    "fra5": (0.2095, 0.8209),
    "fra6": (0.0339, 0.4380),
}
#: Piecewise power laws (world C's own): name -> (S at 10 m [m^2/(rad/m)], the
#: breakpoint wavelengths [m], long to short, and the slopes -n of S ~ Omega^-n
#: in each piece, long to short).  The form of spectra fitted to measured lines
#: (e.g. China's mainline spectra, TB/T 3352); these levels and slopes are ours.
POWER_LAW = {
    "welded-mainline": (5.6e-7, (25.0, 3.0), (2.0, 3.0, 3.5)),
}
#: cross-level partner of a power law: 4 S(Omega) Omega^2 / (Omega^2 + Ws^2) [rad/m]
POWER_LAW_WS = 2 * np.pi / 15.0
SPECTRA: tuple[str, ...] = (*GERMAN, *FRA, *POWER_LAW)

#: Wavelength band that is synthesised [m]; outside it the profile has no power.
WAVELENGTH_MIN_M = 1.0
WAVELENGTH_MAX_M = 200.0


def vertical_psd(spectrum: str, omega: np.ndarray) -> np.ndarray:
    """Target one-sided PSD of the mean vertical profile, m^2/(rad/m).

    Parameters
    ----------
    spectrum : one of :data:`SPECTRA`
    omega : angular spatial frequency [rad/m], shape (n,), > 0

    Examples
    --------
    >>> float(vertical_psd("german-low", np.array([1.0]))[0]) > 0
    True
    """
    w = np.asarray(omega, dtype=float)
    if spectrum in GERMAN:
        av = GERMAN[spectrum][0]
        return av * GERMAN_WC**2 / ((w**2 + GERMAN_WR**2) * (w**2 + GERMAN_WC**2))
    if spectrum in FRA:
        av_cm = FRA[spectrum][0]
        s_cm2 = FRA_K * av_cm * FRA_WC**2 / (w**2 * (w**2 + FRA_WC**2))
        return s_cm2 * 1e-4  # cm^2 -> m^2
    if spectrum in POWER_LAW:
        return _power_law(spectrum, w)
    raise ValueError(f"unknown spectrum {spectrum!r}; expected one of {', '.join(SPECTRA)}")


def _power_law(spectrum: str, w: np.ndarray) -> np.ndarray:
    """A continuous piecewise power law of :data:`POWER_LAW`, m^2/(rad/m):
    log S falls by slope x d(log Omega) within each piece, from S(10 m)."""
    s10, breaks_m, slopes = POWER_LAW[spectrum]
    edges = [-np.inf, *np.log([2 * np.pi / b for b in breaks_m]), np.inf]
    lw, lref = np.log(w), np.log(2 * np.pi / 10.0)
    drop = np.zeros_like(lw)
    for n, lo, hi in zip(slopes, edges[:-1], edges[1:], strict=True):
        drop += n * (np.clip(lw, lo, hi) - np.clip(lref, lo, hi))
    return s10 * np.exp(-drop)


def cross_level_psd(spectrum: str, omega: np.ndarray) -> np.ndarray:
    """Target one-sided PSD of the rail height difference z_L - z_R, m^2/(rad/m).

    German: the published cross-level spectrum is an angle spectrum
    ``Ac / b^2 * Wc^2 W^2 / ((W^2 + Wr^2)(W^2 + Wc^2)(W^2 + Ws^2))`` [rad^2/(rad/m)];
    times (2 b)^2 it is the height-difference spectrum used here.  FRA:
    ``4 k Av Wc^2 / ((W^2 + Wc^2)(W^2 + Ws^2))``.  Both tend to 4x the vertical
    spectrum at short wavelengths (the two rails nearly independent there) and
    vanish at long ones (the rails move together).
    """
    w = np.asarray(omega, dtype=float)
    if spectrum in GERMAN:
        ac = GERMAN[spectrum][1]
        return (
            4.0
            * ac
            * GERMAN_WC**2
            * w**2
            / ((w**2 + GERMAN_WR**2) * (w**2 + GERMAN_WC**2) * (w**2 + GERMAN_WS**2))
        )
    if spectrum in FRA:
        av_cm, ws = FRA[spectrum]
        s_cm2 = 4.0 * FRA_K * av_cm * FRA_WC**2 / ((w**2 + FRA_WC**2) * (w**2 + ws**2))
        return s_cm2 * 1e-4
    if spectrum in POWER_LAW:
        return 4.0 * _power_law(spectrum, w) * w**2 / (w**2 + POWER_LAW_WS**2)
    raise ValueError(f"unknown spectrum {spectrum!r}; expected one of {', '.join(SPECTRA)}")


def synthesise(
    psd_m2_per_radpm,
    n: int,
    dx_m: float,
    rng: np.random.Generator,
    *,
    wavelength_min_m: float = WAVELENGTH_MIN_M,
    wavelength_max_m: float = WAVELENGTH_MAX_M,
) -> np.ndarray:
    """A stationary Gaussian random profile with a given one-sided PSD.

    Spectral synthesis: independent complex Gaussian Fourier coefficients,
    scaled so that the expected periodogram equals the target, restricted to
    wavelengths in [WAVELENGTH_MIN_M, WAVELENGTH_MAX_M].

    Parameters
    ----------
    psd_m2_per_radpm : callable(omega [rad/m]) -> S [m^2/(rad/m)]
    n : number of grid points
    dx_m : grid spacing [m]
    rng : random generator (consumed)

    Returns
    -------
    profile [m], shape (n,)
    """
    nfft = scipy.fft.next_fast_len(n, real=True)
    k = np.arange(nfft // 2 + 1)
    omega = 2.0 * np.pi * k / (nfft * dx_m)
    d_omega = 2.0 * np.pi / (nfft * dx_m)
    band = (omega >= 2 * np.pi / wavelength_max_m) & (omega <= 2 * np.pi / wavelength_min_m)
    s = np.zeros_like(omega)
    s[band] = psd_m2_per_radpm(omega[band])
    # per-bin variance S dOmega carried by a cosine of amplitude sqrt(2 S dOmega);
    # a complex Gaussian coefficient with E|X|^2 = (N a / 2)^2 gives that on average.
    amp = nfft * np.sqrt(2.0 * s * d_omega) / 2.0
    coef = amp * (rng.standard_normal(k.size) + 1j * rng.standard_normal(k.size)) / np.sqrt(2.0)
    z = scipy.fft.irfft(coef, nfft)
    return z[:n]


@dataclass(frozen=True)
class Defect:
    """An isolated dip: a raised-cosine of ``depth_mm`` over ``length_m``,
    starting at track position ``x_start_m`` (metres along the run)."""

    x_start_m: float
    depth_mm: float
    length_m: float
    rail: str  # "left" | "right" | "both"
    kind: str

    @property
    def x_centre_m(self) -> float:
        return self.x_start_m + self.length_m / 2


#: Largest curvature of an isolated dip [1/m]: 3 mm needs >= 2.4 m, 12 mm >= 4.9 m.
DEFECT_MAX_CURVATURE = 0.01

_DEFECT_KINDS = ("dipped weld", "voided sleepers", "wet spot")


def draw_defects(n_defects: int, x_lo_m: float, x_hi_m: float, rng: np.random.Generator) -> list[Defect]:
    """``n_defects`` non-overlapping dips between x_lo_m and x_hi_m, sorted by position."""
    defects: list[Defect] = []
    span = x_hi_m - x_lo_m
    tries = 0
    while len(defects) < n_defects and tries < 1000:
        tries += 1
        # deep dips are long: the dip's curvature 2 pi^2 depth / length^2 stays
        # below DEFECT_MAX_CURVATURE, so a linear contact model stays valid
        length = float(rng.uniform(2.0, 15.0))
        depth_max = min(12.0, 1e3 * DEFECT_MAX_CURVATURE * length**2 / (2 * np.pi**2))
        if depth_max < 3.0:
            length = float(np.sqrt(3e-3 * 2 * np.pi**2 / DEFECT_MAX_CURVATURE))
            depth_max = 3.0
        depth = float(rng.uniform(3.0, depth_max))
        x0 = float(x_lo_m + rng.uniform(0.0, max(span - length, 0.0)))
        if any(x0 < d.x_start_m + d.length_m + 30 and d.x_start_m < x0 + length + 30 for d in defects):
            continue
        kind = _DEFECT_KINDS[int(rng.integers(len(_DEFECT_KINDS)))]
        # a dipped weld is on one rail; voids and wet spots take both
        rail = ("left", "right")[int(rng.integers(2))] if kind == "dipped weld" else "both"
        defects.append(Defect(round(x0, 3), round(depth, 2), round(length, 2), rail, kind))
    return sorted(defects, key=lambda d: d.x_start_m)


def defect_shape(x_m: np.ndarray, d: Defect) -> np.ndarray:
    """Rail height change [m] of one dip on grid x_m (negative: a dip)."""
    u = (x_m - d.x_start_m) / d.length_m
    inside = (u >= 0) & (u <= 1)
    out = np.zeros_like(x_m)
    out[inside] = -d.depth_mm * 1e-3 * 0.5 * (1 - np.cos(2 * np.pi * u[inside]))
    return out


@dataclass(frozen=True)
class Curve:
    """A plan curve: entry transition, full curve, exit transition [m along the run]."""

    x_start_m: float
    transition_m: float
    body_m: float
    radius_m: float  # signed: > 0 curves to the left
    cant_mm: float  # superelevation of the outer rail

    @property
    def x_end_m(self) -> float:
        return self.x_start_m + 2 * self.transition_m + self.body_m


def draw_curves(x_hi_m: float, rng: np.random.Generator) -> list[Curve]:
    """A plausible mixed-line layout: straights 400-1500 m, curves R 5000-12000 m."""
    curves: list[Curve] = []
    x = float(rng.uniform(200.0, 800.0))
    while True:
        trans = float(rng.uniform(120.0, 200.0))
        body = float(rng.uniform(300.0, 1200.0))
        if x + 2 * trans + body > x_hi_m:
            break
        radius = float(rng.uniform(5000.0, 12000.0)) * (1 if rng.random() < 0.5 else -1)
        # cant for equilibrium at 140 km/h, rounded to 5 mm, at most 100 mm
        v_eq = 140 / 3.6
        cant = min(100.0, round(v_eq**2 / abs(radius) * 1500 / 9.81 / 5) * 5)
        curves.append(Curve(round(x, 1), round(trans, 1), round(body, 1), round(radius, 0), cant))
        x = curves[-1].x_end_m + float(rng.uniform(400.0, 1500.0))
    return curves


def curvature_and_cant(x_m: np.ndarray, curves: list[Curve]) -> tuple[np.ndarray, np.ndarray]:
    """Signed curvature [1/m] and cant [m] along x_m (linear ramps in the transitions)."""
    kappa = np.zeros_like(x_m)
    cant = np.zeros_like(x_m)
    for c in curves:
        xp = [c.x_start_m, c.x_start_m + c.transition_m, c.x_end_m - c.transition_m, c.x_end_m]
        ramp = np.interp(x_m, xp, [0.0, 1.0, 1.0, 0.0], left=0.0, right=0.0)
        kappa += ramp / c.radius_m
        cant += ramp * c.cant_mm * 1e-3
    return kappa, cant
