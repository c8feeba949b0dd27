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
is put in series with the high-pass.  Both are discretised exactly for an
input linear between samples (first-order hold, what ``scipy.signal.lsim``
assumes) and diagonalised into parallel first/second-order sections, which
stay accurate when a mode is not excited by a path (a zero residue) where a
pole/zero cascade would not.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg
import scipy.signal

from estimator.halfcoach3 import discretise_linear_input, highpass_state_space
from schemas.errors import ParameterError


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


@dataclass(frozen=True)
class ParallelFilter:
    """A MIMO filter as parallel sections, per (output, input) path.

    ``sections[i][j]`` is a list of (b, a) pairs (each of length 3, a[0] = 1)
    whose outputs, plus ``direct[i, j] * u_j``, add up to output i's response
    to input j.  ``rigid`` holds the rigid-body path: gains (n_out, n_in)
    times one common second-order section per input.
    """

    fs_hz: float
    sections: list[list[list[tuple[np.ndarray, np.ndarray]]]]
    direct: np.ndarray
    rigid_sos: np.ndarray  # (1, 6)
    rigid_gain: np.ndarray  # (n_out, n_in)

    @property
    def n_in(self) -> int:
        return self.direct.shape[1]

    @property
    def n_out(self) -> int:
        return self.direct.shape[0]

    def sos_all(self) -> list[tuple[int, int, np.ndarray]]:
        """Every section as (output, input, sos row (6,)): the flat list the
        streaming runner carries state for."""
        rows = [(-1, j, self.rigid_sos[0]) for j in range(self.n_in)]
        for i, per_out in enumerate(self.sections):
            for j, per_path in enumerate(per_out):
                for bb, aa in per_path:
                    rows.append((i, j, np.concatenate([bb, aa])))
        return rows

    def apply(self, u: np.ndarray, zi: list[np.ndarray] | None = None) -> tuple[np.ndarray, list[np.ndarray]]:
        """Run over inputs ``u`` (n_in, n); returns (y (n_out, n), final states).

        ``zi``: the states returned by a previous call (streaming), or None
        for a system at rest.
        """
        u = np.atleast_2d(np.asarray(u, dtype=np.float64))
        rows = self.sos_all()
        if zi is None:
            zi = [np.zeros((1, 2)) for _ in rows]
        y = self.direct @ u
        zf = []
        for s, (i, j, row) in enumerate(rows):
            out, z = scipy.signal.sosfilt(row[None, :], u[j], zi=zi[s])
            zf.append(z)
            if i < 0:
                y += np.outer(self.rigid_gain[:, j], out)
            else:
                y[i] += out
        return y, zf


def _null_space(k: np.ndarray, rtol: float = 1e-9) -> np.ndarray:
    w, v = np.linalg.eigh(k)
    return v[:, np.abs(w) <= rtol * np.max(np.abs(w))]


