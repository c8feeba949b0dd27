"""The simulator's vehicle-track model: a 4-axle passenger coach on a
moving-mass track, vertical (bounce/pitch) and roll, linear.

Because the coach is left/right symmetric and linear, its vertical motion
splits exactly into a *symmetric* part driven by the mean rail profile
(z_L + z_R)/2 and an *antisymmetric* (roll) part driven by the cross-level
(z_L - z_R).  Wheel loads are then Q_L,R = Q_sum/2 +/- dQ.  Each part is a
linear time-invariant system in time with one rail input per wheelset; the
inputs differ only because every wheelset sees the rail at its own position.

Symmetric model, 15 DOF: carbody bounce + pitch + first bending, 2 bogie frames bounce +
pitch, 4 wheelsets bounce, 4 moving track masses bounce (one under each
wheelset, on its own spring-damper to ground).  Antisymmetric model, 11
DOF: carbody roll, 2 bogie rolls, 4 wheelset rolls, 4 track-mass rolls.
A linearised Hertz spring per wheel couples wheel and track; the rail
irregularity enters through the contact spring's compression.

Simulation is exact for inputs linear between samples (first-order hold):
the system is diagonalised, each complex mode is discretised in closed
form and run as a first-order IIR filter with scipy.signal.lfilter.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
import scipy.linalg
import scipy.signal

G_MPS2 = 9.81


@dataclass(frozen=True)
class CoachParams:
    """Passenger coach and track parameters (SI).

    Vehicle: the Manchester Benchmarks passenger coach, vehicle 1
    (S. Iwnicki, "Manchester benchmarks for rail vehicle simulation",
    Vehicle System Dynamics 30(3-4), 1998, 295-313; Iwnicki (ed.), The
    Manchester Benchmarks for Rail Vehicle Simulation, Swets & Zeitlinger
    1999).  Per-element values as published (primary per axlebox, secondary
    per bogie side).  Contact: linearised Hertz spring with the coefficient
    G = 4.57 R^-0.149 1e-8 m/N^(2/3) (Zhai, Vehicle-Track Coupled Dynamics,
    2020) at the static wheel load.  Track: a single moving mass per wheel
    with effective rail + sleeper mass and pad-ballast stiffness reduced
    from Zhai's ballasted-track data (pad 65 MN/m, ballast 137.75 MN/m,
    sleeper 251 kg at 0.6 m, spread over about three sleepers); damping set
    so that the wheelset-on-track (P2) mode has about 35 % damping, the
    heavily damped full-track resonance of measured track receptances
    (Knothe & Grassie, Vehicle System Dynamics 22, 1993).
    """

    # carbody
    m_c: float = 32000.0  # kg
    i_cy: float = 1.97e6  # pitch inertia, kg m^2
    i_cx: float = 56800.0  # roll inertia, kg m^2
    h_c: float = 1.8  # CoG height above rail, m
    # first vertical bending mode of the carbody (free-free beam)
    carbody_length: float = 26.0  # m
    f_bend_hz: float = 8.8
    zeta_bend: float = 0.02
    # bogie frame (each)
    m_b: float = 2615.0
    i_by: float = 1476.0
    i_bx: float = 1722.0
    h_b: float = 0.6
    # wheelset (each)
    m_w: float = 1813.0
    i_wx: float = 1120.0
    wheel_radius: float = 0.46  # nominal rolling radius, m
    # primary suspension, per axlebox (2 per wheelset)
    k_p: float = 1.22e6  # N/m
    c_p: float = 4.0e3  # N s/m
    d_p: float = 1.0  # lateral semi-spacing, m
    # secondary suspension, per bogie side (2 per bogie)
    k_s: float = 430e3
    c_s: float = 20e3
    d_s: float = 1.0
    k_arb: float = 940e3  # anti-roll bar per bogie, N m/rad
    # geometry
    bogie_semi_spacing: float = 9.5  # m (bogie centres 19 m apart)
    wheelbase_semi: float = 1.28  # m (bogie wheelbase 2.56 m)
    b0: float = 0.75  # lateral semi-distance of the contact points, m
    # track, per rail under one wheel
    m_t: float = 230.0  # kg
    k_t: float = 90e6  # N/m
    c_t: float = 220e3  # N s/m: about 35 % damping of the P2 mode
    # contact
    hertz_g: float = 4.57e-8  # Hertz coefficient at R = 1 m, m/N^(2/3)

    @property
    def static_wheel_load_n(self) -> float:
        """Weight share per wheel of the symmetric coach [N]."""
        return (self.m_c + 2 * self.m_b + 4 * self.m_w) * G_MPS2 / 8

    @property
    def k_hertz(self) -> float:
        """Linearised Hertz stiffness per wheel at the static load [N/m]."""
        g = self.hertz_g * self.wheel_radius**-0.149
        return 1.5 * self.static_wheel_load_n ** (1 / 3) / g

    @property
    def bogie_share_kg(self) -> float:
        """Mass carried by one bogie's wheels: half carbody + bogie + 2 wheelsets."""
        return self.m_c / 2 + self.m_b + 2 * self.m_w

    @property
    def cog_height_m(self) -> float:
        """Height of the centre of gravity of the bogie share, for load transfer."""
        return (
            self.m_c / 2 * self.h_c + self.m_b * self.h_b + 2 * self.m_w * self.wheel_radius
        ) / self.bogie_share_kg

    def bending_shape(self, x_m: float) -> float:
        """First free-free bending mode of the carbody at x_m from its centre,
        normalised to unit mean square (so its modal mass is m_c)."""
        bl = 4.730040745
        sigma = (np.cosh(bl) - np.cos(bl)) / (np.sinh(bl) - np.sin(bl))
        b = bl / self.carbody_length
        xi = self.carbody_length / 2 + x_m
        return float(np.cosh(b * xi) + np.cos(b * xi) - sigma * (np.sinh(b * xi) + np.sin(b * xi)))

    def wheelset_positions_m(self) -> np.ndarray:
        """Longitudinal positions of wheelsets 1-4 relative to the leading bogie
        centre, +forward, shape (4,)."""
        a, L = self.wheelbase_semi, self.bogie_semi_spacing
        return np.array([a, -a, -2 * L + a, -2 * L - a])

    def to_dict(self) -> dict[str, float]:
        d = asdict(self)
        d["k_hertz_linearised"] = self.k_hertz
        d["static_wheel_load_n"] = self.static_wheel_load_n
        return d


