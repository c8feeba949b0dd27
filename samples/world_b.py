"""World B: a second simulator family, structurally different from world A
(:mod:`samples.vehicle`), so that accuracy measured on it is not an inverse
crime of the estimator's models nor of world A.

What differs from world A (per part):

- **track**: three layers under each wheel (rail on pads, sleeper on ballast,
  ballast mass on the subgrade) instead of one moving mass; the support is
  *discrete*: sleepers every 0.6 m, each with its own ballast stiffness
  (log-normal, and some hanging sleepers), and the pad stiffness rises over a
  sleeper and falls between two (sleeper-passing modulation).  The wheel
  feels it; the optical reference does not.
- **contact**: non-linear Hertz, Q = C_H delta^1.5 per wheel, with loss of
  contact (Q = 0 when the wheel lifts), not a linearised spring.
- **primary dampers**: hydraulic with blow-off (bilinear: a high damping
  rate up to the blow-off velocity, a low one above).
- **secondary**: air springs with a surge reservoir (a Zener element: a
  spring in parallel with a spring-orifice branch), not a spring-damper.
- **vehicle**: another coach: heavier carbody with its first bending at
  another frequency, another bogie wheelbase and bogie spacing.
- **wheels**: out-of-round wheels (harmonics 1-3 of the radius), a real
  geometric input that drives the dynamics, not a line added by the DAQ.
- **DAQ**: an anti-alias low-pass (4th-order Bessel) before sampling, bridge
  cross-talk between the two wheels of a wheelset, gain drift with
  temperature, slowly drifting offsets, quantisation, a 16.7 Hz traction
  line and a line near 7.5 Hz whose frequency wanders, short per-frame
  dropouts; a speed radar with its own scale error.

The non-linear and position-dependent parts are solved by waveform
relaxation: the linear model (linearised at the static load) is simulated
exactly (first-order hold, by modes, as world A), driven by the rail inputs
and by correction forces = non-linear force - linearised force evaluated on
the previous iterate, until the correction forces stop changing.  Each
iteration is a vectorised linear simulation (no Python loop per sample);
the number of iterations and the final change go into truth.json.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, replace
from typing import Any

import numpy as np
import scipy.linalg
import scipy.signal

G_MPS2 = 9.81
SLEEPER_SPACING_M = 0.6
HANGING_FACTOR = 0.35  # ballast stiffness of a hanging sleeper (a void), relative
OVERSAMPLE = 1  # the dynamics run at this multiple of the DAQ rate (1: at the DAQ rate; the Bessel is its in-band response)
WINDOW = 1 << 14  # samples per relaxation window (bounded memory; the state carries over)

#: world B's features that can be switched off one at a time (``SimConfig.ablate``,
#: samples/ablation.py), each replaced by the simpler element named; none switched off
#: (the default) is world B as it always was, bit for bit
ABLATIONS: dict[str, str] = {
    "dampers": "blow-off primary dampers -> linear dampers at their low-speed rate (no blow-off valve)",
    "hertz": "non-linear Hertz contact with loss of contact -> the contact spring linearised at the static load",
    "support": "discrete sleepers (log-normal ballast stiffness, hanging sleepers) and the pad modulation "
    "-> continuous uniform support",
    "oor": "out-of-round wheels -> round wheels",
    "bending": "carbody first bending -> a rigid carbody",
    "reservoir": "air springs with surge reservoirs -> plain springs beside linear dampers, equal to the air "
    "spring's complex stiffness at RESERVOIR_EQUIVALENT_HZ",
    "daq": "world B's DAQ (anti-alias, cross-talk, gains, offsets, drift, noise, lines, quantisation, "
    "dropouts, speed radar, tacho wheel and reference errors) -> ideal",
}
#: parts of the "daq" switch, each off alone (the rest of the DAQ as it is), to tell which
#: part of it matters; every random draw is made as before
DAQ_PARTS: dict[str, str] = {
    "drift": "the force channels' slowly drifting offsets (offset_drift_kn) and gain temperature "
    "coefficients -> none (constant offsets and gains stay)",
    "noise": "the force channels' white noise and quantisation -> none",
    "reference": "the optical reference's noise and correlated error -> none",
    "radar": "the speed radar's scale error, noise and 20 Hz hold -> the true speed",
}
#: every name SimConfig.ablate takes
SWITCHES: dict[str, str] = ABLATIONS | DAQ_PARTS
#: where the plain spring of the "reservoir" ablation matches the air spring: about the
#: carbody's bounce (its stiffness and damping there, the Zener branch at 1 Hz)
RESERVOIR_EQUIVALENT_HZ = 1.0


def check_ablations(names) -> frozenset[str]:
    """``names`` as a frozenset, each one of :data:`SWITCHES` (else ValueError naming it)."""
    unknown = sorted(set(names) - set(SWITCHES))
    if unknown:
        raise ValueError(f"unknown world B ablation(s) {unknown}: choose from {', '.join(SWITCHES)}")
    return frozenset(names)


@dataclass(frozen=True)
class CoachB:
    """World B's vehicle and track (SI).  Values are typical of a heavy
    intercity coach on ballasted track with concrete sleepers (the structure
    of Zhai's vehicle-track model, Vehicle-Track Coupled Dynamics, 2020, with
    the load spread over about three sleepers); chosen to differ from world A
    and from every estimator default.

    Per-element values: primary per axlebox (2 per wheelset), secondary per
    air spring (2 per bogie), track per rail under one wheel.
    """

    # carbody
    m_c: float = 41700.0
    i_cy: float = 2.43e6
    h_c: float = 1.95  # CoG height above rail, m
    carbody_length: float = 24.6
    f_bend_hz: float = 10.6
    zeta_bend: float = 0.03
    # bogie frame
    m_b: float = 3080.0
    i_by: float = 2270.0
    h_b: float = 0.62
    # wheelset
    m_w: float = 1560.0
    wheel_radius: float = 0.445
    # primary, per axlebox: spring and a blow-off damper
    k_p: float = 0.87e6
    c_p_low_speed: float = 11.5e3  # below the blow-off velocity, N s/m
    c_p_high_speed: float = 1.8e3  # above it
    v_blowoff: float = 0.04  # m/s
    # secondary, per air spring: k_a in parallel with (k_r in series with the orifice c_r)
    k_a: float = 0.26e6
    k_r: float = 0.41e6
    c_r: float = 31e3
    m_r: float = 6.0  # mass of the air in the surge pipe (keeps the branch node dynamic)
    c_s: float = 4.5e3  # a small vertical damper beside the air spring
    # geometry
    bogie_semi_spacing: float = 8.55
    wheelbase_semi: float = 1.375
    b0: float = 0.7465
    # track, per rail under one wheel
    m_rail: float = 105.0
    k_pad: float = 4.1e8
    c_pad: float = 1.35e5
    m_sleeper: float = 395.0
    k_ballast: float = 1.65e8
    c_ballast: float = 1.8e5
    m_ballast: float = 960.0
    k_subgrade: float = 2.3e8
    c_subgrade: float = 1.1e5
    # discrete support
    pad_modulation: float = 0.12  # relative pad stiffness change, over vs between sleepers
    ballast_sd: float = 0.22  # log-normal sd of each sleeper's ballast stiffness
    hanging_share: float = 0.015  # share of sleepers with a void (HANGING_FACTOR of the stiffness)
    # contact
    hertz_g: float = 4.57e-8  # m/N^(2/3) at R = 1 m (Zhai)

    @property
    def static_wheel_load_n(self) -> float:
        return (self.m_c + 2 * self.m_b + 4 * self.m_w) * G_MPS2 / 8

    @property
    def hertz_c(self) -> float:
        """Q = C delta^1.5 per wheel [N/m^1.5]."""
        g = self.hertz_g * self.wheel_radius**-0.149
        return g**-1.5

    @property
    def static_compression_m(self) -> float:
        return (self.static_wheel_load_n / self.hertz_c) ** (2 / 3)

    @property
    def k_hertz(self) -> float:
        """Linearised Hertz stiffness per wheel at the static load [N/m]."""
        return 1.5 * self.hertz_c * self.static_compression_m**0.5

    @property
    def bogie_share_kg(self) -> float:
        return self.m_c / 2 + self.m_b + 2 * self.m_w

    def bending_shape(self, x_m: float) -> float:
        bl = 4.730040745
        sigma = (np.cosh(bl) - np.cos(bl)) / (np.sinh(bl) - np.sin(bl))
        b = bl / self.carbody_length
        xi = self.carbody_length / 2 + x_m
        return float(np.cosh(b * xi) + np.cos(b * xi) - sigma * (np.sinh(b * xi) + np.sin(b * xi)))

    def wheelset_positions_m(self) -> np.ndarray:
        """Wheelsets 1-4 relative to the leading bogie centre, +forward, shape (4,)."""
        a, L = self.wheelbase_semi, self.bogie_semi_spacing
        return np.array([a, -a, -2 * L + a, -2 * L - a])

    def to_dict(self) -> dict[str, float]:
        d = asdict(self)
        d["k_hertz_linearised"] = self.k_hertz
        d["static_wheel_load_n"] = self.static_wheel_load_n
        d["hertz_c"] = self.hertz_c
        return d


SOURCE_B = {
    "vehicle": "a heavy intercity coach (values typical of the class, not one published vehicle); "
    "blow-off primary dampers, air springs with surge reservoirs, carbody first bending",
    "track": "three layers per rail (rail/pad, sleeper/ballast, ballast mass/subgrade), structure "
    "after Zhai (Vehicle-Track Coupled Dynamics, 2020), load spread over ~3 sleepers; "
    "discrete sleepers at 0.6 m with log-normal ballast stiffness and hanging sleepers",
    "contact": "non-linear Hertz Q = C delta^1.5 with loss of contact, G = 4.57e-8 R^-0.149",
}


# --------------------------------------------------------------------------- the linear core


@dataclass(frozen=True)
class _Linear:
    """The linearised vertical model: M q'' + C q' + K q = F u, as state space.

    Inputs (20): rail input per wheelset (4, [m]), then correction forces
    [N]: contact (4), primary damper (4), pad (4), ballast (4).
    Outputs (16): contact compression change (4), primary relative velocity
    (4), pad deflection change (4), ballast deflection change (4).
    """

    a: np.ndarray
    b: np.ndarray
    c: np.ndarray
    d: np.ndarray
    dof: tuple[str, ...]
    static_q: np.ndarray  # static equilibrium under gravity (n_dof,)
    v_contact: np.ndarray  # (4, n_dof) compression = v q + u
    v_primary: np.ndarray  # (4, n_dof)
    v_pad: np.ndarray
    v_ballast: np.ndarray
    m_diag: np.ndarray


def linear_model(p: CoachB, ablate: frozenset[str] = frozenset()) -> _Linear:
    """Build world B's linearised symmetric (bounce/pitch) model, 26 DOF.

    ``ablate`` (:data:`ABLATIONS`): "bending" leaves the bending DOF out of the
    carbody's seats (a rigid carbody; the mode stays, uncoupled and unexcited);
    "reservoir" replaces each air spring by a plain spring and damper with the air
    spring's complex stiffness at RESERVOIR_EQUIVALENT_HZ, and hangs the surge
    pipe's air on the carbody alone (through the reservoir spring and orifice, so
    that its node stays a stable mode; 12 kg per bogie)."""
    ablate = check_ablations(ablate)
    names = ["zc", "thc", "qcb", "zb1", "thb1", "zb2", "thb2", "zr1", "zr2"]  # zr: air-spring branch nodes
    names += [f"zw{i}" for i in range(1, 5)]
    for layer in ("rail", "sleeper", "ballast"):
        names += [f"{layer}{i}" for i in range(1, 5)]
    n = len(names)
    ix = {nm: i for i, nm in enumerate(names)}
    masses = [p.m_c, p.i_cy, p.m_c, p.m_b, p.i_by, p.m_b, p.i_by, 2 * p.m_r, 2 * p.m_r]
    masses += [p.m_w] * 4 + [2 * p.m_rail] * 4 + [2 * p.m_sleeper] * 4 + [2 * p.m_ballast] * 4
    m = np.diag(masses)
    k = np.zeros((n, n))
    c = np.zeros((n, n))

    def vec(terms: dict[str, float]) -> np.ndarray:
        v = np.zeros(n)
        for nm, x in terms.items():
            v[ix[nm]] = x
        return v

    def add(v: np.ndarray, kk: float, cc: float) -> None:
        k[:] += kk * np.outer(v, v)
        c[:] += cc * np.outer(v, v)

    w_b = 2 * np.pi * p.f_bend_hz
    k[ix["qcb"], ix["qcb"]] = p.m_c * w_b**2
    c[ix["qcb"], ix["qcb"]] = 2 * p.zeta_bend * p.m_c * w_b
    L, a = p.bogie_semi_spacing, p.wheelbase_semi
    for j, xb in ((1, L), (2, -L)):
        car = vec({"zc": 1.0, "thc": xb, "qcb": 0.0 if "bending" in ablate else p.bending_shape(xb)})
        if "reservoir" in ablate:
            # K(w) = k_a + i w c_s + k_r i w tau / (1 + i w tau), tau = c_r / k_r, at one frequency
            wt = 2 * np.pi * RESERVOIR_EQUIVALENT_HZ * p.c_r / p.k_r
            k_eq = p.k_a + p.k_r * wt**2 / (1 + wt**2)
            c_eq = p.c_s + p.c_r / (1 + wt**2)
            add(car - vec({f"zb{j}": 1.0}), 2 * k_eq, 2 * c_eq)
            add(car - vec({f"zr{j}": 1.0}), 2 * p.k_r, 2 * p.c_r)
            continue
        add(car - vec({f"zb{j}": 1.0}), 2 * p.k_a, 2 * p.c_s)  # main air spring + damper
        add(car - vec({f"zr{j}": 1.0}), 2 * p.k_r, 0.0)  # reservoir branch spring
        add(vec({f"zr{j}": 1.0, f"zb{j}": -1.0}), 0.0, 2 * p.c_r)  # orifice
    c_lin = 0.5 * (p.c_p_low_speed + p.c_p_high_speed)
    v_primary = np.zeros((4, n))
    for w, (j, xw) in enumerate(((1, a), (1, -a), (2, a), (2, -a)), start=1):
        v = vec({f"zb{j}": 1.0, f"thb{j}": xw, f"zw{w}": -1.0})
        add(v, 2 * p.k_p, 2 * c_lin)
        v_primary[w - 1] = v
    kh2 = 2 * p.k_hertz
    v_contact = np.zeros((4, n))
    v_pad = np.zeros((4, n))
    v_ballast = np.zeros((4, n))
    for w in range(1, 5):
        g = vec({f"rail{w}": 1.0, f"zw{w}": -1.0})  # compression = z_rail + u - z_w
        add(g, kh2, 0.0)
        v_contact[w - 1] = g
        vp = vec({f"rail{w}": 1.0, f"sleeper{w}": -1.0})
        add(vp, 2 * p.k_pad, 2 * p.c_pad)
        v_pad[w - 1] = vp
        vb = vec({f"sleeper{w}": 1.0, f"ballast{w}": -1.0})
        add(vb, 2 * p.k_ballast, 2 * p.c_ballast)
        v_ballast[w - 1] = vb
        add(vec({f"ballast{w}": 1.0}), 2 * p.k_subgrade, 2 * p.c_subgrade)
    # inputs: rail irregularity u (compresses the contact), then correction forces
    f = np.zeros((n, 20))
    for w in range(4):
        f[:, w] = -kh2 * v_contact[w]
        f[:, 4 + w] = -v_contact[w]  # extra contact force Q pushes the wheel up, the rail down
        f[:, 8 + w] = -v_primary[w]  # extra damper force along the primary (compression +)
        f[:, 12 + w] = -v_pad[w]
        f[:, 16 + w] = -v_ballast[w]
    minv = np.linalg.inv(m)
    A = np.block([[np.zeros((n, n)), np.eye(n)], [-minv @ k, -minv @ c]])
    B = np.vstack([np.zeros_like(f), minv @ f])
    z = np.zeros((4, n))
    C = np.vstack(
        [
            np.hstack([v_contact, z]),
            np.hstack([z, v_primary]),
            np.hstack([v_pad, z]),
            np.hstack([v_ballast, z]),
        ]
    )
    D = np.zeros((16, 20))
    D[:4, :4] = np.eye(4)
    # static equilibrium under gravity (rotations and the bending mode carry no weight)
    f_g = -G_MPS2 * np.diag(m).copy()
    for i, nm in enumerate(names):
        if nm.startswith("th") or nm == "qcb":
            f_g[i] = 0.0
    q0 = np.linalg.solve(k, f_g)
    return _Linear(A, B, C, D, tuple(names), q0, v_contact, v_primary, v_pad, v_ballast, np.diag(m))


class _Modal:
    """Exact first-order-hold simulation of (A, B, C, D) by modes, one time
    window at a time with the modal state carried between windows."""

    def __init__(self, a, b, c, d, h: float) -> None:
        lam, v = scipy.linalg.eig(a)
        if np.any(lam.real >= 0):
            raise ValueError("world B model has an unstable or marginal mode")
        vinv = np.linalg.inv(v)
        keep = lam.imag >= 0
        self.lam = lam[keep]
        weight = np.where(np.abs(self.lam.imag) > 1e-9 * np.abs(self.lam), 2.0, 1.0)
        bm = (vinv @ b)[keep]
        self.bm_re, self.bm_im = np.ascontiguousarray(bm.real), np.ascontiguousarray(bm.imag)
        self.cm = (c @ v)[:, keep] * weight[None, :]
        self.d = np.asarray(d, float)
        e = np.exp(self.lam * h)
        i0 = (e - 1.0) / self.lam
        i1 = -1.0 / self.lam + (e - 1.0) / (self.lam * self.lam * h)
        self.e, self.g0, self.g1 = e, i0 - i1, i1

    def steady(self, u0: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Modal state (xi, w) at rest under the constant input u0 (n_in,)."""
        w = self.bm_re @ u0 + 1j * (self.bm_im @ u0)
        return -w / self.lam, w

    def simulate(
        self, u: np.ndarray, state: tuple[np.ndarray, np.ndarray]
    ) -> tuple[np.ndarray, tuple[np.ndarray, np.ndarray]]:
        """(n_in, m) inputs from the modal ``state`` before them -> (outputs
        (n_out, m), the state after the last sample)."""
        xi_prev, w_prev = state
        w = self.bm_re @ u + 1j * (self.bm_im @ u)  # (modes, m), two real products
        xi = np.empty_like(w)
        for j in range(self.lam.size):
            zi = np.array([self.e[j] * xi_prev[j] + self.g0[j] * w_prev[j]])
            xi[j], _ = scipy.signal.lfilter([self.g1[j], self.g0[j]], [1.0, -self.e[j]], w[j], zi=zi)
        y = self.d @ u + (self.cm.real @ xi.real - self.cm.imag @ xi.imag)
        return y, (xi[:, -1], w[:, -1])


