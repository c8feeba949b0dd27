"""Free mass-spring-damper chains driven by contact forces, made stable by
construction and run as parallel second-order sections.

A vehicle model with no connection to the ground (the wheel-rail contact is
what is *measured*) has rigid-body modes: eigenvalues at zero of the free
chain, one double zero per rigid motion (bounce of the whole chain; for a
bogie with pitch also the pitch of bogie plus wheelsets).  The 0.1 Hz
high-pass of the paper is applied to the output; here it is combined with
the model analytically, in the algebra, before anything runs:

    q = R r + N eta,   R spans null(K) (rigid motions), N^T M R = 0,

splits  M q'' + C q' + K q = B u  exactly into double integrators
``(R^T M R) r'' = R^T B u`` and a damped flexible system in ``eta``.  The
high-pass s^2 / (s^2 + sqrt2 w s + w^2) cancels each double integrator's
1/s^2, leaving 1 / (s^2 + sqrt2 w s + w^2); the flexible part is stable and
is put in series with the high-pass.  The whole MIMO system is diagonalised and each mode
discretised in closed form, exactly for an input linear between samples
(first-order hold, what ``scipy.signal.lsim`` assumes): one first-order
complex recursion per mode serves every input and output (the modes are
shared), and a mode a path does not excite simply has a zero weight, where
a pole/zero cascade per path would need exact cancellations.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np
import scipy.linalg
import scipy.signal

from schemas.errors import ParameterError

#: the paper's high-pass on the model output (METHOD.md: second-order Butterworth)
HIGHPASS_HZ = 0.1


def highpass_state_space(fc_hz: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Second-order Butterworth high-pass s^2 / (s^2 + sqrt(2) w s + w^2) as a state space."""
    w = 2 * np.pi * fc_hz
    num, den = [1.0, 0.0, 0.0], [1.0, np.sqrt(2) * w, w * w]
    return scipy.signal.tf2ss(num, den)


