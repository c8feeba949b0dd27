"""EN 13848-1 wavelength bands and their band-pass filters in the distance domain."""

from __future__ import annotations

from dataclasses import dataclass
from enum import StrEnum

import numpy as np
import scipy.signal

from estimator.filter_cache import butter_sos
from schemas.errors import ParameterError


class Band(StrEnum):
    D0 = "D0"
    D1 = "D1"
    D2 = "D2"
    D3 = "D3"

    @property
    def wavelengths_m(self) -> tuple[float, float]:
        """(shortest, longest) wavelength of the band [m]."""
        return _WAVELENGTHS[self]


_WAVELENGTHS = {
    Band.D0: (1.0, 5.0),
    Band.D1: (3.0, 25.0),
    Band.D2: (25.0, 70.0),
    Band.D3: (70.0, 150.0),
}


def parse_band(name: str) -> Band:
    try:
        return Band(name.upper())
    except ValueError:
        raise ParameterError(f"unknown band {name!r} (known: {', '.join(b.value for b in Band)})") from None


@dataclass(frozen=True)
class BandPass:
    """Second-order Butterworth band-pass (scipy order 2 per edge, as MATLAB's
    ``butter(2, ..., 'bandpass')``) in spatial frequency, as sections."""

    band: Band | None
    step_m: float
    sos: np.ndarray
    #: (shortest, longest) wavelength [m] of a band that is not an EN 13848 one (band None)
    edges_m: tuple[float, float] | None = None

    def apply(self, values: np.ndarray, *, zero_phase: bool = True) -> np.ndarray:
        """Filter ``values`` (shape (n,), uniform ``step_m`` grid, no NaN).

        Zero-phase runs forward then backward (no delay, squared magnitude);
        causal runs :attr:`causal_sos` forward only (the same squared
        magnitude, a delay), for streaming use.
        """
        if zero_phase:
            return scipy.signal.sosfiltfilt(
                self.sos, values, padtype="odd", padlen=min(values.size - 1, 3 * self.padlen)
            )
        return scipy.signal.sosfilt(self.causal_sos, values)

    @property
    def causal_sos(self) -> np.ndarray:
        """The causal filter with the zero-phase one's magnitude: these
        sections twice over (|H|^2, as forward-backward; the phase doubled), so
        that a causal (streaming) estimate sees the band a batch one sees.  One
        pass attenuates wavelengths beyond the band at 2nd order only, and the
        model's long-wavelength error at low speed leaked through it (coach10
        calibrated, dev seeds, quick: streaming R on world B's stop run 0.925
        with one pass, 0.969 with two; worst run over both worlds 0.925 ->
        0.963; docs/accuracy-log.md "Streaming")."""
        return np.vstack([self.sos, self.sos])

    @property
    def wavelengths_m(self) -> tuple[float, float]:
        if self.edges_m is not None:
            return self.edges_m
        assert self.band is not None
        return self.band.wavelengths_m

    @property
    def padlen(self) -> int:
        return int(np.ceil(self.wavelengths_m[1] / self.step_m))


def bandpass(band: Band, step_m: float) -> BandPass:
    """Design the band-pass for ``band`` on a grid of ``step_m`` metres.

    Examples
    --------
    >>> bandpass(Band.D1, 0.25).sos.shape
    (2, 6)
    """
    return _design(band.wavelengths_m, step_m, band, band.value)


def bandpass_edges(lo_m: float, hi_m: float, step_m: float) -> BandPass:
    """The same band-pass between any two wavelengths ``lo_m`` < ``hi_m`` [m]
    (e.g. a calibration band wider than D1).

    Examples
    --------
    >>> bandpass_edges(2.4, 40.0, 0.25).wavelengths_m
    (2.4, 40.0)
    """
    if not (np.isfinite(lo_m) and np.isfinite(hi_m) and 0 < lo_m < hi_m):
        raise ParameterError(f"band edges {lo_m!r} m, {hi_m!r} m must be finite with 0 < lo < hi")
    return _design((float(lo_m), float(hi_m)), step_m, None, f"{lo_m:g}-{hi_m:g} m")


def _design(edges: tuple[float, float], step_m: float, band: Band | None, name: str) -> BandPass:
    if not step_m > 0:
        raise ParameterError(f"grid step {step_m!r} m must be > 0")
    lo_m, hi_m = edges
    nyquist_m = 2 * step_m
    if lo_m <= nyquist_m:
        raise ParameterError(f"band {name} needs a grid step < {lo_m / 2} m, got {step_m} m")
    fs = 1.0 / step_m  # samples per metre
    sos = butter_sos(2, (1.0 / hi_m, 1.0 / lo_m), fs, "bandpass")
    return BandPass(band, step_m, sos, None if band is not None else edges)
