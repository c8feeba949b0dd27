"""The equalizer: a calibrated output correction G(f) in *time* frequency.

What a vehicle model gets wrong linearly and time-invariantly in Hz (a
carbody bending mode it lacks, blow-off dampers seen as a gain, the carbody
bounce region just beyond the fit band) is the same at every speed; a
correction fitted on the one calibration run transfers.  After the
parametric fit (:mod:`estimator.calibration`), the model's time-domain output
y (its rail level, each output row) is corrected by

    G(f) = 1 + sum_k c_k w_k(f),    c_k = g_k exp(i phi_k) - 1   (f >= 0; G(-f) = conj G(f))

before it is gridded to distance: ``n`` log-spaced bands between two edges
(``edges_hz``), each with a gain g_k and a phase phi_k that G takes at the
band's centre, w_k raised-cosine hats in log f between the neighbouring
centres (G is smooth, and exactly 1 below the lowest edge and above the
highest).  Applied zero-phase, by FFT over the whole record, in the batch
(the phases it fits are those of the zero-phase chain); the causal and the
streaming estimate apply the causal part of its impulse response
(:class:`CausalEqualizer`, 5 s, no look-ahead: measured within 0.0006 of R of
the zero-phase G on the dev runs, docs/accuracy-log.md "Equalizer").

G is linear in (Re c_k, Im c_k): the fit is a ridge least squares of the
reference against the estimate's basis columns (each basis gridded and
band-passed like the estimate), the ridge a prior of sd ``prior_sd`` on each
coefficient around 0 (G = 1), scaled by the residual's noise per effective
sample, so that a band where the calibration run's reference has little
content (its column is small against the noise) is shrunk toward G = 1.

The fit on a calibration run (the model's outputs on its grid) is
:func:`estimator.calibration.fit_equalizer_runs`; this module is the
correction, its bases and its solve, and knows no run.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.fft
import scipy.signal

from schemas.errors import ParameterError

#: the file format's version (VEHICLE.toml ``[equalizer] version``)
EQUALIZER_VERSION = 1


@dataclass(frozen=True)
class EqualizerSettings:
    """How the equalizer is fitted: ``n_bands`` log-spaced bands from
    ``lo_hz`` to ``hi_hz`` (time frequency), each a gain and a phase, a prior
    of sd ``prior_sd`` on each coefficient around G = 1 (the ridge)."""

    n_bands: int = 6
    lo_hz: float = 0.7
    hi_hz: float = 20.0
    prior_sd: float = 0.3
    #: explicit band edges [Hz] instead of log-spaced ones (n_bands + 1, from lo_hz to hi_hz)
    edges: tuple[float, ...] | None = None
    #: the roughness prior: the sd of each second difference of the coefficients along the
    #: bands (Re and Im of G - 1; a smooth G in log f).  ``()``: none; one value: that one;
    #: several: the one whose fit predicts held-out folds of the calibration run best
    #: (:func:`estimator.calibration.fit_equalizer_runs`; ``inf``: no roughness prior)
    smooth_sd: tuple[float, ...] = ()
    #: what the fit minimises: "band" the residual in the equalizer's own band (its Hz at the
    #: run's speed); "speeds" the configured band as each of the calibration's target speeds
    #: sees it, each relative to its reference, side by side (the parametric fit's objective,
    #: :data:`estimator.calibration.OBJECTIVE`; "band" where the calibration has no targets)
    objective: str = "band"
    #: the curvature prior in *linear* Hz: G may bend on a scale of ``v / smooth_m`` Hz (v the
    #: calibration run's speed, ``smooth_m`` a length along the track) with an amplitude of
    #: ``prior_sd``; finer structure is shrunk (None: no such prior).  Structure that a
    #: vehicle's geometry makes (two bogies ``L`` apart: a ripple of period v / L in Hz) is fixed
    #: in wavelength and moves with speed; what a mode makes is fixed in Hz and transfers
    smooth_m: float | None = None
    #: split each band into equal parts no wider than ``v / L`` Hz (v the calibration run's
    #: speed): ``L`` a length along the track [m], or "geometry" the model's own longest one
    #: (coach10: its bogie spacing, 2 l_b; a model without one: no split), None no split.
    #: v / L is the period in Hz of the ripple two bogies L apart put on a profile at v: a
    #: band no wider than it can follow an error that is fixed in Hz (a mode the model lacks)
    #: at that resolution; the log bands' coarse low end stays as it is
    split: float | str | None = None

    def __post_init__(self) -> None:
        if self.edges is not None:
            e = np.asarray(self.edges, dtype=np.float64)
            if not (
                e.size == self.n_bands + 1
                and np.all(np.diff(e) > 0)
                and e[0] == self.lo_hz
                and e[-1] == self.hi_hz
            ):
                raise ParameterError(
                    f"equalizer edges {list(self.edges)} must be {self.n_bands + 1} increasing values "
                    f"from lo_hz {self.lo_hz} to hi_hz {self.hi_hz}"
                )
        if not (isinstance(self.n_bands, int) and 1 <= self.n_bands <= 40):
            raise ParameterError(f"equalizer n_bands {self.n_bands!r} must be an integer in 1..40")
        if not (0 < self.lo_hz < self.hi_hz and np.isfinite(self.hi_hz)):
            raise ParameterError(f"equalizer band {self.lo_hz!r}-{self.hi_hz!r} Hz must be 0 < lo < hi")
        if not (np.isfinite(self.prior_sd) and self.prior_sd > 0):
            raise ParameterError(f"equalizer prior_sd {self.prior_sd!r} must be > 0")
        if self.smooth_m is not None and not (np.isfinite(self.smooth_m) and self.smooth_m > 0):
            raise ParameterError(f"equalizer smooth_m {self.smooth_m!r} must be > 0 (None: none)")
        if self.split is not None and self.split != "geometry":
            if not (isinstance(self.split, float | int) and np.isfinite(self.split) and self.split > 0):
                raise ParameterError(f"equalizer split {self.split!r} must be > 0 [m], 'geometry' or None")
        if self.objective not in ("band", "speeds"):
            raise ParameterError(f"equalizer objective {self.objective!r} must be 'band' or 'speeds'")
        sm = np.asarray(self.smooth_sd, dtype=np.float64)
        if not (isinstance(self.smooth_sd, tuple) and np.all(sm > 0) and not np.any(np.isnan(sm))):
            raise ParameterError(
                f"equalizer smooth_sd {self.smooth_sd!r} must be a tuple of values > 0 (inf: none)"
            )

    @property
    def edges_hz(self) -> tuple[float, ...]:
        """The bands' edges (n_bands + 1): ``edges``, or log-spaced from lo_hz to hi_hz."""
        if self.edges is not None:
            return tuple(float(x) for x in self.edges)
        return tuple(float(x) for x in np.geomspace(self.lo_hz, self.hi_hz, self.n_bands + 1))

    def split_edges(self, speed_mps: float, length_m: float | None) -> tuple[float, ...]:
        """:attr:`edges_hz` with each band split into equal parts no wider than
        ``speed_mps / length_m`` Hz (None: as they are).

        Examples
        --------
        >>> st = EqualizerSettings(2, 1.0, 9.0, 1.0, (1.0, 3.0, 9.0))
        >>> st.split_edges(20.0, 10.0)  # bands at most 2 Hz wide: 3-9 Hz in three
        (1.0, 3.0, 5.0, 7.0, 9.0)
        """
        e = self.edges_hz
        if length_m is None:
            return e
        width = speed_mps / length_m
        out = [e[0]]
        for a, b in zip(e[:-1], e[1:], strict=True):
            k = max(int(np.ceil((b - a) / width - 1e-9)), 1)
            out += [float(x) for x in np.linspace(a, b, k + 1)[1:]]
        out[-1] = e[-1]
        return tuple(out)

    @classmethod
    def of_edges(
        cls,
        edges: tuple[float, ...],
        prior_sd: float,
        smooth_sd: tuple[float, ...] = (),
        objective: str = "band",
        smooth_m: float | None = None,
        split: float | str | None = None,
    ) -> EqualizerSettings:
        return cls(
            len(edges) - 1,
            float(edges[0]),
            float(edges[-1]),
            prior_sd,
            tuple(float(x) for x in edges),
            tuple(float(x) for x in smooth_sd),
            objective,
            smooth_m,
            split,
        )

    def label(self) -> str:
        sm = f"/sm{'|'.join(f'{x:g}' for x in self.smooth_sd)}" if self.smooth_sd else ""
        sm += "/speeds" if self.objective == "speeds" else ""
        sm += f"/curv{self.smooth_m:g}m" if self.smooth_m is not None else ""
        if self.split is not None:
            sm += "/split-geometry" if self.split == "geometry" else f"/split{self.split:g}m"
        if self.edges is not None:
            return f"edges {','.join(f'{x:g}' for x in self.edges)}Hz/sd{self.prior_sd:g}{sm}"
        return f"{self.n_bands}x{self.lo_hz:g}-{self.hi_hz:g}Hz/sd{self.prior_sd:g}{sm}"

    def to_dict(self) -> dict[str, Any]:
        return {
            "n_bands": self.n_bands,
            "lo_hz": self.lo_hz,
            "hi_hz": self.hi_hz,
            "prior_sd": self.prior_sd,
            "edges": None if self.edges is None else list(self.edges),
            "smooth_sd": list(self.smooth_sd),
            "objective": self.objective,
            "smooth_m": self.smooth_m,
            "split": self.split,
        }