# --------------------------------------------------------------------------- the support


def sleeper_support(
    p: CoachB, x_m: np.ndarray, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray, dict]:
    """Relative ballast stiffness k_b(x)/k_b and pad stiffness k_pad(x)/k_pad
    felt by a wheel at track positions ``x_m`` (uniform grid), shape (n,) each.

    Each sleeper has its own ballast stiffness; a wheel between sleepers
    loads about three (triangular weights over +/-1.2 sleeper spacings)."""
    dx = float(x_m[1] - x_m[0])
    x0 = float(rng.uniform(0, SLEEPER_SPACING_M))
    xs = np.arange(x_m[0] - 2 + x0, x_m[-1] + 2, SLEEPER_SPACING_M)
    factor = np.exp(p.ballast_sd * rng.standard_normal(xs.size) - 0.5 * p.ballast_sd**2)
    hanging = rng.random(xs.size) < p.hanging_share
    factor[hanging] = HANGING_FACTOR
    # triangular load spread over the neighbouring sleepers
    half = 1.2 * SLEEPER_SPACING_M
    num = np.zeros(x_m.size)
    den = np.zeros(x_m.size)
    idx = np.searchsorted(xs, x_m)
    for off in (-2, -1, 0, 1):
        j = np.clip(idx + off, 0, xs.size - 1)
        wgt = np.maximum(0.0, 1.0 - np.abs(x_m - xs[j]) / half)
        num += wgt * factor[j]
        den += wgt
    kb = num / np.maximum(den, 1e-9)
    phase = 2 * np.pi * (x_m - xs[0]) / SLEEPER_SPACING_M
    kpad = 1.0 + p.pad_modulation * np.cos(phase)
    info = {
        "sleeper_spacing_m": SLEEPER_SPACING_M,
        "first_sleeper_x_m": float(xs[0]),
        "n_sleepers": int(xs.size),
        "hanging_sleepers": int(hanging.sum()),
        "ballast_factor_sd": float(np.std(factor)),
        "grid_dx_m": dx,
    }
    return kb, kpad, info


