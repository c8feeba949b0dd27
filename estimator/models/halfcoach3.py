"""The paper's 3-DOF half coach (METHOD.md), made stable by construction:
its parameters (Table 2), the model, and its spec.

``halfcoach3`` is the sum of the four forces into both wheelsets lumped in
one mass; one output at the bogie centre (it sees the track through the
wheelbase average).

The free chain wheelsets-bogie-carbody has a double eigenvalue at zero: the
literal state space (:func:`literal_state_space`) drifts without bound when
fed the static weight.  The paper removes the drift afterwards with a 0.1 Hz
second-order Butterworth high-pass.  Here the two are combined analytically
before anything runs.  Writing the motion as centre of mass plus suspension
deflections,

    u1 = x_cm + ((m2 + m3) r1 + m3 r2) / M,     M = m1 + m2 + m3,
    M x_cm'' = -F,      r1 = u1 - u2,  r2 = u2 - u3  (a damped 4-state system),

the rigid-body part meets the high-pass as  HP(s) / (M s^2) = 1 / (M (s^2 +
sqrt(2) w s + w^2)):  the double integrator cancels against the high-pass's
double zero at s = 0 exactly, in the algebra, not numerically.  What is left
is two stable paths in parallel; each is discretised exactly for a
piecewise-linear input (first-order hold, as ``scipy.signal.lsim`` assumes)
and turned into second-order sections from its exact poles and zeros.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import numpy as np
import scipy.linalg
import scipy.signal

from estimator.linear import HIGHPASS_HZ, highpass_state_space
from estimator.models.base import ModelSpec, TimeFilter, VehicleParams
from schemas.errors import ParameterError


@dataclass(frozen=True)
class HalfCoach3Params(VehicleParams):
    """Masses [kg], stiffnesses [N/m] and dampings [N s/m] of the half coach.

    m1: both wheelsets of one bogie; m2: bogie frame; m3: half carbody;
    k1/c1: primary suspension (4 in parallel); k2/c2: secondary (2 in parallel).
    Defaults are the paper's Table 2.  Every value must be finite and > 0.
    """

    UNITS: ClassVar[dict[str, str]] = {
        "m1": "kg",
        "m2": "kg",
        "m3": "kg",
        "k1": "N/m",
        "c1": "N s/m",
        "k2": "N/m",
        "c2": "N s/m",
    }
    BOUNDS: ClassVar[dict[str, tuple[float, float]]] = {
        "m1": (0.3, 3.0),
        "m2": (0.3, 3.0),
        "m3": (0.3, 3.0),
        "k1": (0.1, 10.0),
        "c1": (0.05, 10.0),
        "k2": (0.1, 10.0),
        "c2": (0.05, 10.0),
    }

    m1: float = 2300.0
    m2: float = 2180.0
    m3: float = 19000.0
    k1: float = 2.0e6
    c1: float = 64.9e3
    k2: float = 2.16e6
    c2: float = 38.2e3


def literal_state_space(
    p: HalfCoach3Params,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """METHOD.md's A, B, C, D: state [u1, u1', u2, u2', u3, u3'], input sum Q [N], output u1 [m]."""
    m1, m2, m3, k1, c1, k2, c2 = p.m1, p.m2, p.m3, p.k1, p.c1, p.k2, p.c2
    A = np.array(
        [
            [0, 1, 0, 0, 0, 0],
            [-k1 / m1, -c1 / m1, k1 / m1, c1 / m1, 0, 0],
            [0, 0, 0, 1, 0, 0],
            [k1 / m2, c1 / m2, -(k1 + k2) / m2, -(c1 + c2) / m2, k2 / m2, c2 / m2],
            [0, 0, 0, 0, 0, 1],
            [0, 0, k2 / m3, c2 / m3, -k2 / m3, -c2 / m3],
        ],
        dtype=float,
    )
    B = np.array([[0.0], [-1.0 / m1], [0.0], [0.0], [0.0], [0.0]])
    C = np.array([[1.0, 0, 0, 0, 0, 0]])
    D = np.zeros((1, 1))
    return A, B, C, D


def _deflection_paths(p: HalfCoach3Params, fc_hz: float) -> tuple[tuple, tuple]:
    """The two stable continuous paths whose sum is high-pass(u1)."""
    m1, m2, m3, k1, c1, k2, c2 = p.m1, p.m2, p.m3, p.k1, p.c1, p.k2, p.c2
    M = m1 + m2 + m3
    w = 2 * np.pi * fc_hz
    # path 1: centre of mass through the high-pass: -1 / (M (s^2 + sqrt2 w s + w^2))
    cm = (
        np.array([[0.0, 1.0], [-w * w, -np.sqrt(2) * w]]),
        np.array([[0.0], [-1.0 / M]]),
        np.array([[1.0, 0.0]]),
        np.zeros((1, 1)),
    )
    # path 2: deflections q = [r1, r1', r2, r2'], output ((m2+m3) r1 + m3 r2)/M, then the high-pass
    # u1'' = (-k1 r1 - c1 r1' - F)/m1 ; u2'' = (k1 r1 + c1 r1' - k2 r2 - c2 r2')/m2 ; u3'' = (k2 r2 + c2 r2')/m3
    a1 = np.array([-k1 / m1, -c1 / m1, 0.0, 0.0])
    a2 = np.array([k1 / m2, c1 / m2, -k2 / m2, -c2 / m2])
    a3 = np.array([0.0, 0.0, k2 / m3, c2 / m3])
    Aq = np.array([[0, 1, 0, 0], a1 - a2, [0, 0, 0, 1], a2 - a3], dtype=float)
    Bq = np.array([[0.0], [-1.0 / m1], [0.0], [0.0]])
    Cq = np.array([[(m2 + m3) / M, 0.0, m3 / M, 0.0]])
    Ah, Bh, Ch, Dh = highpass_state_space(fc_hz)
    # series: q -> high-pass
    A = np.block([[Aq, np.zeros((4, 2))], [Bh @ Cq, Ah]])
    B = np.vstack([Bq, np.zeros((2, 1))])
    C = np.hstack([Dh @ Cq, Ch])
    D = np.zeros((1, 1))
    return cm, (A, B, C, D)


def discretise_linear_input(
    A: np.ndarray, B: np.ndarray, C: np.ndarray, D: np.ndarray, dt_s: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Exact discretisation for an input linear between samples, the same as
    ``scipy.signal.lsim``'s: x[k+1] = Ad x[k] + B0 u[k] + B1 u[k+1].  Returned
    in standard form with the state xi[k] = x[k] - B1 u[k]."""
    n, m = B.shape
    blk = np.zeros((n + 2 * m, n + 2 * m))
    blk[:n, :n] = A * dt_s
    blk[:n, n : n + m] = B * dt_s
    blk[n : n + m, n + m :] = np.eye(m)
    e = scipy.linalg.expm(blk)
    Ad = e[:n, :n]
    B1 = e[:n, n + m :]
    B0 = e[:n, n : n + m] - B1
    return Ad, Ad @ B1 + B0, C, C @ B1 + D