def stable_design(chain: FreeChain, fs_hz: float, highpass_hz: float) -> ParallelFilter:
    """Discretise ``HP(s) * chain`` at ``fs_hz``, stable by construction.

    Raises ParameterError if the flexible part is not strictly stable (a
    spring or damper at zero, or a singular mass matrix).
    """
    if not (np.isfinite(fs_hz) and fs_hz > 0):
        raise ParameterError(f"sampling rate {fs_hz!r} Hz must be > 0")
    if not (0 < highpass_hz < fs_hz / 2):
        raise ParameterError(f"high-pass corner {highpass_hz!r} Hz must be in (0, {fs_hz / 2}) Hz")
    m, c, k, b, h, g = chain.m, chain.c, chain.k, chain.b, chain.h, chain.g
    n = m.shape[0]
    R = _null_space(k)
    if R.shape[1] and np.max(np.abs(c @ R)) > 1e-9 * np.max(np.abs(c)):
        raise ParameterError("damping resists a rigid-body motion that stiffness does not: inconsistent model")
    N = scipy.linalg.null_space(R.T @ m) if R.shape[1] else np.eye(n)
    w = 2 * np.pi * highpass_hz
    dt = 1.0 / fs_hz
    # rigid path: y += H R (R^T M R)^-1 R^T B * u / (s^2 + sqrt2 w s + w^2)
    if R.shape[1]:
        rigid_gain = h @ R @ np.linalg.solve(R.T @ m @ R, R.T @ b)
    else:
        rigid_gain = np.zeros((h.shape[0], b.shape[1]))
    cm = (np.array([[0.0, 1.0], [-w * w, -np.sqrt(2) * w]]), np.array([[0.0], [1.0]]), np.array([[1.0, 0.0]]), np.zeros((1, 1)))
    Ad, Bd, Cd, Dd = discretise_linear_input(*cm, dt)
    (bb, aa), = _parallel(Ad, Bd[:, 0], Cd[0], 0.0)  # a Butterworth pair: one biquad
    rigid_sos = np.concatenate([bb + Dd[0, 0] * aa, aa])[None, :]  # the FOH direct term folded in
    # flexible path in modal-free coordinates eta, then the high-pass on each output
    mn, cn, kn, bn = N.T @ m @ N, N.T @ c @ N, N.T @ k @ N, N.T @ b
    nf = mn.shape[0]
    minv = np.linalg.inv(mn)
    Af = np.block([[np.zeros((nf, nf)), np.eye(nf)], [-minv @ kn, -minv @ cn]])
    if nf and np.max(np.linalg.eigvals(Af).real) >= 0:
        raise ParameterError("the suspension is not stable (a stiffness or damping is zero or negative)")
    Bf = np.vstack([np.zeros_like(bn), minv @ bn])
    Ah, Bh, Ch, Dh = highpass_state_space(highpass_hz)
    n_out, n_in = h.shape[0], b.shape[1]
    sections: list[list[list[tuple[np.ndarray, np.ndarray]]]] = []
    direct = np.zeros((n_out, n_in))
    for i in range(n_out):
        row = []
        Cf = np.hstack([h[i : i + 1] @ N, np.zeros((1, nf))])
        for j in range(n_in):
            # flexible output + direct term g (the compliance) both go through the high-pass
            Dfj = g[i : i + 1, j : j + 1]
            A = np.block([[Af, np.zeros((2 * nf, 2))], [Bh @ Cf, Ah]])
            B = np.vstack([Bf[:, j : j + 1], Bh @ Dfj])
            C = np.hstack([Dh @ Cf, Ch])
            D = Dh @ Dfj
            Ad, Bd, Cd, Dd = discretise_linear_input(A, B, C, D, dt)
            terms = _parallel(Ad, Bd[:, 0], Cd[0], 0.0)
            direct[i, j] = Dd[0, 0]
            row.append(terms)
        sections.append(row)
    return ParallelFilter(float(fs_hz), sections, direct, rigid_sos, rigid_gain)


def _parallel(Ad: np.ndarray, bd: np.ndarray, cd: np.ndarray, dd: float = 0.0) -> list[tuple[np.ndarray, np.ndarray]]:
    """Partial fractions of cd (zI - Ad)^-1 bd as real first/second-order
    sections in z^-1 (the direct term ``dd`` is left to the caller)."""
    lam, V = np.linalg.eig(Ad)
    left = np.linalg.solve(V, bd)
    right = cd @ V
    rho = right * left
    out: list[tuple[np.ndarray, np.ndarray]] = []
    used = np.zeros(lam.size, dtype=bool)
    for i in np.argsort(-np.abs(lam.imag)):
        if used[i]:
            continue
        used[i] = True
        li, ri = lam[i], rho[i]
        if abs(li.imag) > 1e-12 * max(abs(li), 1e-300):
            # its conjugate partner
            cand = [j for j in range(lam.size) if not used[j]]
            jj = cand[int(np.argmin([abs(lam[j] - np.conj(li)) for j in cand]))]
            used[jj] = True
            bb = np.array([0.0, 2 * ri.real, -2 * (ri * np.conj(li)).real])
            aa = np.array([1.0, -2 * li.real, abs(li) ** 2])
        else:
            bb = np.array([0.0, ri.real, 0.0])
            aa = np.array([1.0, -li.real, 0.0])
        out.append((bb, aa))
    _ = dd
    return out