# --------------------------------------------------------------------------- the non-linear solve


@dataclass
class VerticalResult:
    q_sum_n: np.ndarray  # (4, n) contact force sum of each wheelset (total, static included) [N]
    iterations: int  # the most any window needed
    final_change_n: float  # the largest last change of the correction forces over the windows [N]
    contact_loss_samples: list[int] = field(default_factory=list)
    blowoff_share: float = 0.0


def damper_force(p: CoachB, v: np.ndarray) -> np.ndarray:
    """Blow-off damper force of one axlebox [N] at relative velocity v [m/s]."""
    av = np.abs(v)
    lo = p.c_p_low_speed * v
    hi = np.sign(v) * (p.c_p_low_speed * p.v_blowoff + p.c_p_high_speed * (av - p.v_blowoff))
    return np.where(av <= p.v_blowoff, lo, hi)


def simulate_vertical(
    p: CoachB,
    u_rail: np.ndarray,
    kb_rel: np.ndarray,
    kpad_rel: np.ndarray,
    fs_hz: float,
    max_iter: int = 40,
    tol_n: float = 10.0,
    ablate: frozenset[str] = frozenset(),
) -> VerticalResult:
    """Contact force sums (4, n) for rail inputs u_rail (4, n) [m] (irregularity
    plus the wheel's out-of-round), the support felt by each wheelset
    kb_rel, kpad_rel (4, n), sampled at fs_hz.  Waveform relaxation (see the
    module docstring) until the correction forces change by less than tol_n.

    ``ablate`` (:data:`ABLATIONS`): "hertz" makes the contact the linearised
    spring (no correction force, no loss of contact: the force may go below zero
    here, the caller clips it); "bending" and "reservoir" go to
    :func:`linear_model`; "dampers" is ``p``'s (``c_p_high_speed = c_p_low_speed``)."""
    ablate = check_ablations(ablate)
    hertz = "hertz" not in ablate
    lin = linear_model(p, ablate)
    sim = _Modal(lin.a, lin.b, lin.c, lin.d, 1.0 / fs_hz)
    n = u_rail.shape[1]
    q0 = lin.static_q
    # static compression of the linear contact springs, and the static contact sums
    q_static_contact = 2 * p.k_hertz * (lin.v_contact @ q0)
    # the real static compression per wheel, from the non-linear law at that load
    d_stat = (q_static_contact / 2 / p.hertz_c) ** (2 / 3)
    pad0 = (lin.v_pad @ q0)[:, None]  # static deflections
    bal0 = (lin.v_ballast @ q0)[:, None]
    c_lin = 0.5 * (p.c_p_low_speed + p.c_p_high_speed)

    def corrections(y: np.ndarray, kb: np.ndarray, kp: np.ndarray) -> np.ndarray:
        comp, vrel, dpad, dbal = y[:4], y[4:8], y[8:12], y[12:16]
        # contact: the linear model's force is Q_s + 2 k_h comp; the real one 2 C (d_stat + comp)^1.5
        q_lin = q_static_contact[:, None] + 2 * p.k_hertz * comp
        q_nl = 2 * p.hertz_c * np.maximum(d_stat[:, None] + comp, 0.0) ** 1.5 if hertz else q_lin
        c_damp = 2 * (damper_force(p, vrel) - c_lin * vrel)
        # position-dependent stiffness: (k(x) - k) times the total deflection
        c_pad = 2 * p.k_pad * (kp - 1.0) * (pad0 + dpad)
        c_bal = 2 * p.k_ballast * (kb - 1.0) * (bal0 + dbal)
        return np.vstack([q_nl - q_lin, c_damp, c_pad, c_bal])

    q_sum = np.empty((4, n))
    loss = np.zeros(4, dtype=np.int64)
    blow = 0
    iters: list[int] = []
    worst = 0.0
    state = None
    corr_prev = np.zeros(16)
    for s0 in range(0, n, WINDOW):
        sl = slice(s0, min(s0 + WINDOW, n))
        m = sl.stop - sl.start
        corr = np.repeat(corr_prev[:, None], m, axis=1)  # start from the last converged value
        if state is None:  # start at rest on the initial support: the static fixed point
            c0 = np.zeros(16)
            for _ in range(max_iter):
                state = sim.steady(np.concatenate([u_rail[:, 0], c0]))
                y0, _ = sim.simulate(np.concatenate([u_rail[:, 0], c0])[:, None], state)
                c_new = corrections(y0, kb_rel[:, :1], kpad_rel[:, :1])[:, 0]
                done = float(np.max(np.abs(c_new - c0))) < 1e-3 * tol_n
                c0 = c_new
                if done:
                    break
            state = sim.steady(np.concatenate([u_rail[:, 0], c0]))
            corr = np.repeat(c0[:, None], m, axis=1)
        change = np.inf
        it = 0
        for it in range(1, max_iter + 1):  # noqa: B007
            y, out_state = sim.simulate(np.vstack([u_rail[:, sl], corr]), state)
            new = corrections(y, kb_rel[:, sl], kpad_rel[:, sl])
            change = float(np.max(np.abs(new - corr)))
            corr = new
            if change < tol_n:
                break
        y, state = sim.simulate(np.vstack([u_rail[:, sl], corr]), state)
        comp = y[:4]
        if hertz:
            q_sum[:, sl] = 2 * p.hertz_c * np.maximum(d_stat[:, None] + comp, 0.0) ** 1.5
        else:
            q_sum[:, sl] = q_static_contact[:, None] + 2 * p.k_hertz * comp
        loss += np.count_nonzero(d_stat[:, None] + comp <= 0, axis=1)
        blow += int(np.count_nonzero(np.abs(y[4:8]) > p.v_blowoff))
        iters.append(it)
        worst = max(worst, change)
        corr_prev = corr[:, -1]
    return VerticalResult(q_sum, max(iters), worst, loss.tolist(), blow / (4 * n))