def _zpk_discrete(Ad: np.ndarray, Bd: np.ndarray, Cd: np.ndarray, Dd: np.ndarray, fs_hz: float) -> tuple:
    """Exact zeros (generalised eigenvalues of the system pencil), poles and gain."""
    n = Ad.shape[0]
    poles = np.linalg.eigvals(Ad)
    S = np.block([[Ad, Bd], [Cd, Dd]])
    T = np.zeros_like(S)
    T[:n, :n] = np.eye(n)
    ev = scipy.linalg.eigvals(S, T)
    zeros = ev[np.isfinite(ev) & (np.abs(ev) < 1e8)]
    # gain from the frequency response at a point away from poles and zeros
    z0 = np.exp(1j * 0.7731)  # an arbitrary point on the unit circle
    h = (Cd @ np.linalg.solve(z0 * np.eye(n) - Ad, Bd) + Dd)[0, 0]
    k = (
        h * np.prod(z0 - poles) / np.prod(z0 - zeros) / z0 ** (len(poles) - len(zeros))
        if len(zeros)
        else h * np.prod(z0 - poles)
    )
    return zeros, poles, float(np.real(k))


@dataclass(frozen=True)
class HalfCoach3Filter:
    """The discretised estimator: force sum [N] at ``fs_hz`` -> high-passed u1 [m].

    ``sos_cm`` and ``sos_deflection`` are (n_sections, 6) second-order
    sections whose outputs add up to the high-passed wheelset displacement.
    """

    params: HalfCoach3Params
    fs_hz: float
    highpass_hz: float
    sos_cm: np.ndarray
    sos_deflection: np.ndarray

    def apply(self, force_n: np.ndarray, *, start: str = "rest") -> np.ndarray:
        """Run the filter over ``force_n`` (shape (n,)); returns u1 [m], shape (n,).

        start="rest": zero initial state, the system at rest (as ``lsim``).
        start="steady": as if the first force had acted forever (no start-up
        transient from the static weight); the output then starts near 0.
        """
        x = np.asarray(force_n, dtype=np.float64)
        if start == "steady":
            x = x - x[0]
        elif start != "rest":
            raise ParameterError(f"start must be 'rest' or 'steady', got {start!r}")
        return scipy.signal.sosfilt(self.sos_cm, x) + scipy.signal.sosfilt(self.sos_deflection, x)