#: what calibrate fits unless told otherwise: 6 log-spaced bands, 0.5-25 Hz (a factor ~1.9 each),
#: prior sd 1 (the worst case over worlds A and B, both dev seed sets and every run: 0.9660
#: against 0.9644 without, docs/accuracy-log.md "Equalizer"), each band split into equal parts no
#: wider than v / (the model's bogie spacing) Hz at the calibration run's speed (2.47 Hz for
#: coach10 at 160 km/h: 13 bands, the five below 3.5 Hz as they were), fitted on the target
#: speeds' bands: the worst case 0.9736 -> 0.9737, world B's 200 km/h 0.9751 / 0.9782 -> 0.9768 /
#: 0.9809 (dev / dev2), no run down more than 0.0002; finer log bands (12-24) with a roughness or
#: a curvature prior cost world A's 100 km/h up to 0.009 (docs/accuracy-log.md "Reading a narrow
#: error in Hz").  The 8-band layout 0.5/0.95/1.8/3.5/6.5/9/12.5/17/25 Hz of branch
#: `equalizer` was not taken: a band centred on world B's own carbody bending (10.6 Hz)
DEFAULT_SETTINGS = EqualizerSettings(6, 0.5, 25.0, 1.0, objective="speeds", split="geometry")
#: the models ``trackforce calibrate`` fits (and writes) an equalizer for by default: the default
#: model, where it raised the worst case and no run lost more than 0.0001 of R (docs/accuracy-log.md
#: "Equalizer"); not the paper's halfcoach3, calibrated as the paper did (nor halfcoach5, not
#: measured with it); ``calibrate --equalizer`` fits one for any model
EQUALIZE_MODELS: tuple[str, ...] = ("coach10",)