# --------------------------------------------------------------------------- wheels and DAQ


def wheel_out_of_round(rng: np.random.Generator) -> list[dict]:
    """Radius deviation harmonics 1-3 of each of the 8 wheels [mm, rad]."""
    out = []
    for _ in range(8):
        out.append(
            {
                "amp_mm": [
                    round(float(rng.uniform(0.02, 0.08)), 4),
                    round(float(rng.uniform(0.01, 0.05)), 4),
                    round(float(rng.uniform(0.005, 0.03)), 4),
                ],
                "phase_rad": [round(float(rng.uniform(0, 2 * np.pi)), 4) for _ in range(3)],
            }
        )
    return out


def oor_radius_m(wheel: dict, theta: np.ndarray) -> np.ndarray:
    r = np.zeros_like(theta)
    for h, (a, ph) in enumerate(zip(wheel["amp_mm"], wheel["phase_rad"], strict=True), start=1):
        r += a * 1e-3 * np.cos(h * theta + ph)
    return r


@dataclass
class DaqB:
    """World B's DAQ error parameters (all written to truth.json)."""

    enabled: bool
    gain: dict[str, float] = field(default_factory=dict)
    gain_tempco_per_c: dict[str, float] = field(default_factory=dict)
    offset_kn: dict[str, float] = field(default_factory=dict)
    offset_drift_kn: float = 0.0
    crosstalk: float = 0.0
    noise_kn: float = 0.0
    quantum_kn: float = 0.0
    line_traction_hz: float = 16.7
    line_traction_kn: float = 0.0
    line_wander_hz: float = 7.5
    line_wander_span_hz: float = 0.0
    line_wander_kn: float = 0.0
    antialias_hz: float = 0.0
    dropouts_s: list[tuple[float, float]] = field(default_factory=list)
    speed_scale_error: float = 0.0
    speed_noise_kmh: float = 0.0
    wheel_diameter_error: float = 0.0
    gnss_noise_m: float = 0.0
    gnss_bias_m: float = 0.0
    reference_noise_mm: float = 0.0
    reference_error_mm: float = 0.0
    reference_error_correlation_m: float = 4.0

    def to_dict(self) -> dict:
        d = asdict(self)
        d["dropouts_s"] = [list(x) for x in self.dropouts_s]
        d["model"] = (
            "world B DAQ: 4th-order Bessel anti-alias at antialias_hz before sampling; "
            "Q_meas = g (1 + tempco (T - 18)) (Q + crosstalk Q_other_wheel) + offset + drift + noise + lines, "
            "quantised; dropouts on all four channels; speed radar with a scale error"
        )
        return d


