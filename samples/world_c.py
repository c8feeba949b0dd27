"""World C: a third simulator family, used only as a held-out check (issue
#11): nothing in the estimator is chosen or tuned on it; it is only measured.

What differs from world A (:mod:`samples.vehicle`) and world B
(:mod:`samples.world_b`), per part:

- **vehicle**: a light EMU trailer car (31.4 t carbody, bogie centres
  18.2 m, wheelbase 2.4 m, 0.86 m wheels), with three *flexible* bodies: the
  carbody's first vertical bending (12.4 Hz), each bogie frame's first
  vertical bending (58 Hz) and each wheelset's first bending (96 Hz, the
  wheels move against the journals).
- **suspension**: every damper is a **Maxwell element**: a hydraulic damper
  in series with its rubber end bushes (primary and secondary), beside a coil
  spring (primary) or an air spring without reservoir (secondary); the
  damper bodies are small masses.  Not A's Kelvin spring-dampers, nor B's
  blow-off dampers and surge reservoirs.
- **track**: a *continuous* rail, an Euler-Bernoulli beam (UIC60) on a
  two-layer visco-elastic foundation (pads, sleeper mass smeared over its
  0.65 m bay, ballast), infinite in length.  Its exact point and cross
  receptances (closed form) are realised as a sum of damped track modes per
  bogie (fitted with non-negative residues, so the realisation is passive)
  that couples the two wheelsets of a bogie through the rail: the rail bends
  under the front wheel and lifts or lowers under the rear one.  Not A's
  moving masses, nor B's three lumped layers under each wheel.
- **contact**: Hertz with the constant of two steel bodies from their radii
  (wheel 0.43 m, rail crown 0.30 m: the equivalent-sphere approximation),
  linearised at the static load; A and B use Zhai's empirical constant.
- **geometry**: its own irregularity spectrum (``welded-mainline`` in
  :mod:`samples.profile`: a piecewise power law) and **welds every 25 m**
  of rail (each a short dip with a longer bend around it, in both the
  wheels' input and the optical reference).
- **DAQ**: another sample rate (500 Hz), the dynamics simulated at 4x that
  and a 6th-order Butterworth anti-alias filter at 120 Hz before sampling; a
  sampling-time **jitter**; strain-gauge wheels with a **once-per-revolution
  and a 4-per-revolution sensitivity ripple** (multiplicative, from the
  bridges' angular sensitivity) and temperature-driven offsets (the gauges'
  thermal output); a 50 Hz mains line with its 150 Hz harmonic; per-wheel
  telemetry dropouts (one channel at a time) beside whole-frame losses;
  the speed from **GNSS Doppler** (10 Hz, held, with a latency); a worn
  tacho wheel (-0.7 %).

Everything is linear and time invariant apart from the geometry: one exact
first-order-hold modal simulation (:class:`samples.vehicle.ModalFOH`, world
A's solver) per run, at 2 kHz.  The load's speed is neglected in the track
receptance (at 200 km/h the speed is 6 % of the rail's critical speed).
"""

from __future__ import annotations

import functools
from dataclasses import asdict, dataclass, field

import numpy as np
import scipy.linalg
import scipy.optimize
import scipy.signal

G_MPS2 = 9.81
DAQ_RATE_HZ = 500.0  # world C's DAQ records at this rate (SimConfig's default for world "c")
OVERSAMPLE = 4  # the dynamics run at OVERSAMPLE x the DAQ rate, before the anti-alias filter
WELD_SPACING_M = 25.0  # rail length between flash-butt welds
STEEL_E_PA = 210e9
STEEL_NU = 0.3


