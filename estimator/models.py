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
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np
import scipy.signal

from estimator import halfcoach3
from estimator.linear import FreeChain, ParallelFilter, stable_design
from estimator.params import HalfCoach3Params, HalfCoach5Params, _PositiveParams
from schemas.errors import ParameterError

ModelName = Literal["halfcoach3", "halfcoach5"]
MODELS: tuple[str, ...] = ("halfcoach5", "halfcoach3")
DEFAULT_MODEL = "halfcoach5"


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
class ParallelTime(TimeFilter):
    filt: ParallelFilter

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

    def offsets_m(self, params: _PositiveParams) -> np.ndarray:
        """Position of each output relative to the bogie centre, +forward [m]."""
        if self.name == "halfcoach3":
            return np.zeros(1)
        assert isinstance(params, HalfCoach5Params)
        return np.array([params.a, -params.a])

    def design(self, params: _PositiveParams, fs_hz: float, highpass_hz: float) -> TimeFilter:
        if not isinstance(params, self.params_type):
            raise ParameterError(f"model {self.name} needs {self.params_type.__name__}, got {type(params).__name__}")
        if self.name == "halfcoach3":
            return HalfCoach3Time(halfcoach3.design(params, fs_hz, highpass_hz))  # type: ignore[arg-type]
        return ParallelTime(stable_design(halfcoach5_chain(params), fs_hz, highpass_hz))  # type: ignore[arg-type]


SPECS = {
    "halfcoach3": ModelSpec("halfcoach3", HalfCoach3Params, HalfCoach3Params.names(), False),
    "halfcoach5": ModelSpec(
        "halfcoach5", HalfCoach5Params, ("m_w", "m_b", "i_b", "m_c", "k_p", "c_p", "k_s", "c_s", "k_t"), False
    ),
}


def get_model(name: str) -> ModelSpec:
    try:
        return SPECS[name]
    except KeyError:
        raise ParameterError(f"unknown model {name!r} (available: {', '.join(MODELS)})") from None


def default_params(name: str) -> _PositiveParams:
    return get_model(name).params_type()