def draw_daq(enabled: bool, duration_s: float, length_km: float, rng: np.random.Generator, channels) -> DaqB:
    if not enabled:
        return DaqB(False, {c: 1.0 for c in channels}, {c: 0.0 for c in channels}, {c: 0.0 for c in channels})
    drops = []
    for _ in range(int(rng.poisson(3.0 * length_km))):
        t0 = float(rng.uniform(0.02 * duration_s, 0.98 * duration_s))
        drops.append((round(t0, 4), round(t0 + float(rng.uniform(0.002, 0.09)), 4)))
    return DaqB(
        True,
        gain={c: round(float(1.0 + np.clip(rng.normal(0, 0.02), -0.05, 0.05)), 5) for c in channels},
        gain_tempco_per_c={c: round(float(rng.normal(0, 4e-4)), 6) for c in channels},
        offset_kn={c: round(float(rng.uniform(-2.5, 2.5)), 4) for c in channels},
        offset_drift_kn=0.8,
        crosstalk=0.015,
        noise_kn=0.45,
        quantum_kn=0.02,
        line_traction_hz=16.7,
        line_traction_kn=0.35,
        line_wander_hz=round(float(rng.uniform(7.2, 7.8)), 3),
        line_wander_span_hz=0.3,
        line_wander_kn=0.6,
        antialias_hz=200.0,
        dropouts_s=sorted(drops),
        speed_scale_error=round(float(rng.uniform(-0.01, 0.01)), 5),
        speed_noise_kmh=0.3,
        wheel_diameter_error=-0.0045,
        gnss_noise_m=2.0,
        gnss_bias_m=1.5,
        reference_noise_mm=0.08,
        reference_error_mm=0.2,
        reference_error_correlation_m=4.0,
    )