SOURCE = {
    "vehicle": (
        "Manchester Benchmarks passenger coach (vehicle 1): S. Iwnicki, 'Manchester "
        "benchmarks for rail vehicle simulation', Vehicle System Dynamics 30(3-4):295-313, 1998"
    ),
    "contact": (
        "linearised Hertz, G = 4.57e-8 R^-0.149 m/N^(2/3) (Zhai, Vehicle-Track Coupled Dynamics, 2020)"
    ),
    "track": (
        "single moving mass per wheel; effective values reduced from Zhai's ballasted track "
        "(pad 65 MN/m, ballast 137.75 MN/m, sleeper 251 kg @ 0.6 m); damping for ~35 % damping "
        "of the P2 mode (Knothe & Grassie 1993) - derived, not published as such"
    ),
}


@dataclass(frozen=True)
class SecondOrderModel:
    """M q'' + C q' + K q = F u(t), rail inputs u (one per wheelset).

    Outputs ``Q_dyn = Hq q + Hu u`` are the dynamic contact forces (or the
    left/right difference dQ for the roll model) of each wheelset [N].
    """

    m: np.ndarray  # (n, n)
    c: np.ndarray
    k: np.ndarray
    f: np.ndarray  # (n, n_in)
    hq: np.ndarray  # (n_out, n)
    hu: np.ndarray  # (n_out, n_in)
    dof_names: tuple[str, ...]

    def state_space(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(A, B, C, D) with state [q, q']."""
        n = self.m.shape[0]
        minv = np.linalg.inv(self.m)
        a = np.block([[np.zeros((n, n)), np.eye(n)], [-minv @ self.k, -minv @ self.c]])
        b = np.vstack([np.zeros_like(self.f), minv @ self.f])
        c = np.hstack([self.hq, np.zeros_like(self.hq)])
        return a, b, c, self.hu


def _spring(mat: np.ndarray, value: float, a: np.ndarray) -> None:
    mat += value * np.outer(a, a)


def vertical_model(p: CoachParams) -> SecondOrderModel:
    """Symmetric (bounce/pitch) model, 15 DOF, per wheelset *pair of wheels*.

    DOF: zc, thc, qcb (carbody first bending, modal), zb1, thb1, zb2, thb2,
    zw1..4, zt1..4 (up +, pitch nose-up +).
    Input u_i: mean rail irregularity under wheelset i [m]. Output: the
    dynamic sum Q_L + Q_R of wheelset i [N].
    """
    names = (
        "zc",
        "thc",
        "qcb",
        "zb1",
        "thb1",
        "zb2",
        "thb2",
        "zw1",
        "zw2",
        "zw3",
        "zw4",
        "zt1",
        "zt2",
        "zt3",
        "zt4",
    )
    n = len(names)
    idx = {nm: i for i, nm in enumerate(names)}
    m = np.diag([p.m_c, p.i_cy, p.m_c, p.m_b, p.i_by, p.m_b, p.i_by, *([p.m_w] * 4), *([2 * p.m_t] * 4)])
    k = np.zeros((n, n))
    c = np.zeros((n, n))
    L, a = p.bogie_semi_spacing, p.wheelbase_semi
    w_b = 2 * np.pi * p.f_bend_hz
    k[idx["qcb"], idx["qcb"]] = p.m_c * w_b**2
    c[idx["qcb"], idx["qcb"]] = 2 * p.zeta_bend * p.m_c * w_b
    # secondary: carbody point at +/-L to bogie centre (2 sides)
    for j, xb in ((1, L), (2, -L)):
        v = np.zeros(n)
        v[idx["zc"]], v[idx["thc"]], v[idx["qcb"]] = 1.0, xb, p.bending_shape(xb)
        v[idx[f"zb{j}"]] = -1.0
        _spring(k, 2 * p.k_s, v)
        _spring(c, 2 * p.c_s, v)
    # primary: bogie point at +/-a to wheelset (2 axleboxes)
    for w, (j, xw) in enumerate(((1, a), (1, -a), (2, a), (2, -a)), start=1):
        v = np.zeros(n)
        v[idx[f"zb{j}"]], v[idx[f"thb{j}"]] = 1.0, xw
        v[idx[f"zw{w}"]] = -1.0
        _spring(k, 2 * p.k_p, v)
        _spring(c, 2 * p.c_p, v)
    # track to ground and contact
    kh2 = 2 * p.k_hertz
    f = np.zeros((n, 4))
    hq = np.zeros((4, n))
    hu = np.zeros((4, 4))
    for w in range(1, 5):
        v = np.zeros(n)
        v[idx[f"zt{w}"]] = 1.0
        _spring(k, 2 * p.k_t, v)
        _spring(c, 2 * p.c_t, v)
        # contact compression delta = zt + u - zw ; energy kh/2 delta^2
        g = np.zeros(n)
        g[idx[f"zt{w}"]], g[idx[f"zw{w}"]] = 1.0, -1.0
        _spring(k, kh2, g)
        f[:, w - 1] = -kh2 * g
        hq[w - 1] = kh2 * g
        hu[w - 1, w - 1] = kh2
    return SecondOrderModel(m, c, k, f, hq, hu, names)


def roll_model(p: CoachParams) -> SecondOrderModel:
    """Antisymmetric (roll) model, 11 DOF, left side up = +.

    DOF: phc, phb1, phb2, phw1..4, pht1..4.  Input u_i: cross-level *angle*
    (z_L - z_R) / (2 b0) under wheelset i [rad].  Output: dQ of wheelset i,
    with Q_L = Q_sum/2 + dQ and Q_R = Q_sum/2 - dQ [N].
    """
    names = ("phc", "phb1", "phb2", "phw1", "phw2", "phw3", "phw4", "pht1", "pht2", "pht3", "pht4")
    n = len(names)
    idx = {nm: i for i, nm in enumerate(names)}
    b0 = p.b0
    m = np.diag([p.i_cx, p.i_bx, p.i_bx, *([p.i_wx] * 4), *([2 * p.m_t * b0**2] * 4)])
    k = np.zeros((n, n))
    c = np.zeros((n, n))
    for j in (1, 2):
        v = np.zeros(n)
        v[idx["phc"]], v[idx[f"phb{j}"]] = 1.0, -1.0
        _spring(k, 2 * p.k_s * p.d_s**2 + p.k_arb, v)
        _spring(c, 2 * p.c_s * p.d_s**2, v)
    for w, j in enumerate((1, 1, 2, 2), start=1):
        v = np.zeros(n)
        v[idx[f"phb{j}"]], v[idx[f"phw{w}"]] = 1.0, -1.0
        _spring(k, 2 * p.k_p * p.d_p**2, v)
        _spring(c, 2 * p.c_p * p.d_p**2, v)
    kh = p.k_hertz
    f = np.zeros((n, 4))
    hq = np.zeros((4, n))
    hu = np.zeros((4, 4))
    for w in range(1, 5):
        v = np.zeros(n)
        v[idx[f"pht{w}"]] = 1.0
        _spring(k, 2 * p.k_t * b0**2, v)
        _spring(c, 2 * p.c_t * b0**2, v)
        g = np.zeros(n)
        g[idx[f"pht{w}"]], g[idx[f"phw{w}"]] = 1.0, -1.0
        # two wheels at +/- b0: torque stiffness 2 kh b0^2 on (pht + u - phw)
        _spring(k, 2 * kh * b0**2, g)
        f[:, w - 1] = -2 * kh * b0**2 * g
        # dQ = kh b0 (pht + u - phw)
        hq[w - 1] = kh * b0 * g
        hu[w - 1, w - 1] = kh * b0
    return SecondOrderModel(m, c, k, f, hq, hu, names)


def static_contact_forces(p: CoachParams) -> np.ndarray:
    """Static sum Q_L + Q_R of each wheelset under gravity [N], shape (4,),
    from the static equilibrium K q = f_gravity of the vertical model."""
    model = vertical_model(p)
    f_g = -G_MPS2 * np.diag(model.m).copy()
    # rotational DOFs carry no weight (pitch inertias are on the diagonal too),
    # nor does the bending mode (its shape has zero mean)
    for i, nm in enumerate(model.dof_names):
        if nm.startswith("th") or nm == "qcb":
            f_g[i] = 0.0
    q = np.linalg.solve(model.k, f_g)
    return model.hq @ q


@dataclass(frozen=True)
class ModalFOH:
    """Exact first-order-hold discretisation of (A, B, C, D) at step h, by modes.

    For each eigenvalue lam of A (one per conjugate pair) the modal state
    xi obeys xi' = lam xi + w(t), w = (V^-1 B) u; with u linear between
    samples, xi[k+1] = E xi[k] + g0 w[k] + g1 w[k+1] exactly, which is a
    first-order IIR filter run by lfilter.
    """

    lam: np.ndarray  # (n_modes,) complex, one per conjugate pair or real mode
    weight: np.ndarray  # (n_modes,) 2 for a conjugate pair, 1 for a real mode
    bm: np.ndarray  # (n_modes, n_in) modal input matrix
    cm: np.ndarray  # (n_out, n_modes) modal output matrix
    d: np.ndarray  # (n_out, n_in)
    h: float

    @classmethod
    def from_state_space(cls, a, b, c, d, h: float) -> ModalFOH:
        lam, v = scipy.linalg.eig(a)
        if np.any(lam.real >= 0):
            raise ValueError("model has an unstable or marginal mode; the track springs should ground it")
        vinv = np.linalg.inv(v)
        keep = lam.imag >= 0
        # real modes: imag == 0 exactly; pairs: keep the upper one, count twice
        lam_k = lam[keep]
        weight = np.where(np.abs(lam_k.imag) > 1e-9 * np.abs(lam_k), 2.0, 1.0)
        return cls(lam_k, weight, (vinv @ b)[keep], (c @ v)[:, keep], np.asarray(d, float), h)

    def simulate(self, u: np.ndarray) -> np.ndarray:
        """Outputs y for inputs u, shape (n_in, n) -> (n_out, n), starting at
        the steady state for the initial input u[:, 0].

        Examples
        --------
        >>> a = np.array([[0.0, 1.0], [-100.0, -2.0]]); b = np.array([[0.0], [100.0]])
        >>> sys = ModalFOH.from_state_space(a, b, np.array([[1.0, 0.0]]), np.zeros((1, 1)), 1e-3)
        >>> y = sys.simulate(np.ones((1, 5)))
        >>> bool(np.allclose(y, 1.0))
        True
        """
        u = np.asarray(u, dtype=float)
        y = self.d @ u
        h = self.h
        for j, lam in enumerate(self.lam):
            e = np.exp(lam * h)
            i0 = (e - 1.0) / lam
            i1 = -1.0 / lam + (e - 1.0) / (lam * lam * h)
            g0, g1 = i0 - i1, i1
            w = self.bm[j] @ u  # (n,) complex
            xi0 = -w[0] / lam  # steady state for constant w[0]
            # xi[n] = e xi[n-1] + g1 w[n] + g0 w[n-1]; zi chosen so xi[0] = xi0
            zi = np.array([xi0 - g1 * w[0]])
            xi, _ = scipy.signal.lfilter(np.array([g1, g0]), np.array([1.0, -e]), w, zi=zi * 1.0)
            # lfilter's zi is the state *after* sample -1: y[0] = g1 w[0] + zi
            y += self.weight[j] * np.real(np.outer(self.cm[:, j], xi))
        return y
