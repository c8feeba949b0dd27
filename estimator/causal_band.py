"""The causal distance-domain stage over gridded bins (:class:`CausalBand`:
band-pass, restarts after a stop) and the delay it is measured to have
(:func:`delay_from_bins_m`), shared by the stream and the batch causal run."""

from __future__ import annotations

import numpy as np
import scipy.signal

from estimator.bands import bandpass
from estimator.profile import EstimateConfig, Plan


class CausalBand:
    """The causal distance-domain stage (revolution notch, band-pass) over
    gridded bins, chunk by chunk, that restarts after a stop: the first valid
    bin after a masked run holding a slow bin (standstill, crawl) starts the
    filters again from steady state at its own value, and the next
    ``plan.edge_bins`` are masked as at the stream's start (the model's
    output during the stop is not the track, and a causal filter cannot
    bridge it).  Masked bins that are not finite hold the previous bin."""

    def __init__(self, plan: Plan) -> None:
        self.plan = plan
        self.z_band = np.zeros((plan.band_sos.shape[0], 2))
        self.z_rev = np.zeros((1, 2))
        self.last_raw = 0.0
        self.n = 0  # bins seen
        self.last_slow = -1  # last masked slow bin (absolute index)
        self.last_valid = -1  # last valid bin
        self.restart_at = 0  # where the filters last (re)started
        self.restarts = 0

    def run(
        self, raw: np.ndarray, valid: np.ndarray, slow: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """raw (m,) gridded model output (NaN allowed), valid (m,), slow (m,) ->
        (estimate (m,), valid (m,), the held pre-band-pass bins (m,))."""
        m = raw.size
        r0 = self.restart_at
        raw = raw.copy()
        for i in np.flatnonzero(~np.isfinite(raw)):
            raw[i] = raw[i - 1] if i > 0 else self.last_raw
        if m:
            self.last_raw = float(raw[-1])
        idx = self.n + np.arange(m)
        last_slow = np.maximum.accumulate(np.where(~valid & slow, idx, self.last_slow))
        prev_valid = np.concatenate(
            [[self.last_valid], np.maximum.accumulate(np.where(valid, idx, self.last_valid))[:-1]]
        )
        restart = valid & (last_slow > prev_valid) & (last_slow >= 0)
        if m:
            self.last_slow = int(last_slow[-1])
            self.last_valid = int(max(self.last_valid, idx[valid].max() if valid.any() else -1))
        est = np.empty(m)
        held = np.empty(m)
        cuts = [0, *np.flatnonzero(restart).tolist(), m]
        for a, b in zip(cuts[:-1], cuts[1:], strict=True):
            if b <= a:
                continue
            if restart[a]:
                self.restart_at = int(idx[a])
                self.restarts += 1
                if self.plan.rev_sos is not None:
                    self.z_rev = scipy.signal.sosfilt_zi(self.plan.rev_sos) * raw[a]
            x = raw[a:b]
            if self.plan.rev_sos is not None:
                x, self.z_rev = scipy.signal.sosfilt(self.plan.rev_sos, x, zi=self.z_rev)
            if restart[a]:
                self.z_band = scipy.signal.sosfilt_zi(self.plan.band_sos) * x[0]
            held[a:b] = x
            est[a:b], self.z_band = scipy.signal.sosfilt(self.plan.band_sos, x, zi=self.z_band)
        ok = valid & np.isfinite(est)
        # the start-up after the stream's start and after every restart
        ok &= idx >= np.maximum.accumulate(np.where(restart, idx, r0)) + self.plan.edge_bins
        self.n += m
        return est, ok, held


def delay_from_bins_m(
    raw: np.ndarray,
    plan: Plan,
    config: EstimateConfig,
    nominal_m: float,
    max_lag_m: float | None = None,
    valid: np.ndarray | None = None,
) -> float:
    """Shift [m, along the travel direction] that best aligns the causal
    band-pass of the gridded (pre-band-pass) bins ``raw`` (n,) with their
    zero-phase band-pass, on the ``valid`` bins (None: all), within
    ``max_lag_m`` (None: the band's longest wavelength; the two-pass causal
    band-pass lags by ~11 m on D1); ``nominal_m`` until 4 of the band's
    longest wavelengths have passed."""
    step = config.step_m
    if max_lag_m is None:
        max_lag_m = config.band.wavelengths_m[1]
    edge = plan.edge_bins
    ok = np.ones(raw.size, bool) if valid is None else np.asarray(valid, bool)
    if ok.sum() < 4 * edge + 10:
        return nominal_m
    raw, ok = raw[-400_000:], ok[-400_000:]  # the last 100 km at 0.25 m: enough, and bounded
    causal = np.where(ok, scipy.signal.sosfilt(plan.band_sos, raw), np.nan)
    zero = np.where(ok, bandpass(config.band, step).apply(raw, zero_phase=True), np.nan)
    return _best_shift_m(causal[edge:-edge], zero[edge:-edge], step, max_lag_m)


def _best_shift_m(late: np.ndarray, early: np.ndarray, step_m: float, max_lag_m: float) -> float:
    """Shift L [m] maximising sum late[i] early[i - L] (``late`` lags ``early`` by L), sub-bin."""
    n = int(round(max_lag_m / step_m))
    ok = np.isfinite(late) & np.isfinite(early)
    a = np.where(ok, late, 0.0)
    b = np.where(ok, early, 0.0)
    lags = np.arange(-n, n + 1)
    xc = np.array(
        [
            np.dot(a[max(k, 0) : a.size + min(k, 0)], b[max(-k, 0) : b.size - max(k, 0)])
            for k in range(-n, n + 1)
        ]
    )
    i = int(np.argmax(xc))
    d = 0.0
    if 0 < i < lags.size - 1:
        y0, y1, y2 = xc[i - 1 : i + 2]
        den = y0 - 2 * y1 + y2
        d = 0.5 * (y0 - y2) / den if den != 0 else 0.0
    return float((lags[i] + d) * step_m)