def equalize_default(model: str) -> bool:
    """Whether ``calibrate`` fits an equalizer for ``model`` unless told otherwise.

    Examples
    --------
    >>> equalize_default("coach10"), equalize_default("halfcoach3")
    (True, False)
    """
    return model in EQUALIZE_MODELS


@dataclass(frozen=True)
class Equalizer:
    """A correction G(f) (module docstring): band edges [Hz] (n + 1,
    increasing), G's gain and phase [deg] at each band's centre (n,).

    Examples
    --------
    >>> eq = Equalizer((1.0, 2.0, 4.0), (1.5, 1.0), (0.0, 30.0))
    >>> g = eq.response(np.array([np.sqrt(2.0), np.sqrt(8.0), 0.5, 5.0]))
    >>> [round(float(abs(x)), 3) for x in g]
    [1.5, 1.0, 1.0, 1.0]
    >>> round(float(np.degrees(np.angle(g[1]))), 1)
    30.0
    """

    edges_hz: tuple[float, ...]
    gain: tuple[float, ...]
    phase_deg: tuple[float, ...]

    def __post_init__(self) -> None:
        e = np.asarray(self.edges_hz, dtype=np.float64)
        n = e.size - 1
        if n < 1 or not (np.all(np.isfinite(e)) and e[0] > 0 and np.all(np.diff(e) > 0)):
            raise ParameterError(
                f"equalizer edges_hz {list(self.edges_hz)} must be >= 2 increasing values > 0"
            )
        if len(self.gain) != n or len(self.phase_deg) != n:
            raise ParameterError(
                f"equalizer has {n} band(s) (edges_hz) but {len(self.gain)} gain and "
                f"{len(self.phase_deg)} phase_deg values"
            )
        g, p = np.asarray(self.gain, dtype=np.float64), np.asarray(self.phase_deg, dtype=np.float64)
        if not (np.all(np.isfinite(g)) and np.all(g >= 0) and np.all(np.isfinite(p))):
            raise ParameterError(
                f"equalizer gain {list(self.gain)} must be finite and >= 0, phase_deg finite"
            )

    @property
    def n_bands(self) -> int:
        return len(self.gain)

    @property
    def centres_hz(self) -> np.ndarray:
        e = np.asarray(self.edges_hz)
        return np.sqrt(e[:-1] * e[1:])

    @property
    def coefficients(self) -> np.ndarray:
        """(2 n,): Re c_0, Im c_0, Re c_1, ... (the order of :func:`basis_outputs`)."""
        c = np.asarray(self.gain) * np.exp(1j * np.radians(self.phase_deg)) - 1.0
        return np.ravel(np.column_stack([c.real, c.imag]))

    @classmethod
    def of(cls, edges_hz: tuple[float, ...], coefficients: np.ndarray) -> Equalizer:
        """From the basis coefficients (:attr:`coefficients`' order)."""
        c = np.asarray(coefficients, dtype=np.float64).reshape(-1, 2)
        g = 1.0 + c[:, 0] + 1j * c[:, 1]
        return cls(
            tuple(float(x) for x in edges_hz),
            tuple(float(x) for x in np.abs(g)),
            tuple(float(x) for x in np.degrees(np.angle(g))),
        )

    def response(self, f_hz: np.ndarray) -> np.ndarray:
        """G at ``f_hz`` (>= 0), complex."""
        c = self.coefficients.reshape(-1, 2)
        return 1.0 + (c[:, 0] + 1j * c[:, 1]) @ windows(self.edges_hz, np.asarray(f_hz, dtype=np.float64))

    def apply(self, y: np.ndarray, fs_hz: float) -> np.ndarray:
        """The corrected outputs y (n_out, n) or (n,), sampled at ``fs_hz``, zero-phase (whole record)."""
        y = np.asarray(y, dtype=np.float64)
        rows = np.atleast_2d(y)
        if rows.shape[1] < 2:
            return y.copy()
        spec, f, n, ramp = _spectrum(rows, fs_hz, self.edges_hz[0])
        out = np.fft.irfft(spec * self.response(f)[None, :], axis=1)[:, :n] + ramp
        return out.reshape(y.shape)

    def causal_kernel(self, fs_hz: float) -> np.ndarray:
        """The causal part (t >= 0, ``CAUSAL_KERNEL_S`` long) of G's impulse response
        at ``fs_hz``: what a causal (streaming) run applies (docs/accuracy-log.md
        "Equalizer": R within 0.0006 of the zero-phase G on the dev runs)."""
        return _causal_kernel(self, float(fs_hz))

    def to_dict(self) -> dict[str, Any]:
        return {
            "version": EQUALIZER_VERSION,
            "edges_hz": list(self.edges_hz),
            "gain": list(self.gain),
            "phase_deg": list(self.phase_deg),
        }