def _slow(n: int, fs: float, corner_hz: float, rng: np.random.Generator) -> np.ndarray:
    if n < 10:
        return np.zeros(n)
    sos = scipy.signal.butter(1, corner_hz, fs=fs, output="sos")
    lead = int(5 / corner_hz * fs)
    x = scipy.signal.sosfilt(sos, rng.standard_normal(n + lead))[lead:]
    return x / max(float(np.std(x)), 1e-12)


def measure_forces(
    true_hi_n: dict[str, np.ndarray],
    fs_hi: float,
    daq: DaqB,
    temp_c: np.ndarray,
    t_s: np.ndarray,
    rng: np.random.Generator,
) -> dict[str, np.ndarray]:
    """Measured forces [kN] at the DAQ rate from true forces [N] at fs_hi."""
    names = list(true_hi_n)
    if not daq.enabled:
        return {k: v[::OVERSAMPLE] / 1e3 for k, v in true_hi_n.items()}
    # bridge cross-talk between the two wheels of one wheelset, then the anti-alias filter
    pair = {"Q_fR": "Q_fL", "Q_fL": "Q_fR", "Q_rR": "Q_rL", "Q_rL": "Q_rR"}
    z, p_, k = scipy.signal.bessel(4, daq.antialias_hz, fs=fs_hi, output="zpk", norm="mag")
    sos = scipy.signal.zpk2sos(z, p_, k)
    n = t_s.size
    fs = fs_hi / OVERSAMPLE
    # lines: a fixed 16.7 Hz traction line and a wandering ~7.5 Hz one (its frequency drifts slowly)
    f_inst = daq.line_wander_hz + daq.line_wander_span_hz * _slow(n, fs, 0.01, rng)
    phase = 2 * np.pi * np.cumsum(f_inst) / fs
    amp = daq.line_wander_kn * np.sqrt(2) * (1 + 0.3 * _slow(n, fs, 0.05, rng))
    wander = amp * np.sin(phase)
    trac = (
        daq.line_traction_kn
        * np.sqrt(2)
        * np.sin(2 * np.pi * daq.line_traction_hz * t_s + rng.uniform(0, 6.3))
    )
    out = {}
    for name in names:
        q = true_hi_n[name] + daq.crosstalk * true_hi_n[pair[name]]
        q = scipy.signal.sosfilt(sos, q - q[0]) + q[0]
        q = q[::OVERSAMPLE][:n] / 1e3
        g = daq.gain[name] * (1 + daq.gain_tempco_per_c[name] * (temp_c - 18.0))
        cpl = float(rng.uniform(0.7, 1.3))
        meas = (
            g * q
            + daq.offset_kn[name]
            + daq.offset_drift_kn * _slow(n, fs, 0.002, rng)
            + daq.noise_kn * rng.standard_normal(n)
            + cpl * wander
            + float(rng.uniform(0.5, 1.5)) * trac
        )
        out[name] = np.round(meas / daq.quantum_kn) * daq.quantum_kn
    return out