def design(p: HalfCoach3Params, fs_hz: float, highpass_hz: float = HIGHPASS_HZ) -> HalfCoach3Filter:
    """Discretise the combined model + high-pass at the sampling rate ``fs_hz``.

    Examples
    --------
    >>> f = design(HalfCoach3Params(), 1000.0)
    >>> f.sos_deflection.shape
    (3, 6)
    """
    if not (np.isfinite(fs_hz) and fs_hz > 0):
        raise ParameterError(f"sampling rate {fs_hz!r} Hz must be > 0")
    if not (0 < highpass_hz < fs_hz / 2):
        raise ParameterError(f"high-pass corner {highpass_hz!r} Hz must be in (0, {fs_hz / 2}) Hz")
    cm, defl = _deflection_paths(p, highpass_hz)
    sos = []
    for A, B, C, D in (cm, defl):
        if np.max(np.linalg.eigvals(A).real) >= 0:
            raise ParameterError(f"parameters {p.to_dict()} give an unstable model")
        Ad, Bd, Cd, Dd = discretise_linear_input(A, B, C, D, 1.0 / fs_hz)
        z, pz, k = _zpk_discrete(Ad, Bd, Cd, Dd, fs_hz)
        sos.append(scipy.signal.zpk2sos(z, pz, k, pairing="nearest"))
    return HalfCoach3Filter(p, float(fs_hz), float(highpass_hz), sos[0], sos[1])


@dataclass(frozen=True)
class HalfCoach3Time(TimeFilter):
    """The paper's model (:class:`HalfCoach3Filter`) as a stateful filter."""

    filt: HalfCoach3Filter
    n_in: int = 1
    n_out: int = 1

    def apply(self, u: np.ndarray, zi: list[np.ndarray] | None = None) -> tuple[np.ndarray, list[np.ndarray]]:
        x = np.atleast_2d(u)[0]
        f = self.filt
        if zi is None:
            zi = [np.zeros((f.sos_cm.shape[0], 2)), np.zeros((f.sos_deflection.shape[0], 2))]
        a, za = scipy.signal.sosfilt(f.sos_cm, x, zi=zi[0])
        b, zb = scipy.signal.sosfilt(f.sos_deflection, x, zi=zi[1])
        return -(a + b)[None, :], [za, zb]  # the paper's u1 is positive downward

    def poles_per_s(self) -> np.ndarray:
        f = self.filt
        z = np.concatenate([np.roots(sec[3:]) for sec in np.vstack([f.sos_cm, f.sos_deflection])])
        return np.log(z[z != 0].astype(complex)) * f.fs_hz


@dataclass(frozen=True)
class HalfCoach3Spec(ModelSpec):
    def inputs(self, forces_n: np.ndarray) -> np.ndarray:
        """(4, n) -> (1, n): the sum of the four forces."""
        return np.asarray(forces_n, dtype=np.float64).sum(axis=0)[None, :]

    def offsets_m(self, params: VehicleParams) -> np.ndarray:
        return np.zeros(1)

    def design(self, params: VehicleParams, fs_hz: float, highpass_hz: float) -> TimeFilter:
        self.check(params)
        assert isinstance(params, HalfCoach3Params)
        return HalfCoach3Time(design(params, fs_hz, highpass_hz))


SPEC = HalfCoach3Spec("halfcoach3", HalfCoach3Params, HalfCoach3Params.names())