@dataclass(frozen=True)
class CoachC:
    """World C's vehicle and track (SI).  Values typical of a light EMU trailer
    car (aluminium carbody, trailer bogies with coil-spring primaries and air
    spring secondaries) on ballasted track with UIC60 rail and B70-class
    sleepers; chosen to differ from worlds A and B and from every estimator
    default (``tests/test_defaults.py``).

    Per-element values: primary per axlebox (2 per wheelset), secondary per
    air spring (2 per bogie), track per rail and per sleeper bay.
    """

    # carbody
    m_c: float = 31400.0
    i_cy: float = 1.46e6
    h_c: float = 1.62
    carbody_length: float = 24.2
    f_bend_hz: float = 12.4
    zeta_bend: float = 0.025
    # bogie frame, with its first vertical bending (free-free beam over the frame length)
    m_b: float = 2240.0
    i_by: float = 1180.0
    h_b: float = 0.58
    frame_length: float = 3.3
    f_frame_hz: float = 58.0
    zeta_frame: float = 0.02
    # wheelset, with its first bending (free-free beam, journals at the ends)
    m_w: float = 1390.0
    wheel_radius: float = 0.43
    axle_length: float = 2.12  # journal centre to journal centre
    contact_semi: float = 0.75  # lateral semi-distance of the contact points
    f_wheelset_hz: float = 96.0
    zeta_wheelset: float = 0.008
    # primary, per axlebox: coil spring beside a damper in series with its rubber bushes
    k_p: float = 0.93e6
    c_p: float = 8.2e3
    k_p_bush: float = 3.4e6
    m_p_damper: float = 3.5  # moving mass of the damper body (keeps the series node dynamic)
    # secondary, per air spring: the air spring beside a damper in series with its bushes
    k_a: float = 0.305e6
    c_sd: float = 14.5e3
    k_s_bush: float = 2.6e6
    m_s_damper: float = 5.0
    # geometry
    bogie_semi_spacing: float = 9.1
    wheelbase_semi: float = 1.2
    # track, per rail: UIC60 rail on pads, sleepers (half mass per rail) at 0.65 m, ballast
    rail_ei: float = 6.42e6  # N m^2 (210 GPa x 30.55e-6 m^4)
    rail_mass: float = 60.2  # kg/m
    sleeper_spacing: float = 0.65
    k_pad: float = 1.6e8  # N/m per rail seat
    c_pad: float = 4.5e4  # N s/m per rail seat
    m_sleeper_half: float = 140.0
    k_ballast: float = 1.05e8  # N/m per rail seat
    c_ballast: float = 8.0e4
    rail_crown_radius: float = 0.30
    n_track_modes: int = 40  # candidate natural frequencies of the fit (per bogie, per symmetry)

    @property
    def static_wheel_load_n(self) -> float:
        return (
            (self.m_c + 2 * self.m_b + 4 * self.m_w + 8 * self.m_p_damper + 4 * self.m_s_damper) * G_MPS2 / 8
        )

    @property
    def hertz_c(self) -> float:
        """Q = C delta^1.5 per wheel [N/m^1.5]: equivalent sphere R_e = sqrt(R_wheel R_crown),
        E* = E / (2 (1 - nu^2)) for two steel bodies, C = 4/3 E* sqrt(R_e)."""
        e_star = STEEL_E_PA / (2 * (1 - STEEL_NU**2))
        return 4.0 / 3.0 * e_star * np.sqrt(np.sqrt(self.wheel_radius * self.rail_crown_radius))

    @property
    def k_hertz(self) -> float:
        """Linearised Hertz stiffness per wheel at the static load [N/m]."""
        return 1.5 * self.hertz_c ** (2 / 3) * self.static_wheel_load_n ** (1 / 3)

    @property
    def bogie_share_kg(self) -> float:
        return self.m_c / 2 + self.m_b + 2 * self.m_w

    def wheelset_positions_m(self) -> np.ndarray:
        """Wheelsets 1-4 relative to the leading bogie centre, +forward, shape (4,)."""
        a, L = self.wheelbase_semi, self.bogie_semi_spacing
        return np.array([a, -a, -2 * L + a, -2 * L - a])

    def to_dict(self) -> dict[str, float]:
        d: dict[str, float] = {k: float(v) for k, v in asdict(self).items()}
        d["k_hertz_linearised"] = self.k_hertz
        d["static_wheel_load_n"] = self.static_wheel_load_n
        d["hertz_c"] = self.hertz_c
        d["track_static_stiffness_n_per_m"] = 1.0 / float(
            np.real(rail_receptance(self, np.array([0.0]))[0][0])
        )
        return d


SOURCE_C = {
    "vehicle": "a light EMU trailer car (values typical of the class, not one published vehicle); "
    "flexible carbody, bogie frames and wheelsets; Maxwell dampers (damper in series with its bushes)",
    "track": "infinite Euler-Bernoulli rail (UIC60) on a continuous two-layer foundation (pad, smeared "
    "sleeper mass, ballast); exact closed-form receptances realised as passive track modes per bogie",
    "contact": "Hertz, equivalent sphere of two steel bodies (Johnson, Contact Mechanics, 1985), "
    "linearised at the static load",
    "geometry": "piecewise power-law spectrum 'welded-mainline' and welds every 25 m",
}


def free_free_shape(x_m: float | np.ndarray, length_m: float) -> np.ndarray:
    """First bending mode of a free-free uniform beam of ``length_m`` at x_m from
    its centre, normalised to unit mean square over the length (so its modal
    mass is the beam's mass), shape like x_m."""
    bl = 4.730040745
    sigma = (np.cosh(bl) - np.cos(bl)) / (np.sinh(bl) - np.sin(bl))
    b = bl / length_m
    xi = length_m / 2 + np.asarray(x_m, dtype=float)
    return np.cosh(b * xi) + np.cos(b * xi) - sigma * (np.sinh(b * xi) + np.sin(b * xi))


# --------------------------------------------------------------------------- the continuous track


