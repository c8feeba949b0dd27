"""The estimator's models against an independent oracle: a literal
``scipy.signal.lsim`` of the textbook state space in series with the 0.1 Hz
high-pass (the drifting integrator a naive implementation would run)."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.signal

from estimator.linear import highpass_state_space
from estimator.models import get_model, halfcoach3
from estimator.models.coach10 import Coach10Params, coach10_chain
from estimator.models.halfcoach3 import HalfCoach3Params, literal_state_space
from estimator.models.halfcoach5 import HalfCoach5Params, halfcoach5_chain
from schemas.errors import ParameterError

FS = 1000.0


def _series_with_highpass(A, B, C, D, fc_hz=0.1):
    Ah, Bh, Ch, Dh = highpass_state_space(fc_hz)
    As = np.block([[A, np.zeros((A.shape[0], 2))], [Bh @ C, Ah]])
    return As, np.vstack([B, Bh @ D]), np.hstack([Dh @ C, Ch]), Dh @ D


def _test_signal(n_in: int, n: int = 30_000, seed: int = 3) -> np.ndarray:
    rng = np.random.default_rng(seed)
    u = np.cumsum(rng.standard_normal((n_in, n)), axis=1) * 50.0 + 2e3 * np.sin(
        np.arange(n) / FS * 2 * np.pi * 3.0
    )
    return u - u[:, :1]  # starts at rest, as lsim assumes


@pytest.mark.parametrize(
    "params",
    [
        HalfCoach3Params(),
        HalfCoach3Params(m1=3626, m2=2615, m3=16000, k1=4.88e6, c1=16e3, k2=8.6e5, c2=4e4),
    ],
)
def test_halfcoach3_equals_literal_lsim(params: HalfCoach3Params) -> None:
    u = _test_signal(1)[0]
    t = np.arange(u.size) / FS
    _, y_ref, _ = scipy.signal.lsim(_series_with_highpass(*literal_state_space(params)), u, t)
    y = halfcoach3.design(params, FS).apply(u, start="rest")
    assert np.max(np.abs(y - y_ref)) / np.max(np.abs(y_ref)) < 1e-6
    # the model wrapper used by the profile chain is the same filter (sign: level up = -u1)
    y2, _ = get_model("halfcoach3").design(params, FS, 0.1).apply(u[None, :])
    np.testing.assert_allclose(y2[0], -y, rtol=0, atol=1e-12 * np.max(np.abs(y)))


@pytest.mark.parametrize("model", ["halfcoach5", "coach10"])
def test_richer_models_equal_literal_lsim(model: str) -> None:
    spec = get_model(model)
    p = spec.params_type()
    if isinstance(p, HalfCoach5Params):
        chain = halfcoach5_chain(p)
    else:
        assert isinstance(p, Coach10Params), type(p)
        chain = coach10_chain(p)
    u = _test_signal(chain.b.shape[1])
    t = np.arange(u.shape[1]) / FS
    A, B, C, D = chain.literal_state_space()
    y, _ = spec.design(p, FS, 0.1).apply(u)
    for i in range(2):
        _, y_ref, _ = scipy.signal.lsim(_series_with_highpass(A, B, C[i : i + 1], D[i : i + 1]), u.T, t)
        assert np.max(np.abs(y[i] - y_ref)) / np.max(np.abs(y_ref)) < 1e-6


@pytest.mark.parametrize("model", ["halfcoach3", "halfcoach5", "coach10"])
def test_static_weight_does_not_drift(model: str) -> None:
    spec = get_model(model)
    f = spec.design(spec.params_type(), FS, 0.1)
    u = np.full((f.n_in, 600_000), 200e3)  # 10 minutes of static weight
    y, _ = f.apply(u)
    # HP(s) / (M s^2) has the finite DC gain 1 / (M w^2): a constant force gives a
    # constant offset (removed later by the band-pass), never a drift
    tail = y[:, -120_000:]
    assert np.all(np.isfinite(y)) and np.max(np.ptp(tail, axis=1)) < 1e-9 * np.max(np.abs(tail))


@pytest.mark.parametrize("model", ["halfcoach3", "halfcoach5", "coach10"])
def test_state_carries_across_chunks(model: str) -> None:
    spec = get_model(model)
    f = spec.design(spec.params_type(), FS, 0.1)
    u = _test_signal(f.n_in, n=10_000)
    whole, _ = f.apply(u)
    parts, z = [], None
    for i in range(0, u.shape[1], 777):
        y, z = f.apply(u[:, i : i + 777], z)
        parts.append(y)
    np.testing.assert_allclose(np.hstack(parts), whole, rtol=0, atol=1e-12 * np.max(np.abs(whole)))


@pytest.mark.parametrize(
    "kwargs, name",
    [({"m1": -2300.0}, "m1"), ({"k1": 0.0}, "k1"), ({"c2": float("nan")}, "c2")],
)
def test_non_physical_parameters_are_refused_by_name(kwargs: dict, name: str) -> None:
    with pytest.raises(ParameterError, match=f"parameter {name} "):
        HalfCoach3Params(**kwargs)


def test_halfcoach5_non_physical_refused() -> None:
    with pytest.raises(ParameterError, match="parameter k_p "):
        HalfCoach5Params(k_p=0.0)


#: a coach10 fit of world B's dev run: its two bogies' identical overdamped modes give a
#: repeated real eigenvalue that rounding splits into a "pair" with imag ~1e-15 at c_t x e^1e-6
_REPEATED = dict(
    m_w=1882.7371667531706, m_b=2806.202725153629, i_b=2367.342205481634, m_c=35619.8038455105,
    i_c=2197745.7898051674, k_p=422989.31979441346, c_p=39438.23325803219, k_s=1781956.6521386812,
    c_s=24707.51874469148, k_t=152321280.62323374, c_t=199416.1374294254,
)  # fmt: skip


@pytest.mark.parametrize("step", [0.0, 1e-6, 1e-4, 1e-3])
def test_repeated_real_modes_equal_literal_lsim_and_move_smoothly(step: float) -> None:
    """Every mode runs, also a repeated real one split by rounding (it used to be dropped:
    the response jumped by ~1 % as a parameter moved by 1e-6, and the calibration's
    finite-difference Jacobian was garbage)."""
    spec = get_model("coach10")
    assert spec.params_type is Coach10Params
    p0 = Coach10Params(**_REPEATED)
    p = Coach10Params(**(_REPEATED | {"c_t": _REPEATED["c_t"] * np.exp(step)}))
    u = _test_signal(4, n=20_000)
    t = np.arange(u.shape[1]) / FS
    A, B, C, D = coach10_chain(p).literal_state_space()
    y, _ = spec.design(p, FS, 0.1).apply(u)
    y0, _ = spec.design(p0, FS, 0.1).apply(u)
    _, y_ref, _ = scipy.signal.lsim(_series_with_highpass(A, B, C[:1], D[:1]), u.T, t)
    assert np.max(np.abs(y[0] - y_ref)) / np.max(np.abs(y_ref)) < 1e-6
    # a relative parameter step of `step` moves the response by about that much, no more
    assert np.max(np.abs(y - y0)) <= 2 * step * np.max(np.abs(y0)) + 1e-9 * np.max(np.abs(y0))
