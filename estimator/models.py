"""The estimator's vehicle models, by name.

Each model says which force combinations drive it, where along the bogie
each of its outputs sits, and how to discretise it.  Outputs are the rail
level under that point [m], positive up.

- ``halfcoach3``: the paper's 3-DOF half coach (METHOD.md), the sum of the
  four forces into both wheelsets lumped in one mass; one output at the
  bogie centre (it sees the track through the wheelbase average).
- ``halfcoach5``: wheelsets apart, bogie bounce and pitch, half carbody,
  track/contact compliance; front and rear sums drive it, one output per
  wheelset at its own position (+a, -a): the wheelbase averaging is undone
  and the two wheelsets are two measurements of the same rail.
- ``coach10`` (the default: best measured accuracy): the whole coach, the
  paper's proposed next step.  Carbody bounce and pitch, both bogies with
  pitch, four wheelsets, damped track under the instrumented wheelsets.  The
  rear bogie is not instrumented; its wheelset forces are taken as the
  leading bogie's one bogie spacing (2 l) earlier in distance: it runs over
  the same rail.  That carries the carbody's pitch coupling between the
  bogies, which a half coach cannot represent and which matters at the low
  end of D1 (1-2 Hz at 100-160 km/h, the carbody modes).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np
import scipy.signal

from estimator import halfcoach3
from estimator.linear import FreeChain, ModalFilter, stable_design
from estimator.params import Coach10Params, HalfCoach3Params, HalfCoach5Params, _PositiveParams
from schemas.errors import ParameterError

ModelName = Literal["halfcoach3", "halfcoach5", "coach10"]
MODELS: tuple[str, ...] = ("coach10", "halfcoach5", "halfcoach3")
DEFAULT_MODEL = "coach10"


class TimeFilter:
    """Inputs (n_in, n) [N] -> rail level outputs (n_out, n) [m, up], with state."""

    n_in: int
    n_out: int

    def apply(self, u: np.ndarray, zi: list[np.ndarray] | None = None) -> tuple[np.ndarray, list[np.ndarray]]:
        raise NotImplementedError


@dataclass(frozen=True)
class HalfCoach3Time(TimeFilter):
    """The paper's model (``halfcoach3.HalfCoach3Filter``) as a stateful filter."""

    filt: halfcoach3.HalfCoach3Filter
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


@dataclass(frozen=True)
class ModalTime(TimeFilter):
    filt: ModalFilter

    @property
    def n_in(self) -> int:  # type: ignore[override]
        return self.filt.n_in

    @property
    def n_out(self) -> int:  # type: ignore[override]
        return self.filt.n_out

    def apply(self, u: np.ndarray, zi: list[np.ndarray] | None = None) -> tuple[np.ndarray, list[np.ndarray]]:
        return self.filt.apply(u, zi)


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


def delayed(u: np.ndarray, distance_m: np.ndarray, back_m: float) -> np.ndarray:
    """u at the time the odometry reference was ``back_m`` metres behind
    (shape like u; before the start: the first value)."""
    return np.vstack([np.interp(distance_m - back_m, distance_m, row) for row in np.atleast_2d(u)])


@dataclass(frozen=True)
class ModelSpec:
    name: str
    params_type: type[_PositiveParams]
    #: parameters calibration fits by default (the others are geometry)
    fitted: tuple[str, ...]
    #: notch the ~8 Hz and once-per-revolution lines by default: off for both, by
    #: measured gain (docs/accuracy.md: the notches remove more track than error)
    notches_default: bool

    def inputs(self, forces_n: np.ndarray) -> np.ndarray:
        """(4, n) Q_fR, Q_fL, Q_rR, Q_rL -> (n_in, n) model inputs (NaN propagates)."""
        f = np.asarray(forces_n, dtype=np.float64)
        if self.name == "halfcoach3":
            return f.sum(axis=0)[None, :]
        return np.vstack([f[0] + f[1], f[2] + f[3]])

    @property
    def uses_history(self) -> bool:
        """True if the model needs the measured inputs from earlier in distance."""
        return self.name == "coach10"

    def expand(self, u: np.ndarray, distance_m: np.ndarray, params: _PositiveParams) -> np.ndarray:
        """Measured inputs (n_meas, n), no NaN -> the model's inputs (n_in, n)."""
        if self.name != "coach10":
            return u
        assert isinstance(params, Coach10Params)
        return np.vstack([u, delayed(u, distance_m, 2 * params.l_b)])

    def offsets_m(self, params: _PositiveParams) -> np.ndarray:
        """Position of each output relative to the bogie centre, +forward [m]."""
        if self.name == "halfcoach3":
            return np.zeros(1)
        assert isinstance(params, HalfCoach5Params | Coach10Params)
        return np.array([params.a, -params.a])

    def design(self, params: _PositiveParams, fs_hz: float, highpass_hz: float) -> TimeFilter:
        if not isinstance(params, self.params_type):
            raise ParameterError(
                f"model {self.name} needs {self.params_type.__name__}, got {type(params).__name__}"
            )
        if self.name == "halfcoach3":
            return HalfCoach3Time(halfcoach3.design(params, fs_hz, highpass_hz))  # type: ignore[arg-type]
        if self.name == "coach10":
            return ModalTime(stable_design(coach10_chain(params), fs_hz, highpass_hz))  # type: ignore[arg-type]
        return ModalTime(stable_design(halfcoach5_chain(params), fs_hz, highpass_hz))  # type: ignore[arg-type]


SPECS = {
    "halfcoach3": ModelSpec("halfcoach3", HalfCoach3Params, HalfCoach3Params.names(), False),
    "halfcoach5": ModelSpec(
        "halfcoach5",
        HalfCoach5Params,
        ("m_w", "m_b", "i_b", "m_c", "k_p", "c_p", "k_s", "c_s", "k_t"),
        False,
    ),
    "coach10": ModelSpec(
        "coach10",
        Coach10Params,
        ("m_w", "m_b", "i_b", "m_c", "i_c", "k_p", "c_p", "k_s", "c_s", "k_t", "c_t"),
        False,
    ),
}


def get_model(name: str) -> ModelSpec:
    try:
        return SPECS[name]
    except KeyError:
        raise ParameterError(f"unknown model {name!r} (available: {', '.join(MODELS)})") from None


def default_params(name: str) -> _PositiveParams:
    return get_model(name).params_type()
