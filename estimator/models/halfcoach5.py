"""``halfcoach5``: a half coach with the wheelsets apart: 5 DOF (two wheelsets,
bogie bounce and pitch, half carbody) with track/contact compliance under
each wheelset.  The front and rear wheelset force sums drive it, one output
per wheelset at its own position (+a, -a): the wheelbase averaging of the
paper's model is undone and the two wheelsets are two measurements of the
same rail."""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from estimator.linear import FreeChain, stable_design
from estimator.models.base import ModalTime, ModelSpec, TimeFilter, VehicleParams


@dataclass(frozen=True)
class HalfCoach5Params(VehicleParams):
    """Half coach with bogie pitch, one wheelset at a time.

    m_w: one wheelset [kg]; m_b, i_b: bogie frame mass [kg] and pitch inertia
    [kg m^2]; m_c: half carbody [kg]; k_p/c_p: primary suspension of one
    wheelset (its two axleboxes); k_s/c_s: secondary of the bogie (2 sides);
    a: half the bogie wheelbase [m] (geometry: not calibrated by default);
    k_t: track plus contact stiffness under one wheelset [N/m] (the rail
    moves under load: the wheel is this compliance above the rail's level).
    Defaults derive from Table 2 (per wheelset = half the paper's equivalent);
    i_b, a and k_t are typical values.
    """

    UNITS: ClassVar[dict[str, str]] = {
        "m_w": "kg",
        "m_b": "kg",
        "i_b": "kg m^2",
        "m_c": "kg",
        "k_p": "N/m",
        "c_p": "N s/m",
        "k_s": "N/m",
        "c_s": "N s/m",
        "a": "m",
        "k_t": "N/m",
    }
    BOUNDS: ClassVar[dict[str, tuple[float, float]]] = {
        "m_w": (0.3, 3.0),
        "m_b": (0.3, 3.0),
        "i_b": (0.1, 10.0),
        "m_c": (0.3, 3.0),
        "k_p": (0.1, 10.0),
        "c_p": (0.02, 10.0),
        "k_s": (0.1, 10.0),
        "c_s": (0.05, 10.0),
        "a": (0.8, 1.25),
        "k_t": (0.1, 20.0),
    }

    m_w: float = 1150.0
    m_b: float = 2180.0
    i_b: float = 1500.0
    m_c: float = 19000.0
    k_p: float = 1.0e6
    c_p: float = 32.45e3
    k_s: float = 2.16e6
    c_s: float = 38.2e3
    a: float = 1.25
    k_t: float = 2.0e8


def halfcoach5_chain(p: HalfCoach5Params) -> FreeChain:
    """DOF [z_w1, z_w2, z_b, theta_b, z_c] (up +, nose-up +); inputs the front
    and rear wheelset force sums [N]; outputs the rail level under each
    wheelset, z_w + Q / k_t [m]."""
    n = 5
    m = np.diag([p.m_w, p.m_w, p.m_b, p.i_b, p.m_c])
    k = np.zeros((n, n))
    c = np.zeros((n, n))
    for v, kk, cc in (
        (np.array([1.0, 0, -1.0, -p.a, 0]), p.k_p, p.c_p),  # front primary, wheelset at +a
        (np.array([0, 1.0, -1.0, p.a, 0]), p.k_p, p.c_p),  # rear primary, at -a
        (np.array([0, 0, 1.0, 0, -1.0]), p.k_s, p.c_s),  # secondary at the bogie centre
    ):
        k += kk * np.outer(v, v)
        c += cc * np.outer(v, v)
    b = np.zeros((n, 2))
    b[0, 0] = b[1, 1] = 1.0  # the rail pushes the wheel up
    h = np.zeros((2, n))
    h[0, 0] = h[1, 1] = 1.0
    g = np.eye(2) / p.k_t
    return FreeChain(m, c, k, b, h, g)


@dataclass(frozen=True)
class HalfCoach5Spec(ModelSpec):
    def offsets_m(self, params: VehicleParams) -> np.ndarray:
        assert isinstance(params, HalfCoach5Params)
        return np.array([params.a, -params.a])

    def design(self, params: VehicleParams, fs_hz: float, highpass_hz: float) -> TimeFilter:
        self.check(params)
        assert isinstance(params, HalfCoach5Params)
        return ModalTime(stable_design(halfcoach5_chain(params), fs_hz, highpass_hz))


SPEC = HalfCoach5Spec(
    "halfcoach5", HalfCoach5Params, ("m_w", "m_b", "i_b", "m_c", "k_p", "c_p", "k_s", "c_s", "k_t")
)
