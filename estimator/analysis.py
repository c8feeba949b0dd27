"""Report analyses of an estimated profile against its reference: Welch
spectra (the paper's Figure 7, in distance) and R against speed (Figure 9,
binned by speed within a run).  Pure functions on arrays.

Examples
--------
>>> x = np.arange(8000) * 0.25
>>> ref = np.sin(2 * np.pi * x / 10.0)
>>> s = welch_spectra(ref, 0.9 * ref, 0.25)
>>> float(s.wavelength_m[np.argmax(s.reference_psd)])
10.0
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.signal

from estimator.gaps import nan_runs
from schemas.errors import ParameterError

__all__ = ["SpeedBins", "WelchSpectra", "r_by_speed", "welch_spectra"]


@dataclass(frozen=True)
class WelchSpectra:
    """One-sided Welch PSDs [mm^2/(1/m)] of reference and estimate, shape (k,), by wavelength.

    ``segments``: how many Welch segments were averaged (over every valid stretch).
    """

    wavelength_m: np.ndarray
    reference_psd: np.ndarray
    estimate_psd: np.ndarray
    segment_m: float
    segments: int


def welch_spectra(
    reference_mm: np.ndarray, estimate_mm: np.ndarray, step_m: float, segment_m: float = 200.0
) -> WelchSpectra:
    """Welch-averaged PSDs of both series over the samples where both are finite.

    Each contiguous stretch where both are valid and at least ``segment_m``
    long is cut into Hann-windowed segments of ``segment_m`` (50 % overlap);
    the PSD is the mean over every segment of every stretch (no zero-filled
    gaps, no raw periodogram).  Shapes (n,) in, (k,) out, DC dropped.
    """
    ref = np.asarray(reference_mm, dtype=np.float64)
    est = np.asarray(estimate_mm, dtype=np.float64)
    if ref.shape != est.shape or ref.ndim != 1:
        raise ParameterError(f"reference {ref.shape} and estimate {est.shape} must be 1-D of equal length")
    if not (step_m > 0 and segment_m >= 8 * step_m):
        raise ParameterError(f"segment {segment_m!r} m must be >= 8 grid steps of {step_m!r} m")
    nper = int(round(segment_m / step_m))
    fs = 1.0 / step_m
    acc_r = acc_e = None
    total = 0
    for i0, i1 in nan_runs(np.isfinite(ref) & np.isfinite(est)):
        if i1 - i0 < nper:
            continue
        k = 1 + (i1 - i0 - nper) // (nper - nper // 2)  # segments scipy averages here
        f, pr = scipy.signal.welch(ref[i0:i1], fs=fs, nperseg=nper, noverlap=nper // 2)
        _, pe = scipy.signal.welch(est[i0:i1], fs=fs, nperseg=nper, noverlap=nper // 2)
        acc_r = pr * k if acc_r is None else acc_r + pr * k
        acc_e = pe * k if acc_e is None else acc_e + pe * k
        total += k
    if acc_r is None or acc_e is None:
        raise ParameterError(f"no valid stretch of {segment_m:g} m in common: too short for a spectrum")
    return WelchSpectra(1.0 / f[1:], acc_r[1:] / total, acc_e[1:] / total, nper * step_m, total)


@dataclass(frozen=True)
class SpeedBins:
    """Pearson R of estimate vs reference per speed bin; arrays shape (k,)."""

    speed_kmh: np.ndarray  # bin centre
    r: np.ndarray
    n_samples: np.ndarray
    bin_kmh: float


def r_by_speed(
    reference_mm: np.ndarray,
    estimate_mm: np.ndarray,
    speed_kmh: np.ndarray,
    bin_kmh: float = 5.0,
    min_samples: int = 800,
) -> SpeedBins:
    """R between the two series within each ``bin_kmh`` speed bin (bins on
    multiples of ``bin_kmh``); bins with fewer than ``min_samples`` common
    valid samples (800 = 200 m at 0.25 m) are left out.  Shapes (n,)."""
    ref = np.asarray(reference_mm, dtype=np.float64)
    est = np.asarray(estimate_mm, dtype=np.float64)
    v = np.asarray(speed_kmh, dtype=np.float64)
    if not (ref.shape == est.shape == v.shape) or ref.ndim != 1:
        raise ParameterError(f"reference {ref.shape}, estimate {est.shape}, speed {v.shape} must match, 1-D")
    if not bin_kmh > 0:
        raise ParameterError(f"bin_kmh {bin_kmh!r} must be > 0")
    ok = np.isfinite(ref) & np.isfinite(est) & np.isfinite(v)
    idx = np.floor(v[ok] / bin_kmh).astype(np.int64)
    centres, rs, ns = [], [], []
    for b in np.unique(idx):
        sel = idx == b
        if sel.sum() < min_samples:
            continue
        a, e = ref[ok][sel], est[ok][sel]
        if np.std(a) == 0 or np.std(e) == 0:
            continue
        centres.append((b + 0.5) * bin_kmh)
        rs.append(float(np.corrcoef(a, e)[0, 1]))
        ns.append(int(sel.sum()))
    return SpeedBins(np.array(centres), np.array(rs), np.array(ns, dtype=np.int64), bin_kmh)