#: the causal kernel's length [s]: G - 1's impulse response has no energy left beyond it
#: (below 1e-4 of it beyond 2 s on the dev fits)
CAUSAL_KERNEL_S = 5.0


@functools.lru_cache(maxsize=8)
def _causal_kernel(eq: Equalizer, fs_hz: float) -> np.ndarray:
    n = int(round(CAUSAL_KERNEL_S * fs_hz))
    x = np.zeros(2 * n + 1)
    x[n] = 1.0
    h = eq.apply(x, fs_hz)[n:].copy()  # the zero-phase impulse response, t >= 0
    h.setflags(write=False)
    return h


class CausalEqualizer:
    """The equalizer on a stream: outputs y (n_rows, m) chunk by chunk through
    :meth:`Equalizer.causal_kernel` (an FIR, from rest, its input history carried),
    so that any chunking gives the same result as one call on the whole record."""

    def __init__(self, eq: Equalizer, fs_hz: float, n_rows: int) -> None:
        self.kernel = eq.causal_kernel(fs_hz)
        self._hist = np.zeros((n_rows, self.kernel.size - 1))

    def push(self, y: np.ndarray) -> np.ndarray:
        """The corrected chunk (n_rows, m)."""
        y = np.asarray(y, dtype=np.float64)
        if y.shape[1] == 0:
            return y.copy()
        k = self._hist.shape[1]
        x = np.hstack([self._hist, y])
        out = scipy.signal.oaconvolve(x, self.kernel[None, :], axes=1)[:, k : k + y.shape[1]]
        self._hist = x[:, x.shape[1] - k :]
        return out


