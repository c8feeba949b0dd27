"""``coach10`` (the default: best measured accuracy): the whole coach, the
paper's proposed next step.  Its 10 DOF are the vehicle's: carbody bounce
and pitch, both bogies' bounce and pitch, four wheelsets; the chain has 12,
with a damped track mass under each of the two instrumented wheelsets.  The
rear bogie is not instrumented; its wheelset forces are taken as the
leading bogie's one bogie spacing (2 l_b) earlier in distance: it runs over
the same rail.  That carries the carbody's pitch coupling between the
bogies, which a half coach cannot represent and which matters at the low
end of D1 (1-2 Hz at 100-160 km/h, the carbody modes)."""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from estimator.linear import FreeChain, stable_design
from estimator.models.base import ModalTime, ModelSpec, TimeFilter, VehicleParams


@dataclass(frozen=True)
class Coach10Params(VehicleParams):
    """Whole coach: carbody bounce and pitch, two bogies with pitch, four
    wheelsets, and the track under the two instrumented wheelsets.

    m_w: one wheelset [kg]; m_b, i_b: one bogie frame [kg], [kg m^2]; m_c,
    i_c: the whole carbody [kg], pitch inertia [kg m^2]; k_p/c_p: primary of
    one wheelset; k_s/c_s: secondary of one bogie; a: half wheelbase [m];
    l_b: half the bogie-centre spacing [m] (geometry); m_t, k_t, c_t: track
    mass, stiffness, damping under one wheelset; k_h: wheel-rail contact
    stiffness of one wheelset [N/m] (both not fitted by default).  Defaults
    derive from Table 2 (whole carbody = twice the half); i_c, l, the
    track and the contact are typical values.
    """

    UNITS: ClassVar[dict[str, str]] = {
        "m_w": "kg",
        "m_b": "kg",
        "i_b": "kg m^2",
        "m_c": "kg",
        "i_c": "kg m^2",
        "k_p": "N/m",
        "c_p": "N s/m",
        "k_s": "N/m",
        "c_s": "N s/m",
        "a": "m",
        "l_b": "m",
        "m_t": "kg",
        "k_t": "N/m",
        "c_t": "N s/m",
        "k_h": "N/m",
    }
    BOUNDS: ClassVar[dict[str, tuple[float, float]]] = {
        "m_w": (0.3, 3.0),
        "m_b": (0.3, 3.0),
        "i_b": (0.1, 10.0),
        "m_c": (0.3, 3.0),
        "i_c": (0.2, 5.0),
        "k_p": (0.1, 10.0),
        "c_p": (0.02, 10.0),
        "k_s": (0.1, 10.0),
        "c_s": (0.05, 10.0),
        "a": (0.8, 1.25),
        "l_b": (0.5, 1.5),
        "m_t": (0.2, 5.0),
        "k_t": (0.1, 10.0),
        "c_t": (0.05, 20.0),
        "k_h": (0.1, 10.0),
    }

    m_w: float = 1150.0
    m_b: float = 2180.0
    i_b: float = 1500.0
    m_c: float = 38000.0
    i_c: float = 1.8e6
    k_p: float = 1.0e6
    c_p: float = 32.45e3
    k_s: float = 2.16e6
    c_s: float = 38.2e3
    a: float = 1.25
    l_b: float = 9.0
    m_t: float = 400.0
    k_t: float = 1.5e8
    c_t: float = 2.0e5
    k_h: float = 2.2e9


