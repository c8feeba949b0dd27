"""Amplitude spectra of measured and estimated profiles against wavelength
(the paper's Figure 7, in the distance domain).

Both series are taken over the samples where *both* are valid (the others
set to zero), so that the two spectra describe the same stretch of track.

Examples
--------
>>> import numpy as np
>>> x = 0.25 * np.arange(8000)
>>> ref = np.sin(2 * np.pi * x / 10.0)
>>> s = amplitude_spectra(0.25, ref, 0.5 * ref, band_m=(3.0, 25.0))
>>> round(float(s.wavelength_m[np.argmax(s.reference_mm)]), 1), round(float(s.estimate_mm.max() / s.reference_mm.max()), 2)
(10.0, 0.5)
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from schemas.errors import ParameterError

__all__ = ["Spectra", "amplitude_spectra", "log_binned"]


@dataclass(frozen=True)
class Spectra:
    """Single-sided amplitude spectra [mm] against wavelength [m], shape (k,),
    wavelength decreasing (wavenumber increasing), within the plotted range."""

    wavelength_m: np.ndarray
    reference_mm: np.ndarray
    estimate_mm: np.ndarray
    band_m: tuple[float, float]


def amplitude_spectra(
    step_m: float, reference_mm: np.ndarray, estimate_mm: np.ndarray, band_m: tuple[float, float]
) -> Spectra:
    """Spectra of both series on wavelengths from half the band's short end to
    twice its long end (the band and an octave either side)."""
    ref = np.asarray(reference_mm, dtype=np.float64)
    est = np.asarray(estimate_mm, dtype=np.float64)
    if ref.shape != est.shape or ref.ndim != 1:
        raise ParameterError(f"reference {ref.shape} and estimate {est.shape} must be 1-D of equal length")
    if not step_m > 0:
        raise ParameterError(f"step {step_m!r} m must be > 0")
    ok = np.isfinite(ref) & np.isfinite(est)
    n_ok = max(int(ok.sum()), 1)
    k = np.fft.rfftfreq(ref.size, d=step_m)
    sel = (k >= 1 / (band_m[1] * 2)) & (k <= 1 / (band_m[0] / 2))
    amps = [np.abs(np.fft.rfft(np.where(ok, v, 0.0)))[sel] * 2 / n_ok for v in (ref, est)]
    return Spectra(1 / k[sel], amps[0], amps[1], band_m)


def log_binned(s: Spectra, n_bins: int = 60) -> tuple[np.ndarray, np.ndarray, Spectra]:
    """The spectra averaged into ``n_bins`` log-spaced wavelength bins (for a bar
    chart): (bin edges [m] (n_bins+1,) decreasing, bin widths [m] (n_bins,),
    the binned spectra with the geometric bin centres as wavelengths; empty bins dropped)."""
    if n_bins < 1:
        raise ParameterError(f"n_bins {n_bins!r} must be >= 1")
    lo, hi = s.band_m[0] / 2, s.band_m[1] * 2
    edges = np.geomspace(hi, lo, n_bins + 1)
    which = np.searchsorted(-edges, -s.wavelength_m, side="right") - 1
    keep, ref, est = [], [], []
    for b in range(n_bins):
        m = which == b
        if m.any():
            keep.append(b)
            ref.append(float(np.sqrt(np.mean(s.reference_mm[m] ** 2))))
            est.append(float(np.sqrt(np.mean(s.estimate_mm[m] ** 2))))
    kb = np.array(keep, dtype=np.int64)
    centres = np.sqrt(edges[kb] * edges[kb + 1])
    widths = edges[kb] - edges[kb + 1]
    return edges, widths, Spectra(centres, np.array(ref), np.array(est), s.band_m)