# --------------------------------------------------------------------------- one run's forces


def roll_stand_in(p: CoachB):
    """World A's linear roll model with world B's values (the antisymmetric part
    moves the left/right split only; the sums the estimator uses do not see it)."""
    from samples.vehicle import CoachParams

    k_track = 1.0 / (1.0 / p.k_pad + 1.0 / p.k_ballast + 1.0 / p.k_subgrade)
    return CoachParams(
        m_c=p.m_c,
        i_cy=p.i_cy,
        i_cx=61500.0,
        h_c=p.h_c,
        carbody_length=p.carbody_length,
        f_bend_hz=p.f_bend_hz,
        m_b=p.m_b,
        i_bx=2050.0,
        h_b=p.h_b,
        m_w=p.m_w,
        i_wx=1180.0,
        wheel_radius=p.wheel_radius,
        k_p=p.k_p,
        c_p=p.c_p_low_speed,
        k_s=p.k_a + p.k_r,
        c_s=p.c_s + 15e3,
        k_arb=1.15e6,
        bogie_semi_spacing=p.bogie_semi_spacing,
        wheelbase_semi=p.wheelbase_semi,
        b0=p.b0,
        m_t=p.m_rail + p.m_sleeper,
        k_t=k_track,
        c_t=p.c_pad,
        hertz_g=p.hertz_g,
    )


@dataclass
class WorldForces:
    true_n: dict[str, np.ndarray]  # (n,) each, at the DAQ rate
    forces_kn: dict[str, np.ndarray]  # measured, NaN in dropouts
    v_kmh: np.ndarray
    errors: Any  # the world's DAQ errors (DaqB here, world C's DaqC there)
    vehicle: dict
    support: dict