def coach10_chain(p: Coach10Params) -> FreeChain:
    """DOF [z_c, th_c, z_b1, th_b1, z_b2, th_b2, z_w1..z_w4, z_t1, z_t2]; inputs
    the four wheelset force sums (1, 2 measured; 3, 4 the rear bogie's,
    taken as 1, 2 one bogie spacing earlier in distance); outputs the rail
    level under wheelsets 1 and 2: z_w - z_t + Q / k_h [m].  The track
    masses are grounded and driven by -Q only: they add no rigid mode."""
    n = 12
    m = np.diag([p.m_c, p.i_c, p.m_b, p.i_b, p.m_b, p.i_b, p.m_w, p.m_w, p.m_w, p.m_w, p.m_t, p.m_t])
    k = np.zeros((n, n))
    c = np.zeros((n, n))

    def link(terms: dict[int, float], kk: float, cc: float) -> None:
        v = np.zeros(n)
        for i, x in terms.items():
            v[i] = x
        k[:] += kk * np.outer(v, v)
        c[:] += cc * np.outer(v, v)

    link({0: 1.0, 1: p.l_b, 2: -1.0}, p.k_s, p.c_s)  # secondary, leading bogie at +l
    link({0: 1.0, 1: -p.l_b, 4: -1.0}, p.k_s, p.c_s)
    for w, (zb, x) in enumerate(((2, p.a), (2, -p.a), (4, p.a), (4, -p.a))):
        link({zb: 1.0, zb + 1: x, 6 + w: -1.0}, p.k_p, p.c_p)
    for t in (10, 11):
        k[t, t] += p.k_t
        c[t, t] += p.c_t
    b = np.zeros((n, 4))
    for w in range(4):
        b[6 + w, w] = 1.0
    b[10, 0] = b[11, 1] = -1.0  # the contact force pushes the track down
    h = np.zeros((2, n))
    h[0, 6], h[0, 10], h[1, 7], h[1, 11] = 1.0, -1.0, 1.0, -1.0
    g = np.zeros((2, 4))
    g[0, 0] = g[1, 1] = 1.0 / p.k_h
    return FreeChain(m, c, k, b, h, g)


def delayed(u: np.ndarray, distance_m: np.ndarray, back_m: float, block: int = 1 << 16) -> np.ndarray:
    """u at the time the odometry reference was ``back_m`` metres behind
    (shape like u; before the start: the first value); interpolated in blocks
    of ``block`` samples (no full-length temporary)."""
    rows = np.atleast_2d(u)
    out = np.empty(rows.shape)
    for i in range(0, distance_m.size, block):
        at = distance_m[i : i + block] - back_m
        for j, row in enumerate(rows):
            out[j, i : i + block] = np.interp(at, distance_m, row)
    return out


@dataclass(frozen=True)
class Coach10Spec(ModelSpec):
    def expand(self, u: np.ndarray, distance_m: np.ndarray, params: VehicleParams) -> np.ndarray:
        """The two measured sums and the rear bogie's: the same, one bogie spacing earlier."""
        return np.vstack(list(self.expand_rows(u, distance_m, params)))

    def expand_rows(
        self, u: np.ndarray, distance_m: np.ndarray, params: VehicleParams
    ) -> Iterator[np.ndarray]:
        yield from u
        for row in u:
            yield delayed(row, distance_m, self.history_m(params))[0]

    def history_m(self, params: VehicleParams) -> float:
        assert isinstance(params, Coach10Params)
        return 2 * params.l_b

    def offsets_m(self, params: VehicleParams) -> np.ndarray:
        assert isinstance(params, Coach10Params)
        return np.array([params.a, -params.a])

    def design(self, params: VehicleParams, fs_hz: float, highpass_hz: float) -> TimeFilter:
        self.check(params)
        assert isinstance(params, Coach10Params)
        return ModalTime(stable_design(coach10_chain(params), fs_hz, highpass_hz))


SPEC = Coach10Spec(
    "coach10",
    Coach10Params,
    ("m_w", "m_b", "i_b", "m_c", "i_c", "k_p", "c_p", "k_s", "c_s", "k_t", "c_t"),
    uses_history=True,
    # the tracked line cancellation by default: worst run of both worlds' dev sets 0.9644 -> 0.9670,
    # world B at 200 km/h +0.004 / +0.005 (docs/accuracy-log.md "Lines")
    lines_default=True,
)