@dataclass(frozen=True)
class FreeChain:
    """``M q'' + C q' + K q = B u``, outputs ``y = H q + G u``.

    m, c, k : (n, n) symmetric; b : (n, n_in); h : (n_out, n); g : (n_out, n_in)
    (a direct term, e.g. the track and contact compliance).
    """

    m: np.ndarray
    c: np.ndarray
    k: np.ndarray
    b: np.ndarray
    h: np.ndarray
    g: np.ndarray

    def literal_state_space(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(A, B, C, D) with state [q, q'] (drifts: the rigid modes are at 0)."""
        n = self.m.shape[0]
        minv = np.linalg.inv(self.m)
        a = np.block([[np.zeros((n, n)), np.eye(n)], [-minv @ self.k, -minv @ self.c]])
        b = np.vstack([np.zeros_like(self.b), minv @ self.b])
        c = np.hstack([self.h, np.zeros_like(self.h)])
        return a, b, c, self.g


# samples per block in ModalFilter.apply: the arrays stay in cache; lfilter calls are not free
BLOCK = 1 << 13  # measured best on 2 cores: cache-sized, few lfilter calls


@dataclass(frozen=True)
class ModalFilter:
    """A MIMO filter in modal form, exact for inputs linear between samples.

    Mode k (one per real eigenvalue or conjugate pair) runs the complex
    first-order recursion  xi[n] = e_k xi[n-1] + g1_k v_k[n] + g0_k v_k[n-1]
    (C speed, ``lfilter``) on the input combination v_k = w_k . u and adds
    Re(c_k xi) to the outputs (a pair's weight 2 folded into c_k);
    ``direct`` is the feed-through.  One recursion per mode serves every
    input and output together: the modes are shared.
    """

    fs_hz: float
    e: np.ndarray  # (n_modes,) complex, exp(lambda h)
    g0: np.ndarray  # (n_modes,) complex
    g1: np.ndarray
    w: np.ndarray  # (n_modes, n_in) complex
    c: np.ndarray  # (n_out, n_modes) complex
    direct: np.ndarray  # (n_out, n_in)

    @property
    def n_in(self) -> int:
        return self.direct.shape[1]

    @property
    def n_out(self) -> int:
        return self.direct.shape[0]

    def apply(self, u: np.ndarray, zi: list[np.ndarray] | None = None) -> tuple[np.ndarray, list[np.ndarray]]:
        """Run over inputs ``u`` (n_in, n); returns (y (n_out, n), final states).

        ``zi``: the states returned by a previous call (streaming), or None
        for a system at rest.
        """
        u = np.atleast_2d(np.asarray(u, dtype=np.float64))
        n = u.shape[1]
        if n > BLOCK:  # blocks that stay in cache, the state carried across (exactly as streaming)
            y = np.empty((self.n_out, n))
            for i in range(0, n, BLOCK):
                y[:, i : i + BLOCK], zi = self.apply(u[:, i : i + BLOCK], zi)
            return y, zi  # type: ignore[return-value]
        # the input combinations as broadcasts: BLAS is slow (and thread-bound) for an inner size of 1-4
        v = self.w[:, :1] * u[0]  # (n_modes, n) complex
        for j in range(1, u.shape[0]):
            v += self.w[:, j : j + 1] * u[j]
        xi = np.empty_like(v)
        zf = []
        for k in range(self.e.size):
            z0 = zi[k] if zi is not None else np.zeros(1, dtype=complex)
            xi[k], z = scipy.signal.lfilter(self._b[k], self._a[k], v[k], zi=z0)
            zf.append(z)
        y = self.c.real @ xi.real - self.c.imag @ xi.imag
        for j in range(u.shape[0]):
            y += self.direct[:, j : j + 1] * u[j]
        return y, zf

    def poles_per_s(self) -> np.ndarray:
        """The continuous poles [1/s] of the modes (one per conjugate pair)."""
        return np.log(self.e.astype(complex)) * self.fs_hz

    @functools.cached_property
    def _b(self) -> list[np.ndarray]:
        return [np.array([g1, g0]) for g1, g0 in zip(self.g1, self.g0, strict=True)]

    @functools.cached_property
    def _a(self) -> list[np.ndarray]:
        return [np.array([1.0, -e]) for e in self.e]


def _null_space(k: np.ndarray, rtol: float = 1e-9) -> np.ndarray:
    w, v = np.linalg.eigh(k)
    return v[:, np.abs(w) <= rtol * np.max(np.abs(w))]


def stable_system(
    chain: FreeChain, highpass_hz: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The continuous (A, B, C, D) of ``HP(s) * chain``, stable by construction:
    [flexible part eta, the high-pass of each output, one
    1 / (s^2 + sqrt2 w s + w^2) per rigid coordinate].

    Raises ParameterError if the flexible part is not strictly stable (a
    spring or damper at zero, or a singular mass matrix).
    """
    m, c, k, b, h, g = chain.m, chain.c, chain.k, chain.b, chain.h, chain.g
    n = m.shape[0]
    R = _null_space(k)
    if R.shape[1] and np.max(np.abs(c @ R)) > 1e-9 * np.max(np.abs(c)):
        raise ParameterError(
            "damping resists a rigid-body motion that stiffness does not: inconsistent model"
        )
    N = scipy.linalg.null_space(R.T @ m) if R.shape[1] else np.eye(n)
    w = 2 * np.pi * highpass_hz
    n_out, n_in = h.shape[0], b.shape[1]
    # flexible part
    mn, cn, kn, bn = N.T @ m @ N, N.T @ c @ N, N.T @ k @ N, N.T @ b
    nf = mn.shape[0]
    minv = np.linalg.inv(mn)
    Af = np.block([[np.zeros((nf, nf)), np.eye(nf)], [-minv @ kn, -minv @ cn]])
    if nf and np.max(np.linalg.eigvals(Af).real) >= 0:
        raise ParameterError("the suspension is not stable (a stiffness or damping is zero or negative)")
    Bf = np.vstack([np.zeros_like(bn), minv @ bn])
    Cf = np.hstack([h @ N, np.zeros((n_out, nf))])
    Ah, Bh, Ch, Dh = highpass_state_space(highpass_hz)
    # rigid coordinates r'' = (R^T M R)^-1 R^T B u, seen through the high-pass: 1/(s^2 + sqrt2 w s + w^2)
    nr = R.shape[1]
    Ar = np.array([[0.0, 1.0], [-w * w, -np.sqrt(2) * w]])
    Br = np.linalg.solve(R.T @ m @ R, R.T @ b) if nr else np.zeros((0, n_in))
    Cr = h @ R if nr else np.zeros((n_out, 0))
    ns = 2 * nf + 2 * n_out + 2 * nr
    A = np.zeros((ns, ns))
    B = np.zeros((ns, n_in))
    C = np.zeros((n_out, ns))
    D = np.zeros((n_out, n_in))
    A[: 2 * nf, : 2 * nf] = Af
    B[: 2 * nf] = Bf
    for i in range(n_out):  # HP_i driven by the flexible output i plus the direct term g
        o = 2 * nf + 2 * i
        A[o : o + 2, o : o + 2] = Ah
        A[o : o + 2, : 2 * nf] = Bh @ Cf[i : i + 1]
        B[o : o + 2] = Bh @ g[i : i + 1]
        C[i, : 2 * nf] = (Dh @ Cf[i : i + 1])[0]
        C[i, o : o + 2] = Ch[0]
        D[i] = (Dh @ g[i : i + 1])[0]
    for r in range(nr):
        o = 2 * nf + 2 * n_out + 2 * r
        A[o : o + 2, o : o + 2] = Ar
        B[o + 1] = Br[r]
        C[:, o] += Cr[:, r]
    return A, B, C, D


def modal_foh(A: np.ndarray, B: np.ndarray, C: np.ndarray, D: np.ndarray, fs_hz: float) -> ModalFilter:
    """Exact first-order-hold discretisation by modes (A diagonalisable).

    For xi' = lam xi + w u with u linear over a step h:
    xi[n] = e xi[n-1] + h (phi1 - phi2) w u[n-1] + h phi2 w u[n], e = exp(lam h),
    phi1(x) = (e^x - 1)/x, phi2(x) = (e^x - 1 - x)/x^2 (series near 0).
    """
    h = 1.0 / fs_hz
    lam, V = scipy.linalg.eig(A)
    if np.linalg.cond(V) > 1e10:
        raise ParameterError("the model is (nearly) defective: its modes cannot be separated")
    W = np.linalg.solve(V, B)
    Cm = C @ V
    pair = np.abs(lam.imag) > 1e-9 * np.maximum(np.abs(lam), 1e-300)
    # a conjugate pair runs once (weight 2); every other eigenvalue runs on its own, also
    # a repeated real one that rounding split into a "pair" with imag ~1e-15 (both halves
    # kept, weight 1: dropping one made the response jump with the parameters)
    keep = (lam.imag > 0) | ~pair
    lam_k = lam[keep]
    x = lam_k * h
    small = np.abs(x) < 1e-3
    xs = np.where(small, 1.0, x)
    phi1 = np.where(small, 1 + x / 2 + x * x / 6, np.expm1(xs) / xs)
    phi2 = np.where(small, 0.5 + x / 6 + x * x / 24, (np.expm1(xs) - xs) / (xs * xs))
    e = np.exp(x)
    g1 = h * phi2
    g0 = h * (phi1 - phi2)
    weight = np.where(pair, 2.0, 1.0)[keep]
    # the FOH feed-through (g1 w u[n] reaches y at once) is inside each recursion
    return ModalFilter(
        float(fs_hz), e, g0, g1, W[keep], Cm[:, keep] * weight, np.asarray(D, dtype=np.float64)
    )


def stable_design(chain: FreeChain, fs_hz: float, highpass_hz: float) -> ModalFilter:
    """Discretise ``HP(s) * chain`` at ``fs_hz``, stable by construction."""
    if not (np.isfinite(fs_hz) and fs_hz > 0):
        raise ParameterError(f"sampling rate {fs_hz!r} Hz must be > 0")
    if not (0 < highpass_hz < fs_hz / 2):
        raise ParameterError(f"high-pass corner {highpass_hz!r} Hz must be in (0, {fs_hz / 2}) Hz")
    return modal_foh(*stable_system(chain, highpass_hz), fs_hz)