def synthesise_forces(
    config,
    rail,
    curves: list,
    t_s: np.ndarray,
    v_mps: np.ndarray,
    s_in: np.ndarray,
    xw_rel: np.ndarray,
    n_lead: int,
    fs_hz: float,
    rng: dict[str, np.random.Generator],
    temp_c: np.ndarray,
    channels: tuple[str, ...],
) -> WorldForces:
    """World B's true and measured forces of the leading bogie for one run.

    ``s_in``: TG-point distance at the DAQ rate including ``n_lead`` lead-in
    samples; ``xw_rel``: wheelset positions relative to the TG point.
    ``config.ablate``: the features switched off (:data:`ABLATIONS`; none: world B
    as it always was).  Each random stream is drawn as before whatever is switched
    off, so that a switch changes its feature only."""
    from samples import profile as prof
    from samples.vehicle import ModalFOH, roll_model

    ablate = check_ablations(getattr(config, "ablate", ()))
    p = CoachB()
    if "dampers" in ablate:
        p = replace(p, c_p_high_speed=p.c_p_low_speed)
    n = t_s.size
    x = rail.x_m
    xw_in = s_in[None, :] + xw_rel[:, None]  # (4, n_lead + n)
    err = draw_daq(config.noise, float(t_s[-1]), config.length_km, rng["daq_b"], channels)
    if "daq" in ablate:
        err = draw_daq(False, float(t_s[-1]), config.length_km, rng["daq_b"], channels)
    elif err.enabled and ablate & set(DAQ_PARTS):  # zero sizes: the same draws, without that part
        if "drift" in ablate:
            err = replace(err, offset_drift_kn=0.0, gain_tempco_per_c={c: 0.0 for c in channels})
        if "noise" in ablate:
            err = replace(err, noise_kn=0.0, quantum_kn=1e-9)
        if "reference" in ablate:
            err = replace(err, reference_noise_mm=0.0, reference_error_mm=0.0)
        if "radar" in ablate:
            err = replace(err, speed_scale_error=0.0, speed_noise_kmh=0.0)
    d_true = config.wheel_diameter_nominal_m * (1.0 + err.wheel_diameter_error)
    # out-of-round wheels: the radius deviation lifts the wheel like a bump in the rail
    wheels = wheel_out_of_round(rng["oor"])
    u = np.vstack([np.interp(xw_in[i], x, rail.mean_m) for i in range(4)])
    for w in range(4):
        if "oor" in ablate:  # drawn all the same (above): the other streams do not move
            break
        theta = (xw_in[w] - xw_in[w, 0]) / (d_true / 2)
        u[w] += 0.5 * (oor_radius_m(wheels[2 * w], theta) + oor_radius_m(wheels[2 * w + 1], theta))
    kb, kpad, support = sleeper_support(p, x, rng["sleepers"])
    if "support" in ablate:
        kb, kpad = np.ones_like(kb), np.ones_like(kpad)
        support = {
            "enabled": False,
            "model": "continuous uniform support (ablated: " + ABLATIONS["support"] + ")",
        }
    kbw = np.vstack([np.interp(xw_in[i], x, kb) for i in range(4)])
    kpw = np.vstack([np.interp(xw_in[i], x, kpad) for i in range(4)])
    vert = simulate_vertical(p, u, kbw, kpw, fs_hz * OVERSAMPLE, ablate=ablate)
    q_sum = vert.q_sum_n[:2, n_lead:]
    # the antisymmetric part (left/right split), linear
    ps = roll_stand_in(p)
    cross = (rail.left_m - rail.right_m) / (2 * p.b0)
    u_roll = np.vstack([np.interp(xw_in[i], x, cross) for i in range(4)])
    a, b, c, d = roll_model(ps).state_space()
    dq = ModalFOH.from_state_space(a, b, c[:2], d[:2], 1.0 / fs_hz).simulate(u_roll)[:, n_lead:]
    if curves:
        cog = (p.m_c / 2 * p.h_c + p.m_b * p.h_b + 2 * p.m_w * p.wheel_radius) / p.bogie_share_kg
        for i in range(2):
            kappa, cant = prof.curvature_and_cant(xw_in[i, n_lead:], curves)
            a_nc = v_mps**2 * np.abs(kappa) - G_MPS2 * cant / (2 * p.b0)
            dq[i] += -np.sign(kappa) * p.bogie_share_kg * a_nc * cog / (4 * p.b0)
    true_n = {
        "Q_fR": np.maximum(q_sum[0] / 2 - dq[0], 0.0),
        "Q_fL": np.maximum(q_sum[0] / 2 + dq[0], 0.0),
        "Q_rR": np.maximum(q_sum[1] / 2 - dq[1], 0.0),
        "Q_rL": np.maximum(q_sum[1] / 2 + dq[1], 0.0),
    }
    r = rng["daq_b"]
    forces_kn = measure_forces(true_n, fs_hz * OVERSAMPLE, err, temp_c, t_s, r)
    if err.enabled:
        for t0, t1 in err.dropouts_s:
            i0, i1 = np.searchsorted(t_s, [t0, t1])
            for q in forces_kn.values():
                q[i0:i1] = np.nan
    # speed radar: a scale error, noise, updated at 20 Hz and held
    v_kmh = v_mps * 3.6
    if err.enabled and "radar" not in ablate:
        held = np.floor(t_s * 20.0) / 20.0
        v_meas = np.interp(held, t_s, v_kmh) * (1.0 + err.speed_scale_error)
        v_kmh = np.maximum(v_meas + err.speed_noise_kmh * r.standard_normal(n), 0.0)
        v_kmh[v_mps == 0.0] = 0.0
    lin = linear_model(p, ablate)
    vehicle = {
        "world": "b",
        "parameters": p.to_dict(),
        "source": SOURCE_B,
        "vertical_dof": list(lin.dof),
        "vertical_modes_hz": sorted(
            round(float(abs(z)) / (2 * np.pi), 3) for z in np.linalg.eigvals(lin.a) if z.imag >= 0
        ),
        "wheelset_x_m_rel_leading_bogie": p.wheelset_positions_m().tolist(),
        "wheelset_x_m_rel_tg_point": xw_rel.tolist(),
        "instrumented": "leading bogie: Q_f* = wheelset 1 (front), Q_r* = wheelset 2 (rear)",
        "static_wheel_load_n": p.static_wheel_load_n,
        "wheel_out_of_round": wheels,
        "relaxation": {
            "iterations_max": vert.iterations,
            "final_change_n": vert.final_change_n,
            "window_samples": WINDOW,
        },
        "contact_loss_samples": dict(
            zip(("ws1", "ws2", "ws3", "ws4"), vert.contact_loss_samples, strict=True)
        ),
        "blowoff_share": vert.blowoff_share,
        "true_force_range_kn": {
            k: [round(float(q.min()) / 1e3, 3), round(float(q.max()) / 1e3, 3)] for k, q in true_n.items()
        },
        "discretisation": "exact first-order hold by modes; non-linear parts by waveform relaxation",
    }
    if ablate:  # only when used, so that the default's truth.json stays byte for byte
        vehicle["ablated"] = {k: SWITCHES[k] for k in sorted(ablate)}
        if "oor" in ablate:
            vehicle["wheel_out_of_round"] = "round wheels (ablated)"
    return WorldForces(true_n, forces_kn, v_kmh, err, vehicle, support)