def windows(edges_hz: tuple[float, ...], f_hz: np.ndarray) -> np.ndarray:
    """The bands' windows w_k(f) (n, m) at ``f_hz`` (m,): raised-cosine hats in
    log f, each 1 at its band's centre and 0 at its neighbours' centres (a
    partition of unity between the first and the last centre), the first
    rising from 0 at the lowest edge, the last falling to 0 at the highest."""
    e = np.log(np.asarray(edges_hz, dtype=np.float64))
    c = 0.5 * (e[:-1] + e[1:])
    nodes = np.concatenate([[e[0]], c, [e[-1]]])
    with np.errstate(divide="ignore"):
        x = np.log(np.asarray(f_hz, dtype=np.float64))
    out = np.zeros((c.size, x.size))
    for k in range(c.size):
        lo, mid, hi = nodes[k], nodes[k + 1], nodes[k + 2]
        rise = (x > lo) & (x <= mid)
        fall = (x > mid) & (x < hi)
        out[k, rise] = np.sin(0.5 * np.pi * (x[rise] - lo) / (mid - lo)) ** 2
        out[k, fall] = np.cos(0.5 * np.pi * (x[fall] - mid) / (hi - mid)) ** 2
    return out


def _spectrum(y: np.ndarray, fs_hz: float, lo_hz: float) -> tuple[np.ndarray, np.ndarray, int, np.ndarray]:
    """(rfft of y (k, n) without its end-to-end ramp, zero-padded to an even length
    (``irfft``'s default); frequencies [Hz]; n; the ramp) for the zero-phase correction."""
    n = y.shape[1]
    ramp = y[:, :1] + (y[:, -1:] - y[:, :1]) * np.linspace(0.0, 1.0, n)[None, :]
    pad = int(np.ceil(10.0 * fs_hz / lo_hz))  # ten periods of the lowest band: its kernel has died out
    nfft = 2 * scipy.fft.next_fast_len((n + pad + 1) // 2, real=True)  # even: irfft gives it back
    spec = np.fft.rfft(y - ramp, nfft, axis=1)
    return spec, np.fft.rfftfreq(nfft, 1.0 / fs_hz), n, ramp


def basis_outputs(edges_hz: tuple[float, ...], fs_hz: float, y: np.ndarray) -> list[np.ndarray]:
    """Each basis applied to ``y`` (n_out, n), zero-phase: 2 n arrays (n_out, n),
    in the order of :attr:`Equalizer.coefficients` (band k's real part: w_k;
    its imaginary part: i w_k(f) for f > 0, the quadrature)."""
    y = np.atleast_2d(np.asarray(y, dtype=np.float64))
    spec, f, n, _ = _spectrum(y, fs_hz, edges_hz[0])
    out = []
    for w in windows(tuple(edges_hz), f):
        out.append(np.fft.irfft(spec * w[None, :], axis=1)[:, :n])
        out.append(np.fft.irfft(spec * (1j * w)[None, :], axis=1)[:, :n])
    return out


@dataclass(frozen=True)
class RidgeFit:
    """A ridge solve: coefficients, their posterior sd, the ridge used."""

    coefficients: np.ndarray
    sd: np.ndarray
    ridge: float
    noise_rms: float
    n_effective: float


def roughness(n_bands: int) -> np.ndarray:
    """(2 n, 2 n): D' D, D the second differences of Re c_k and of Im c_k along
    the bands (:attr:`Equalizer.coefficients`' order); zero for n < 3.

    Examples
    --------
    >>> c = np.ravel(np.column_stack([[0.1, 0.2, 0.3, 0.4], [0.0, -0.1, -0.2, -0.3]]))
    >>> float(c @ roughness(4) @ c)  # linear along the bands: not rough
    0.0
    """
    d = np.diff(np.eye(n_bands), 2, axis=0)  # (n - 2, n)
    dd = np.kron(d.T @ d, np.eye(2))
    return dd


def curvature(
    edges_hz: tuple[float, ...], scale_hz: float, amplitude: float, ends: bool = False
) -> np.ndarray:
    """(2 n, 2 n): the curvature prior's precision on :attr:`Equalizer.coefficients`:
    int (d^2 c / df^2)^2 df * scale_hz^3 / amplitude^2, c (Re and Im of G - 1) taken
    at the bands' centres (second divided differences in linear Hz), i.e. a
    curve of that amplitude bending on a scale of ``scale_hz`` costs about 1; a
    straight line in Hz nothing.  ``ends``: G = 1 at both edges counts as two more
    nodes (G bends back to 1 there on the same scale).  Zero for fewer than 3 nodes.

    Examples
    --------
    >>> e = (1.0, 2.0, 4.0, 8.0, 16.0)
    >>> f = np.sqrt(np.array(e[:-1]) * np.array(e[1:]))
    >>> c = np.ravel(np.column_stack([0.1 * f, -0.05 * f]))  # linear in Hz
    >>> abs(float(c @ curvature(e, 2.0, 1.0) @ c)) < 1e-12
    True
    """
    e = np.asarray(edges_hz, dtype=np.float64)
    f = np.sqrt(e[:-1] * e[1:])
    n = f.size
    if ends:  # G = 1 (c = 0) at both edges: nodes there, their columns dropped below
        f = np.concatenate([[e[0]], f, [e[-1]]])
    if f.size < 3:
        return np.zeros((2 * n, 2 * n))
    d = np.zeros((f.size - 2, f.size))
    for k in range(1, f.size - 1):
        h0, h1 = f[k] - f[k - 1], f[k + 1] - f[k]
        w = 2.0 / (h0 + h1)
        d[k - 1, k - 1 : k + 2] = w * np.array([1.0 / h0, -(1.0 / h0 + 1.0 / h1), 1.0 / h1])
    width = 0.5 * (f[2:] - f[:-2])  # each node's share of the integral
    if ends:
        d = d[:, 1:-1]
    dd = d.T @ (d * (width * scale_hz**3 / amplitude**2)[:, None])
    return np.kron(dd, np.eye(2))


def ridge_solve(
    columns: np.ndarray,
    target: np.ndarray,
    prior_sd: float,
    n_effective: float | None = None,
    smooth_sd: float | None = None,
    precision: np.ndarray | None = None,
) -> RidgeFit:
    """min |target - columns' c|^2 + ridge |c|^2 (+ ridge (prior_sd / smooth_sd)^2
    |D c|^2) over the rows given, ridge = (noise variance per effective sample) /
    prior_sd^2, the noise the target's own rms (what is left to explain before the
    correction: conservative), ``n_effective`` independent samples among the rows
    (None: all); D the second differences along the bands (:func:`roughness`: a
    prior of sd ``smooth_sd`` on each; None or inf: none), and ``precision`` (k, k)
    a further prior's precision in units of the noise per effective sample (:func:`curvature`).

    columns (m, k), target (m,).

    Examples
    --------
    >>> rng = np.random.default_rng(0)
    >>> x = rng.normal(size=(5000, 2))
    >>> fit = ridge_solve(x, x @ np.array([0.5, -0.2]) + 0.1 * rng.normal(size=5000), 1.0)
    >>> [round(float(v), 2) for v in fit.coefficients]
    [0.5, -0.2]
    """
    m = target.size
    if columns.shape != (m, columns.shape[1]) or m < 10:
        raise ParameterError(f"equalizer fit: {m} samples for columns {columns.shape}: too few")
    n_eff = float(m if n_effective is None else max(min(n_effective, m), 1.0))
    noise_var = float(np.mean(target**2))
    ridge = noise_var * (m / n_eff) / prior_sd**2
    a = columns.T @ columns + ridge * np.eye(columns.shape[1])
    if smooth_sd is not None and np.isfinite(smooth_sd):
        a += ridge * (prior_sd / smooth_sd) ** 2 * roughness(columns.shape[1] // 2)
    if precision is not None:
        a += noise_var * (m / n_eff) * precision
    c = np.linalg.solve(a, columns.T @ target)
    sd = np.sqrt(np.clip(np.diag(np.linalg.inv(a)) * noise_var * (m / n_eff), 0, None))
    return RidgeFit(c, sd, ridge, float(np.sqrt(noise_var)), n_eff)


@dataclass(frozen=True)
class EqualizerFit:
    """The equalizer fitted on calibration run(s), with its check.

    R in the configured band (D1) without and with the equalizer on the
    points it was fitted on and on held-out ones: the calibration's
    held-out windows (``r_holdout``'s points) when the fit used windows,
    else a ``folds``-fold cross-validation along the run(s) (each fold
    predicted by a fit on the others)."""

    equalizer: Equalizer
    settings: EqualizerSettings
    sd: tuple[float, ...]  # posterior sd of each coefficient (a_0, b_0, ...)
    r_fit_before: float
    r_fit_after: float
    r_holdout_before: float
    r_holdout_after: float
    holdout: str  # "windows" | "folds"
    folds: int = 0
    n_effective: float = float("nan")
    #: the roughness prior's sd used (None: none) and, when chosen among several,
    #: each candidate's held-out rms error [mm] in the equalizer's band (candidate, rms)
    smooth_sd: float | None = None
    smooth_cv: tuple[tuple[float, float], ...] = ()

    def to_dict(self) -> dict[str, Any]:
        return {
            "equalizer": self.equalizer.to_dict(),
            "settings": self.settings.to_dict(),
            "sd": list(self.sd),
            "r_fit_before": self.r_fit_before,
            "r_fit_after": self.r_fit_after,
            "r_holdout_before": self.r_holdout_before,
            "r_holdout_after": self.r_holdout_after,
            "holdout": self.holdout,
            "folds": self.folds,
            "n_effective": self.n_effective,
            "smooth_sd": self.smooth_sd,
            "smooth_cv": [list(x) for x in self.smooth_cv],
        }


def equalizer_notes(config: Any) -> list[str]:
    """The causal run's note on the equalizer of ``config`` (an ``EstimateConfig``; none: [])."""
    eq = getattr(config, "equalizer", None)
    if eq is None:
        return []
    return [
        f"equalizer applied causally: the causal {CAUSAL_KERNEL_S:g} s of its impulse response "
        f"({eq.n_bands} bands, {eq.edges_hz[0]:g}-{eq.edges_hz[-1]:g} Hz)"
    ]