def rail_receptance(p: CoachC, f_hz: np.ndarray, x_m: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Exact receptances of one infinite rail on the continuous two-layer
    foundation [m/N], shape (n,) complex each: at the load (point) and at
    ``x_m`` from it (cross), for a harmonic vertical force at f_hz.

    Foundation per metre: pad k_p' = (k_pad + i w c_pad) / s in series with
    (sleeper mass m_s' = m_s / s over ballast k_b' = (k_b + i w c_b) / s).
    With kappa = k_f(w) - m_r w^2 and beta = (kappa / (4 EI))^(1/4) (principal
    root: |arg beta| < pi/4 for a damped foundation), the beam's Green's
    function is w(x) = e^(-beta x) (cos beta x + sin beta x) / (8 EI beta^3).
    """
    w = 2 * np.pi * np.asarray(f_hz, dtype=float)
    s = p.sleeper_spacing
    kp = (p.k_pad + 1j * w * p.c_pad) / s
    kb = (p.k_ballast + 1j * w * p.c_ballast) / s
    ms = p.m_sleeper_half / s
    kf = kp * (kb - ms * w**2) / (kp + kb - ms * w**2)
    kappa = kf - p.rail_mass * w**2
    beta = (kappa / (4 * p.rail_ei)) ** 0.25
    point = 1.0 / (8 * p.rail_ei * beta**3)
    bx = beta * abs(x_m)
    cross = point * np.exp(-bx) * (np.cos(bx) + np.sin(bx))
    return point, cross


@dataclass(frozen=True)
class TrackModes:
    """Damped single-DOF track modes whose receptances sum to a target one:
    H(w) = sum_k 1 / (k_k - m_k w^2 + i w c_k)."""

    m: np.ndarray  # (K,) kg
    k: np.ndarray  # (K,) N/m
    c: np.ndarray  # (K,) N s/m

    def receptance(self, f_hz: np.ndarray) -> np.ndarray:
        w = 2 * np.pi * np.asarray(f_hz, dtype=float)[:, None]
        return np.sum(1.0 / (self.k - self.m * w**2 + 1j * w * self.c), axis=1)


#: the fitting band [Hz], the candidate modes' natural frequencies [Hz] and damping ratios
TRACK_FIT_HZ = (0.5, 1500.0)
TRACK_MODE_HZ = (5.0, 4000.0)
TRACK_MODE_ZETA = (0.05, 0.2, 0.6, 1.5)


def fit_track_modes(target, n_modes: int) -> TrackModes:
    """Passive modes fitted to the receptance ``target(f_hz)``: ``n_modes``
    candidate natural frequencies (log-spaced over TRACK_MODE_HZ) at each of
    TRACK_MODE_ZETA, non-negative residues by NNLS on the relative error over
    TRACK_FIT_HZ (so every mode is a positive mass, spring and damper); the
    candidates with zero residue are dropped."""
    f = np.geomspace(TRACK_FIT_HZ[0], TRACK_FIT_HZ[1], 400)
    h = target(f)
    f0 = np.geomspace(TRACK_MODE_HZ[0], TRACK_MODE_HZ[1], n_modes)
    w0 = 2 * np.pi * np.repeat(f0, len(TRACK_MODE_ZETA))
    zeta = np.tile(np.asarray(TRACK_MODE_ZETA), n_modes)
    w = 2 * np.pi * f[:, None]
    basis = 1.0 / (w0**2 - w**2 + 2j * zeta * w0 * w)  # per unit residue r = 1/m
    scale = 1.0 / np.abs(h)[:, None]
    a = np.vstack([(basis * scale).real, (basis * scale).imag])
    b = np.concatenate([(h * scale[:, 0]).real, (h * scale[:, 0]).imag])
    r, _ = scipy.optimize.nnls(a, b)
    keep = r > 0.0
    m = 1.0 / r[keep]
    return TrackModes(m, m * w0[keep] ** 2, 2 * zeta[keep] * w0[keep] * m)


def bogie_track(p: CoachC) -> tuple[TrackModes, TrackModes]:
    """(in-phase, anti-phase) track modes of one bogie, per *wheelset* force
    (both rails): the rail under wheelset 1 moves by S + A, under wheelset 2 by
    S - A, with S driven by F1 + F2 and A by F1 - F2; so S's receptance is
    (point + cross) / 4 and A's (point - cross) / 4 (each rail carries F / 2)."""
    span = 2 * p.wheelbase_semi

    def sym(f):
        pt, cr = rail_receptance(p, f, span)
        return (pt + cr) / 4

    def anti(f):
        pt, cr = rail_receptance(p, f, span)
        return (pt - cr) / 4

    return fit_track_modes(sym, p.n_track_modes), fit_track_modes(anti, p.n_track_modes)


# --------------------------------------------------------------------------- the vehicle on its track


def vertical_model(p: CoachC, track: bool = True):
    """World C's symmetric (bounce/pitch) model as a
    :class:`samples.vehicle.SecondOrderModel`; per wheelset *pair of wheels*.

    DOF: carbody zc, thc, qc (first bending); per bogie zb, thb, qb (frame
    bending), ns (the two secondary damper bodies); per wheelset zw, qw
    (bending), np (the two primary damper bodies); per bogie the in-phase
    and anti-phase track modes (see :func:`bogie_track`).  Input u_i: mean
    rail irregularity under wheelset i [m]; output: the dynamic sum Q_L + Q_R
    of wheelset i [N].  ``track=False``: the vehicle alone, free (no contact,
    no track; for the modal checks).
    """
    from samples.vehicle import SecondOrderModel

    names = ["zc", "thc", "qc"]
    for j in (1, 2):
        names += [f"zb{j}", f"thb{j}", f"qb{j}", f"ns{j}"]
    for w in range(1, 5):
        names += [f"zw{w}", f"qw{w}", f"np{w}"]
    sym, anti = bogie_track(p) if track else (TrackModes(*[np.zeros(0)] * 3),) * 2
    for j in (1, 2):
        names += [f"s{j}_{k}" for k in range(sym.m.size)] + [f"a{j}_{k}" for k in range(anti.m.size)]
    n = len(names)
    ix = {nm: i for i, nm in enumerate(names)}
    masses = np.zeros(n)
    k = np.zeros((n, n))
    c = np.zeros((n, n))

    def vec(terms: dict[str, float]) -> np.ndarray:
        v = np.zeros(n)
        for nm, x in terms.items():
            v[ix[nm]] += x
        return v

    def add(v: np.ndarray, kk: float, cc: float) -> None:
        k[:] += kk * np.outer(v, v)
        c[:] += cc * np.outer(v, v)

    def flexible(name: str, mass: float, f_hz: float, zeta: float) -> None:
        w0 = 2 * np.pi * f_hz
        masses[ix[name]] = mass
        k[ix[name], ix[name]] += mass * w0**2
        c[ix[name], ix[name]] += 2 * zeta * mass * w0

    masses[ix["zc"]], masses[ix["thc"]] = p.m_c, p.i_cy
    flexible("qc", p.m_c, p.f_bend_hz, p.zeta_bend)
    L, a = p.bogie_semi_spacing, p.wheelbase_semi
    phi_c = free_free_shape(np.array([L, -L]), p.carbody_length)
    phi_f_seat = float(free_free_shape(0.0, p.frame_length))
    phi_f_box = float(free_free_shape(a, p.frame_length))
    phi_w_journal = float(free_free_shape(p.axle_length / 2, p.axle_length))
    phi_w_contact = float(free_free_shape(p.contact_semi, p.axle_length))
    for j, xb, ph in ((1, L, phi_c[0]), (2, -L, phi_c[1])):
        masses[ix[f"zb{j}"]], masses[ix[f"thb{j}"]] = p.m_b, p.i_by
        flexible(f"qb{j}", p.m_b, p.f_frame_hz, p.zeta_frame)
        masses[ix[f"ns{j}"]] = 2 * p.m_s_damper
        car = vec({"zc": 1.0, "thc": xb, "qc": ph})
        seat = vec({f"zb{j}": 1.0, f"qb{j}": phi_f_seat})
        add(car - seat, 2 * p.k_a, 0.0)  # air springs
        add(car - vec({f"ns{j}": 1.0}), 2 * p.k_s_bush, 0.0)  # damper bushes
        add(vec({f"ns{j}": 1.0}) - seat, 0.0, 2 * p.c_sd)  # the dampers
    kh2 = 2 * p.k_hertz
    f = np.zeros((n, 4))
    hq = np.zeros((4, n))
    hu = np.zeros((4, 4))
    for w, (j, xw, lead) in enumerate(((1, a, 1.0), (1, -a, -1.0), (2, a, 1.0), (2, -a, -1.0)), start=1):
        masses[ix[f"zw{w}"]] = p.m_w
        flexible(f"qw{w}", p.m_w, p.f_wheelset_hz, p.zeta_wheelset)
        masses[ix[f"np{w}"]] = 2 * p.m_p_damper
        box = vec({f"zb{j}": 1.0, f"thb{j}": xw, f"qb{j}": phi_f_box})
        journal = vec({f"zw{w}": 1.0, f"qw{w}": phi_w_journal})
        add(box - journal, 2 * p.k_p, 0.0)  # coil springs
        add(box - vec({f"np{w}": 1.0}), 2 * p.k_p_bush, 0.0)
        add(vec({f"np{w}": 1.0}) - journal, 0.0, 2 * p.c_p)
        if not track:
            continue
        # compression = rail + u - wheel; the rail under this wheelset is S + A (leading) or S - A
        g = -vec({f"zw{w}": 1.0, f"qw{w}": phi_w_contact})
        for q in range(sym.m.size):
            g[ix[f"s{j}_{q}"]] = 1.0
        for q in range(anti.m.size):
            g[ix[f"a{j}_{q}"]] = lead
        add(g, kh2, 0.0)
        f[:, w - 1] = -kh2 * g
        hq[w - 1] = kh2 * g
        hu[w - 1, w - 1] = kh2
    for j in (1, 2):
        for q in range(sym.m.size):
            i = ix[f"s{j}_{q}"]
            masses[i], k[i, i], c[i, i] = sym.m[q], k[i, i] + sym.k[q], c[i, i] + sym.c[q]
        for q in range(anti.m.size):
            i = ix[f"a{j}_{q}"]
            masses[i], k[i, i], c[i, i] = anti.m[q], k[i, i] + anti.k[q], c[i, i] + anti.c[q]
    return SecondOrderModel(np.diag(masses), c, k, f, hq, hu, tuple(names))


#: DOF of the vehicle that carry weight (translations of bodies; rotations and
#: bending modes do not, track modes are the rail's own, pre-loaded before the car)
def _weighted(name: str) -> bool:
    return name in ("zc",) or name[:2] in ("zb", "zw", "ns", "np")


def static_contact_forces(p: CoachC) -> np.ndarray:
    """Static sum Q_L + Q_R of each wheelset under gravity [N], shape (4,)."""
    model = vertical_model(p)
    f_g = np.array(
        [-G_MPS2 * model.m[i, i] if _weighted(nm) else 0.0 for i, nm in enumerate(model.dof_names)]
    )
    q = np.linalg.solve(model.k, f_g)
    return model.hq @ q


@functools.lru_cache(maxsize=4)
def _vertical_system(p: CoachC, fs_hz: float):
    """(model, its exact FOH discretisation at fs_hz for the instrumented
    wheelsets' contact forces, the static contact forces); one eigen
    decomposition per vehicle and rate in a process (~500 states)."""
    from samples.vehicle import ModalFOH

    model = vertical_model(p)
    a, b, c, d = model.state_space()
    return model, ModalFOH.from_state_space(a, b, c[:2], d[:2], 1.0 / fs_hz), static_contact_forces(p)


# --------------------------------------------------------------------------- welds


def weld_geometry(x_m: np.ndarray, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, dict]:
    """Vertical geometry of the flash-butt welds of both rails [m] on grid x_m,
    shape (n,) each: a weld every WELD_SPACING_M (+/- 3 cm) on each rail (the
    right rail's welds staggered by up to +/- 3 m), each a short raised-cosine
    dip of 0.05-0.35 mm over 0.8-1.4 m, and the rail-end bend around it: a
    cusp over +/- 2.5 m of -0.4..+0.3 mm (dipped or peaked welds)."""
    out = []
    drawn = {}
    for rail, shift in (("left", 0.0), ("right", float(rng.uniform(-3.0, 3.0)))):
        x0 = float(x_m[0]) + float(rng.uniform(0.0, WELD_SPACING_M)) + shift
        n = int(np.ceil((x_m[-1] - x0) / WELD_SPACING_M)) + 1
        xs = x0 + WELD_SPACING_M * np.arange(n) + rng.uniform(-0.03, 0.03, n)
        dip = rng.uniform(0.05e-3, 0.35e-3, n)
        dip_len = rng.uniform(0.8, 1.4, n)
        bend = rng.uniform(-0.4e-3, 0.3e-3, n)
        z = np.zeros_like(x_m)
        idx = np.searchsorted(x_m, xs)
        half = int(np.ceil(2.6 / float(x_m[1] - x_m[0])))
        for i, ii in enumerate(idx):
            sl = slice(max(ii - half, 0), min(ii + half, x_m.size))
            d = x_m[sl] - xs[i]
            u = np.clip(np.abs(d) / (dip_len[i] / 2), 0.0, 1.0)
            z[sl] += -dip[i] * 0.5 * (1 + np.cos(np.pi * u))
            v = np.clip(np.abs(d) / 2.5, 0.0, 1.0)
            z[sl] += bend[i] * (1 - v) ** 2
        out.append(z)
        drawn[rail] = {
            "n_welds": int(n),
            "first_weld_x_m": round(float(xs[0]), 3),
            "dip_mm_mean": round(float(dip.mean()) * 1e3, 4),
            "bend_mm_mean": round(float(bend.mean()) * 1e3, 4),
        }
    info = {
        "spacing_m": WELD_SPACING_M,
        "shape": "raised-cosine dip 0.05-0.35 mm over 0.8-1.4 m + a quadratic cusp "
        "-0.4..+0.3 mm over +/-2.5 m, per weld, per rail",
        **drawn,
    }
    return out[0], out[1], info


# --------------------------------------------------------------------------- DAQ


@dataclass
class DaqC:
    """World C's DAQ error parameters (all written to truth.json)."""

    enabled: bool
    rate_hz: float = DAQ_RATE_HZ
    antialias_hz: float = 120.0
    antialias_order: int = 6
    jitter_us: float = 0.0
    gain: dict[str, float] = field(default_factory=dict)
    ripple_1: dict[str, float] = field(default_factory=dict)  # relative, once per revolution
    ripple_4: dict[str, float] = field(default_factory=dict)  # relative, 4 per revolution (4 bridges)
    ripple_phase_rad: dict[str, list[float]] = field(default_factory=dict)
    offset_kn: dict[str, float] = field(default_factory=dict)
    thermal_kn_per_c: dict[str, float] = field(default_factory=dict)
    noise_kn: float = 0.0
    adc_range_kn: float = 300.0
    adc_bits: int = 16
    mains_hz: float = 50.0
    mains_kn: float = 0.0
    frame_losses_s: list[tuple[float, float]] = field(default_factory=list)
    channel_losses_s: dict[str, list[tuple[float, float]]] = field(default_factory=dict)
    gnss_speed_latency_s: float = 0.0
    gnss_speed_noise_mps: float = 0.0
    wheel_diameter_error: float = 0.0
    gnss_noise_m: float = 0.0
    gnss_bias_m: float = 0.0
    reference_noise_mm: float = 0.0
    reference_error_mm: float = 0.0
    reference_error_correlation_m: float = 3.0

    @property
    def quantum_kn(self) -> float:
        return 2 * self.adc_range_kn / 2**self.adc_bits

    def to_dict(self) -> dict:
        d = asdict(self)
        d["frame_losses_s"] = [list(x) for x in self.frame_losses_s]
        d["channel_losses_s"] = {k: [list(x) for x in v] for k, v in self.channel_losses_s.items()}
        d["quantum_kn"] = self.quantum_kn
        d["model"] = (
            "world C DAQ: Q_meas = g (1 + r1 cos(theta + ph1) + r4 cos(4 theta + ph4)) Q + offset "
            "+ thermal (T - 18) + mains 50 Hz (+ 1/3 at 150 Hz), through a Butterworth anti-alias "
            "(antialias_order, antialias_hz) at 4x the rate, sampled at rate_hz at jittered instants "
            "(white, jitter_us rms), + white noise, quantised (adc_bits over +/- adc_range_kn); "
            "frame losses on all four channels, telemetry losses on one channel at a time; "
            "speed from GNSS Doppler at the fix rate, delayed by gnss_speed_latency_s, held"
        )
        return d


def _bursts(rng: np.random.Generator, mean: float, duration_s: float, span_s: tuple[float, float]) -> list:
    out = []
    for _ in range(int(rng.poisson(mean))):
        t0 = float(rng.uniform(0.02 * duration_s, 0.98 * duration_s))
        out.append((round(t0, 4), round(t0 + float(rng.uniform(*span_s)), 4)))
    return sorted(out)


def draw_daq(enabled: bool, duration_s: float, length_km: float, rng: np.random.Generator, channels) -> DaqC:
    if not enabled:
        zero = {c: 0.0 for c in channels}
        return DaqC(False, gain={c: 1.0 for c in channels}, ripple_1=zero, ripple_4=zero, offset_kn=zero)
    return DaqC(
        True,
        jitter_us=25.0,
        gain={c: round(float(1.0 + np.clip(rng.normal(0, 0.015), -0.04, 0.04)), 5) for c in channels},
        ripple_1={c: round(float(rng.uniform(0.004, 0.015)), 5) for c in channels},
        ripple_4={c: round(float(rng.uniform(0.002, 0.006)), 5) for c in channels},
        ripple_phase_rad={c: [round(float(x), 4) for x in rng.uniform(0, 2 * np.pi, 2)] for c in channels},
        offset_kn={c: round(float(rng.uniform(-1.5, 1.5)), 4) for c in channels},
        thermal_kn_per_c={c: round(float(rng.normal(0, 0.15)), 4) for c in channels},
        noise_kn=0.22,
        mains_kn=0.3,
        frame_losses_s=_bursts(rng, 0.6 * length_km, duration_s, (0.05, 0.4)),
        channel_losses_s={c: _bursts(rng, 1.5 * length_km, duration_s, (0.001, 0.02)) for c in channels},
        gnss_speed_latency_s=0.2,
        gnss_speed_noise_mps=0.05,
        wheel_diameter_error=-0.007,
        gnss_noise_m=1.2,
        gnss_bias_m=1.0,
        reference_noise_mm=0.12,
        reference_error_mm=0.18,
        reference_error_correlation_m=3.0,
    )


def measure_forces(
    true_hi_n: dict[str, np.ndarray],
    theta_hi: dict[str, np.ndarray],
    temp_hi_c: np.ndarray,
    t_hi_s: np.ndarray,
    t_s: np.ndarray,
    daq: DaqC,
    rng: np.random.Generator,
) -> dict[str, np.ndarray]:
    """Measured forces [kN] at the DAQ times t_s from true forces [N] on the
    fine grid t_hi_s (OVERSAMPLE x the DAQ rate), wheel angles theta_hi [rad]."""
    if not daq.enabled:
        return {k: np.interp(t_s, t_hi_s, v) / 1e3 for k, v in true_hi_n.items()}
    fs_hi = 1.0 / float(t_hi_s[1] - t_hi_s[0])
    sos = scipy.signal.butter(daq.antialias_order, daq.antialias_hz, fs=fs_hi, output="sos")
    t_sample = t_s + daq.jitter_us * 1e-6 * rng.standard_normal(t_s.size)
    ph_mains = float(rng.uniform(0, 2 * np.pi))
    mains = (
        daq.mains_kn
        * np.sqrt(2)
        * (
            np.sin(2 * np.pi * daq.mains_hz * t_hi_s + ph_mains)
            + np.sin(2 * np.pi * 3 * daq.mains_hz * t_hi_s + 2 * ph_mains) / 3
        )
    )
    q_lsb = daq.quantum_kn
    out = {}
    for name, q in true_hi_n.items():
        ph1, ph4 = daq.ripple_phase_rad[name]
        th = theta_hi[name]
        sens = 1.0 + daq.ripple_1[name] * np.cos(th + ph1) + daq.ripple_4[name] * np.cos(4 * th + ph4)
        analog = (
            daq.gain[name] * sens * q / 1e3
            + daq.offset_kn[name]
            + daq.thermal_kn_per_c[name] * (temp_hi_c - 18.0)
            + float(rng.uniform(0.6, 1.4)) * mains
        )
        zi = scipy.signal.sosfilt_zi(sos) * analog[0]
        filtered, _ = scipy.signal.sosfilt(sos, analog, zi=zi)
        meas = np.interp(t_sample, t_hi_s, filtered) + daq.noise_kn * rng.standard_normal(t_s.size)
        meas = np.clip(meas, -daq.adc_range_kn, daq.adc_range_kn - q_lsb)
        out[name] = np.round(meas / q_lsb) * q_lsb
    return out


def gnss_speed_kmh(t_s: np.ndarray, v_mps: np.ndarray, daq: DaqC, fix_hz: float, rng) -> np.ndarray:
    """The speed channel [km/h] at the DAQ times: the GNSS receiver's Doppler
    speed at each fix (the true speed gnss_speed_latency_s earlier, plus
    noise, never negative), held until the next fix."""
    if not daq.enabled:
        return v_mps * 3.6
    t_fix = np.arange(int(np.floor(t_s[-1] * fix_hz + 1e-6)) + 1) / fix_hz
    v_fix = np.interp(t_fix - daq.gnss_speed_latency_s, t_s, v_mps)
    v_fix = np.maximum(v_fix + daq.gnss_speed_noise_mps * rng.standard_normal(t_fix.size), 0.0)
    held = np.clip(np.floor(t_s * fix_hz + 1e-6).astype(np.int64), 0, t_fix.size - 1)  # the last fix
    return v_fix[held] * 3.6


# --------------------------------------------------------------------------- one run's forces


def roll_stand_in(p: CoachC):
    """World A's linear roll model with world C's values (the antisymmetric part
    moves the left/right split only; the sums the estimator uses do not see it)."""
    from samples.vehicle import CoachParams

    return CoachParams(
        m_c=p.m_c,
        i_cy=p.i_cy,
        i_cx=44200.0,
        h_c=p.h_c,
        carbody_length=p.carbody_length,
        f_bend_hz=p.f_bend_hz,
        m_b=p.m_b,
        i_bx=1560.0,
        h_b=p.h_b,
        m_w=p.m_w,
        i_wx=870.0,
        wheel_radius=p.wheel_radius,
        k_p=p.k_p,
        c_p=p.c_p,
        d_p=1.06,
        k_s=p.k_a,
        c_s=p.c_sd,
        d_s=0.95,
        k_arb=0.82e6,
        bogie_semi_spacing=p.bogie_semi_spacing,
        wheelbase_semi=p.wheelbase_semi,
        b0=p.contact_semi,
        m_t=170.0,
        k_t=float(1.0 / np.real(rail_receptance(p, np.array([0.0]))[0][0])),
        c_t=1.6e5,
    )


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
):
    """World C's true and measured forces of the leading bogie for one run
    (a :class:`samples.world_b.WorldForces`).

    ``s_in``: TG-point distance at the DAQ rate including ``n_lead`` lead-in
    samples; ``xw_rel``: wheelset positions relative to the TG point.  The
    dynamics run at OVERSAMPLE x fs_hz; the truth is the force at the DAQ's
    nominal sample times."""
    from samples import profile as prof
    from samples.vehicle import ModalFOH, roll_model
    from samples.world_b import WorldForces

    p = CoachC()
    n = t_s.size
    x = rail.x_m
    err = draw_daq(config.noise, float(t_s[-1]), config.length_km, rng["daq_c"], channels)
    d_true = config.wheel_diameter_nominal_m * (1.0 + err.wheel_diameter_error)
    # the fine grid: OVERSAMPLE x the DAQ rate, lead-in included
    fs_hi = fs_hz * OVERSAMPLE
    t_in = (np.arange(-n_lead, n)) / fs_hz
    t_hi = np.arange(-n_lead * OVERSAMPLE, (n - 1) * OVERSAMPLE + 1) / fs_hi
    s_hi = np.interp(t_hi, t_in, s_in)
    xw_hi = s_hi[None, :] + xw_rel[:, None]  # (4, m)
    u = np.vstack([np.interp(xw_hi[i], x, rail.mean_m) for i in range(4)])
    model, vert, static = _vertical_system(p, fs_hi)
    q_sum = static[:2, None] + vert.simulate(u)
    ps = roll_stand_in(p)
    cross = (rail.left_m - rail.right_m) / (2 * p.contact_semi)
    u_roll = np.vstack([np.interp(xw_hi[i], x, cross) for i in range(4)])
    a, b, c, d = roll_model(ps).state_space()
    dq = ModalFOH.from_state_space(a, b, c[:2], d[:2], 1.0 / fs_hi).simulate(u_roll)
    keep = t_hi >= 0.0
    t_hi, q_sum, dq, xw_hi = t_hi[keep], q_sum[:, keep], dq[:, keep], xw_hi[:, keep]
    v_hi = np.interp(t_hi, t_s, v_mps)
    if curves:
        cog = (p.m_c / 2 * p.h_c + p.m_b * p.h_b + 2 * p.m_w * p.wheel_radius) / p.bogie_share_kg
        for i in range(2):
            kappa, cant = prof.curvature_and_cant(xw_hi[i], curves)
            a_nc = v_hi**2 * np.abs(kappa) - G_MPS2 * cant / (2 * p.contact_semi)
            dq[i] += -np.sign(kappa) * p.bogie_share_kg * a_nc * cog / (4 * p.contact_semi)
    raw_hi = {
        "Q_fR": q_sum[0] / 2 - dq[0],
        "Q_fL": q_sum[0] / 2 + dq[0],
        "Q_rR": q_sum[1] / 2 - dq[1],
        "Q_rL": q_sum[1] / 2 + dq[1],
    }
    contact_loss = {k: int(np.count_nonzero(q[::OVERSAMPLE] < 0.0)) for k, q in raw_hi.items()}
    true_hi = {k: np.maximum(q, 0.0) for k, q in raw_hi.items()}
    true_n = {k: q[::OVERSAMPLE][:n] for k, q in true_hi.items()}
    # each wheel's angle from the true distance and the true (worn) diameter, its own start angle
    r_daq = rng["daq_c"]
    theta = {
        k: (xw_hi[0 if k[2] == "f" else 1] - xw_hi[0 if k[2] == "f" else 1, 0]) / (d_true / 2)
        + float(r_daq.uniform(0, 2 * np.pi))
        for k in channels
    }
    temp_hi = np.interp(t_hi, t_s, temp_c)
    forces_kn = measure_forces(true_hi, theta, temp_hi, t_hi, t_s, err, r_daq)
    if err.enabled:
        for t0, t1 in err.frame_losses_s:
            i0, i1 = np.searchsorted(t_s, [t0, t1])
            for q in forces_kn.values():
                q[i0:i1] = np.nan
        for name, drops in err.channel_losses_s.items():
            for t0, t1 in drops:
                i0, i1 = np.searchsorted(t_s, [t0, t1])
                forces_kn[name][i0:i1] = np.nan
    v_kmh = gnss_speed_kmh(t_s, v_mps, err, config.gnss_rate_hz, r_daq)
    sym, anti = bogie_track(p)
    f_check = np.array([1.0, 5.0, 20.0, 50.0, 100.0, 200.0, 500.0])
    point, crs = rail_receptance(p, f_check, 2 * p.wheelbase_semi)
    free = vertical_model(p, track=False)
    vehicle = {
        "world": "c",
        "parameters": p.to_dict(),
        "source": SOURCE_C,
        "vertical_dof": list(model.dof_names),
        "vertical_modes_free_vehicle_hz": sorted(
            round(float(np.sqrt(max(x_, 0.0))) / (2 * np.pi), 3)
            for x_ in scipy.linalg.eigh(free.k, free.m, eigvals_only=True)
        ),
        "track_modes": {
            "in_phase": {
                "f_hz": (np.sqrt(sym.k / sym.m) / (2 * np.pi)).round(2).tolist(),
                "m_kg": sym.m.tolist(),
            },
            "anti_phase": {
                "f_hz": (np.sqrt(anti.k / anti.m) / (2 * np.pi)).round(2).tolist(),
                "m_kg": anti.m.tolist(),
            },
        },
        "rail_receptance_nm_per_kn": {
            "f_hz": f_check.tolist(),
            "point_abs": (np.abs(point) * 1e12).round(3).tolist(),
            "cross_at_wheelbase_abs": (np.abs(crs) * 1e12).round(3).tolist(),
        },
        "wheelset_x_m_rel_leading_bogie": p.wheelset_positions_m().tolist(),
        "wheelset_x_m_rel_tg_point": xw_rel.tolist(),
        "instrumented": "leading bogie: Q_f* = wheelset 1 (front), Q_r* = wheelset 2 (rear)",
        "static_wheel_load_n": p.static_wheel_load_n,
        "static_bogie_load_n": float(static[0] + static[1]),
        "contact_loss_samples": contact_loss,
        "true_force_range_kn": {
            k: [round(float(q.min()) / 1e3, 3), round(float(q.max()) / 1e3, 3)] for k, q in true_n.items()
        },
        "discretisation": f"exact first-order hold by modes at {fs_hi:g} Hz (samples.vehicle.ModalFOH)",
    }
    return WorldForces(true_n, forces_kn, v_kmh, err, vehicle, {})
