"""The reference simulator: a synthetic track-recording-vehicle run.

``simulate_run(out_dir, SimConfig(...))`` writes, into ``out_dir``:

- ``recording.{csv|tdms|mf4|mcap}``: what the DAQ records (IWS forces of the
  leading bogie, speed, tachometer pulses, GNSS at 10 Hz, a temperature);
- ``channels.toml``: the channel map for that file (DESIGN.md format);
- ``reference.csv``: the optical TG longitudinal level per 0.25 m of
  odometer chainage;
- ``truth.json``: everything that was drawn (profile source, defects, curves,
  speed plan, sensor errors) and the model parameters with their sources.

The physics is in :mod:`samples.vehicle` (coach + track; worlds B and C in
:mod:`samples.world_b`, :mod:`samples.world_c`), the geometry in
:mod:`samples.profile`, the motion in :mod:`samples.motion`, the DAQ errors
in :mod:`samples.daq` and the file formats in :mod:`samples.writers`.

Examples
--------
>>> import tempfile, pathlib
>>> res = simulate_run(pathlib.Path(tempfile.mkdtemp()) / "run", SimConfig(length_km=0.2))
>>> res.recording.name
'recording.csv'
"""

from __future__ import annotations

import contextlib
import json
import math
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Literal

import numpy as np

from samples import daq, profile, world_b, world_c, writers
from samples.motion import Motion, plan_position, sample_motion, speed_plan
from samples.vehicle import (
    G_MPS2,
    SOURCE,
    CoachParams,
    ModalFOH,
    roll_model,
    static_contact_forces,
    vertical_model,
)
from schemas.atomic import atomic_file

try:  # the project's error family, when the application skeleton is present
    from schemas.errors import ConfigError as _ConfigError
except ImportError:  # pragma: no cover - samples used on their own
    _ConfigError = None  # type: ignore[assignment,misc]

Format = Literal["csv", "csv-eu", "tdms", "mdf4", "mcap"]
World = Literal["a", "b", "c"]
#: the simulator families: "a" (samples.vehicle), "b" (samples.world_b) and "c"
#: (samples.world_c, the held-out check), structurally different
WORLDS: tuple[str, ...] = ("a", "b", "c")
#: each world's own DAQ rate [Hz], irregularity spectrum and tacho wheel [m]: what
#: SimConfig takes where sample_rate_hz / wheel_diameter_nominal_m are NaN or spectrum is ""
WORLD_DEFAULTS: dict[str, tuple[float, str, float]] = {
    "a": (1000.0, "german-low", 0.92),
    "b": (1000.0, "german-low", 0.92),
    "c": (world_c.DAQ_RATE_HZ, "welded-mainline", 2 * world_c.CoachC().wheel_radius),
}
FORMATS: tuple[str, ...] = ("csv", "csv-eu", "tdms", "mdf4", "mcap")
FORCE_CHANNELS: tuple[str, ...] = ("Q_fR", "Q_fL", "Q_rR", "Q_rL")
PROFILE_DX_M = 0.05
LEAD_IN_S = 5.0  # simulated before t = 0 and discarded
TRACK_MARGIN_M = 700.0  # track synthesised beyond both ends of the run
SUPPORT_SD = 0.15  # relative sd of the support stiffness
SUPPORT_CORRELATION_M = 3.0  # correlation length of the support stiffness
REFERENCE_DX_M = 0.25
GENERATOR_VERSION = 1

#: Limits checked by :meth:`SimConfig.validate` (value range, inclusive).
LIMITS = {
    "speed_kmh": (5.0, 400.0),
    "length_km": (0.05, 500.0),
    "accel_mps2": (0.0, 1.5),
    "sample_rate_hz": (100.0, 20000.0),
    "wheel_diameter_nominal_m": (0.5, 1.5),
    "iws_offset_m": (-50.0, 50.0),
}


def _config_error(message: str) -> Exception:
    if _ConfigError is not None:
        return _ConfigError(message)
    return ValueError(message)


@dataclass(frozen=True)
class SimConfig:
    """Parameters of one synthetic run.  All have defaults; the result is a
    deterministic function of the whole config (seed included).

    Attributes
    ----------
    speed_kmh : cruise speed [km/h]
    length_km : run length [km] (true distance of the TG reference point)
    seed : random seed (profile, defects, curves, speed wobble, DAQ errors)
    format : raw file format; ``csv-eu`` is ';'-separated with decimal comma
    accel_mps2 : 0 = cruise with a slow +/-5 km/h wobble; > 0 adds a braking
        phase to 60 % speed and a traction phase back at this rate
    stop : include a standstill of 20 s at 65 % of the length
    spectrum : irregularity spectrum, one of ``samples.profile.SPECTRA``; ""
        (the default): the world's own (WORLD_DEFAULTS: german-low in A and B,
        welded-mainline in C)
    sample_rate_hz : DAQ sample rate [Hz]; NaN (the default): the world's own
        (1000 Hz in A and B, 500 Hz in C).  The world's own values are filled
        in when the config is made, so ``replace(cfg, world="c")`` keeps cfg's
    start_chainage_m : chainage of the TG reference point at the start [m]
    direction : chainage increasing or decreasing along the run
    noise : False turns every sensor error off (forces, speed, tacho
        diameter error, GNSS, reference noise)
    n_defects : isolated dips; None = about one per km
    track_seed : seed of the track alone (profile, defects, curves); None = seed.
        Runs with the same track_seed and length run over the same track.
    flat_track : True: zero rail irregularity and no defects
    support_variation : False: uniform track support (else a random support
        stiffness, sd 15 %, that the wheels feel and the optical system does not)
    contact_position_error : True adds an IWS error from lateral wheelset
        motion (the reading depends on where the wheel touches); off by
        default: its size is an assumption, and it hurts most at low speed
    cross_level : False: both rails identical (no left/right difference)
    curves : False: straight line (no curve load transfer)
    iws_offset_m : leading-bogie centre relative to the TG point, +forward [m]
    wheel_diameter_nominal_m : the diameter written in the channel map [m];
        NaN (the default): the world's own (0.92 m in A and B, 0.86 m in C)
    pulses_per_rev : tachometer pulses per wheel revolution
    gnss_rate_hz : GNSS fix rate [Hz]
    line, track, date : run metadata for the channel map
    grow_defects : ``((index, added_depth_mm), ...)``: deepen the drawn defect
        number ``index`` (in chainage order) by that much -- a year of growth
        between two campaigns over the same ``track_seed``
    add_defects : ``((x_start_m, depth_mm, length_m), ...)``: extra dips on both
        rails (a new defect), ``x_start_m`` along the run
    world : the simulator family: "a" (:mod:`samples.vehicle`: linear coach on
        moving track masses, DAQ of :mod:`samples.daq`) or "b"
        (:mod:`samples.world_b`: another coach, discrete sleepers on three
        track layers, non-linear Hertz contact and blow-off dampers,
        out-of-round wheels, another DAQ).  In world B the support variation
        comes from its sleepers (``support_variation`` switches them to uniform
        support only in world A) and the contact-position error is not modelled.
        "c" (:mod:`samples.world_c`, the held-out check: an EMU trailer with
        flexible carbody, bogie frames and wheelsets, Maxwell dampers, a
        continuous rail beam, welds every 25 m, a 500 Hz DAQ); its support is
        continuous and uniform, the contact-position error is not modelled.
    ablate : world B only: the features of world B switched off, each replaced by
        a simpler element (names and replacements: ``samples.world_b.ABLATIONS``;
        samples/ablation.py); () (the default): none, world B as it always was
    """

    speed_kmh: float = 160.0
    length_km: float = 5.0
    seed: int = 1
    format: Format = "csv"
    accel_mps2: float = 0.0
    stop: bool = False
    spectrum: str = ""
    sample_rate_hz: float = math.nan
    start_chainage_m: float = 12000.0
    direction: Literal["increasing", "decreasing"] = "increasing"
    noise: bool = True
    n_defects: int | None = None
    track_seed: int | None = None
    flat_track: bool = False
    support_variation: bool = True
    contact_position_error: bool = False
    cross_level: bool = True
    curves: bool = True
    iws_offset_m: float = 9.5
    wheel_diameter_nominal_m: float = math.nan
    pulses_per_rev: int = 100
    gnss_rate_hz: float = 10.0
    line: str = "SYN-1 synthetic mixed line"
    track: str = "1"
    date: str = "2026-05-12"
    grow_defects: tuple[tuple[int, float], ...] = ()
    add_defects: tuple[tuple[float, float, float], ...] = ()
    world: World = "a"
    ablate: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        # the world's own DAQ rate, spectrum and tacho wheel where none is given
        rate, spectrum, wheel = WORLD_DEFAULTS.get(self.world, WORLD_DEFAULTS["a"])
        if isinstance(self.sample_rate_hz, float) and math.isnan(self.sample_rate_hz):
            object.__setattr__(self, "sample_rate_hz", rate)
        if self.spectrum == "":
            object.__setattr__(self, "spectrum", spectrum)
        if isinstance(self.wheel_diameter_nominal_m, float) and math.isnan(self.wheel_diameter_nominal_m):
            object.__setattr__(self, "wheel_diameter_nominal_m", wheel)

    def validate(self) -> None:
        """Raise ConfigError (a ValueError) naming the value and its limit."""
        for name, (lo, hi) in LIMITS.items():
            value = getattr(self, name)
            if not isinstance(value, (int, float)) or isinstance(value, bool) or not math.isfinite(value):
                raise _config_error(f"{name} = {value!r} is not a finite number")
            if not lo <= value <= hi:
                raise _config_error(f"{name} = {value!r} is outside [{lo:g}, {hi:g}]")
        if not isinstance(self.seed, int) or isinstance(self.seed, bool) or self.seed < 0:
            raise _config_error(f"seed = {self.seed!r} must be an integer >= 0")
        if self.track_seed is not None and (
            not isinstance(self.track_seed, int) or isinstance(self.track_seed, bool) or self.track_seed < 0
        ):
            raise _config_error(f"track_seed = {self.track_seed!r} must be None or an integer >= 0")
        if self.world not in WORLDS:
            raise _config_error(f"world = {self.world!r} is not one of {', '.join(WORLDS)}")
        if self.ablate:
            if self.world != "b":
                raise _config_error(
                    f"ablate = {self.ablate!r}: the ablation switches are world B's (world = {self.world!r})"
                )
            try:
                world_b.check_ablations(self.ablate)
            except ValueError as e:
                raise _config_error(str(e)) from None
        if self.format not in FORMATS:
            raise _config_error(f"format = {self.format!r} is not one of {', '.join(FORMATS)}")
        if self.spectrum not in profile.SPECTRA:
            raise _config_error(f"spectrum = {self.spectrum!r} is not one of {', '.join(profile.SPECTRA)}")
        if self.direction not in ("increasing", "decreasing"):
            raise _config_error(f"direction = {self.direction!r} must be 'increasing' or 'decreasing'")
        if self.n_defects is not None and (
            not isinstance(self.n_defects, int)
            or isinstance(self.n_defects, bool)
            or not 0 <= self.n_defects <= 10 * self.length_km + 1
        ):
            raise _config_error(
                f"n_defects = {self.n_defects!r} must be None or an integer in [0, "
                f"{10 * self.length_km + 1:g}]"
            )
        if not isinstance(self.pulses_per_rev, int) or not 1 <= self.pulses_per_rev <= 10000:
            raise _config_error(f"pulses_per_rev = {self.pulses_per_rev!r} must be an integer in [1, 10000]")
        if not 0.1 <= self.gnss_rate_hz <= self.sample_rate_hz:
            raise _config_error(f"gnss_rate_hz = {self.gnss_rate_hz!r} is outside [0.1, sample_rate_hz]")
        if not math.isfinite(self.start_chainage_m):
            raise _config_error(f"start_chainage_m = {self.start_chainage_m!r} is not finite")
        if (self.grow_defects or self.add_defects) and self.flat_track:
            raise _config_error("grow_defects / add_defects need a track (flat_track is True)")
        for i, extra in self.grow_defects:
            if not isinstance(i, int) or isinstance(i, bool) or i < 0 or not 0 < extra <= 12:
                raise _config_error(f"grow_defects entry {(i, extra)!r}: index >= 0 and 0 < depth <= 12 mm")
        for x0, depth, length in self.add_defects:
            depth_max = 1e3 * profile.DEFECT_MAX_CURVATURE * length**2 / (2 * np.pi**2)
            if not (0 <= x0 and x0 + length <= self.length_km * 1000 and 0 < depth <= min(12.0, depth_max)):
                raise _config_error(
                    f"add_defects entry {(x0, depth, length)!r}: must lie within the run and be "
                    f"0 < depth <= {min(12.0, depth_max):.2f} mm for that length (curvature limit)"
                )


@dataclass(frozen=True)
class SimResult:
    """What :func:`simulate_run` wrote, and a few figures."""

    out_dir: Path
    recording: Path
    channel_map: Path
    reference: Path
    truth: Path
    n_samples: int
    duration_s: float
    length_m: float
    elapsed_s: float
    format: str
    files: tuple[Path, ...] = field(default=())


@dataclass(frozen=True)
class RailProfile:
    """True rail profiles on a uniform grid of track position x [m along the run].

    left_m, right_m: vertical level of each rail [m], positive = up; shape (n,).
    """

    x_m: np.ndarray
    left_m: np.ndarray
    right_m: np.ndarray
    defects: list[profile.Defect]
    #: extra settlement of the loaded rail under a wheel from the variation of
    #: support stiffness [m] (negative = softer, the wheel sinks more); seen by
    #: the wheels, not by the optical reference; shape (n,)
    loaded_m: np.ndarray | None = None

    @property
    def mean_m(self) -> np.ndarray:
        return 0.5 * (self.left_m + self.right_m)

    @property
    def wheel_mean_m(self) -> np.ndarray:
        """Mean level the wheels ride on: geometry plus loaded settlement."""
        return self.mean_m if self.loaded_m is None else self.mean_m + self.loaded_m


@dataclass
class SimData:
    """All arrays of a run, measured and true (SI unless named otherwise)."""

    config: SimConfig
    t_s: np.ndarray  # (n,)
    x_tg_m: np.ndarray  # (n,) true distance of the TG point along the run
    forces_kn: dict[str, np.ndarray]  # measured, NaN in dropouts
    forces_true_n: dict[str, np.ndarray]
    v_kmh: np.ndarray  # measured
    pulses: np.ndarray  # int64
    temp_c: np.ndarray
    gnss_t_s: np.ndarray  # (m,)
    lat_deg: np.ndarray
    lon_deg: np.ndarray
    ref_km: np.ndarray  # (r,)
    ref_left_mm: np.ndarray
    ref_right_mm: np.ndarray
    truth: dict


_TRACK_STREAMS = ("profile_mean", "profile_cross", "defects", "curves", "support", "sleepers", "welds")


def _streams(seed: int, track_seed: int | None = None) -> dict[str, np.random.Generator]:
    # independent streams, so that turning one part off does not change the others;
    # the track's streams come from track_seed when it is given
    # appended names get new streams without changing the earlier ones (spawn is by index)
    names: tuple[str, ...] = (
        *_TRACK_STREAMS[:4],
        "speed",
        "daq",
        "gnss",
        "reference",
        "temp",
        "support",
        "lateral",
    )
    names += ("sleepers", "oor", "daq_b", "welds", "daq_c")
    children = np.random.SeedSequence(seed).spawn(len(names))
    out = {n: np.random.default_rng(c) for n, c in zip(names, children, strict=True)}
    if track_seed is not None:
        track = np.random.SeedSequence(track_seed).spawn(len(names))
        out.update(
            {n: np.random.default_rng(c) for n, c in zip(names, track, strict=True) if n in _TRACK_STREAMS}
        )
    return out


def _cfg_streams(config: SimConfig) -> dict[str, np.random.Generator]:
    return _streams(config.seed, config.track_seed)


def _edit_defects(defects: list[profile.Defect], config: SimConfig) -> list[profile.Defect]:
    """Apply ``grow_defects`` and ``add_defects`` to the drawn defects (no random draw)."""
    out = list(defects)
    for i, extra in config.grow_defects:
        if i >= len(out):
            raise _config_error(f"grow_defects index {i}: the track has {len(out)} defect(s)")
        d = out[i]
        depth = round(d.depth_mm + extra, 2)
        limit = 1e3 * profile.DEFECT_MAX_CURVATURE * d.length_m**2 / (2 * np.pi**2)
        if depth > limit:
            raise _config_error(
                f"grow_defects {(i, extra)!r}: {depth} mm over {d.length_m} m exceeds the curvature "
                f"limit ({limit:.2f} mm)"
            )
        out[i] = profile.Defect(d.x_start_m, depth, d.length_m, d.rail, d.kind)
    for x0, depth, length in config.add_defects:
        out.append(profile.Defect(float(x0), float(depth), float(length), "both", "new dip"))
    return sorted(out, key=lambda d: d.x_start_m)


def rail_profile(config: SimConfig, x_lo_m: float, x_hi_m: float) -> RailProfile:
    """The run's true rail profiles between x_lo_m and x_hi_m (m along the run).

    Deterministic in (spectrum, seed, grid extent); defects are placed within
    [0, length] of the run.
    """
    rng = _cfg_streams(config)
    n = int(np.ceil((x_hi_m - x_lo_m) / PROFILE_DX_M)) + 1
    x = x_lo_m + PROFILE_DX_M * np.arange(n)
    length_m = config.length_km * 1000
    if config.flat_track:
        z = np.zeros(n)
        return RailProfile(x, z, z.copy(), [], None)
    mean = profile.synthesise(
        lambda w: profile.vertical_psd(config.spectrum, w), n, PROFILE_DX_M, rng["profile_mean"]
    )
    if config.cross_level:
        diff = profile.synthesise(
            lambda w: profile.cross_level_psd(config.spectrum, w),
            n,
            PROFILE_DX_M,
            rng["profile_cross"],
        )
    else:
        diff = np.zeros(n)
    left, right = mean + diff / 2, mean - diff / 2
    n_def = round(config.length_km) if config.n_defects is None else config.n_defects
    if config.n_defects is None and config.length_km >= 0.5:
        n_def = max(n_def, 1)
    defects = profile.draw_defects(n_def, 0.05 * length_m, 0.95 * length_m, rng["defects"])
    defects = _edit_defects(defects, config)
    for d in defects:
        dip = profile.defect_shape(x, d)
        # without cross-level the rails stay identical: a one-rail dip takes both
        if d.rail in ("left", "both") or not config.cross_level:
            left = left + dip
        if d.rail in ("right", "both") or not config.cross_level:
            right = right + dip
    loaded = None
    if config.support_variation:
        # relative support-stiffness variation eps = k0/k(x) - 1, Gaussian,
        # exponential correlation; the static wheel load settles the rail by
        # Q0/k(x) instead of Q0/k0
        ell = SUPPORT_CORRELATION_M
        eps = profile.synthesise(
            lambda w: SUPPORT_SD**2 * 2 * ell / np.pi / (1 + (w * ell) ** 2),
            n,
            PROFILE_DX_M,
            rng["support"],
            wavelength_min_m=0.6,
            wavelength_max_m=200.0,
        )
        p = CoachParams()
        loaded = -p.static_wheel_load_n / p.k_t * eps
    return RailProfile(x, left, right, defects, loaded)


def _world_a_forces(config, p, rail, curves, t, v, s, s_in, xw_rel, n_lead, fs, rng):
    """World A's true and measured forces of the leading bogie (samples.vehicle, samples.daq)."""
    n = t.size
    xw_in = s_in[None, :] + xw_rel[:, None]
    u_mean = np.vstack([np.interp(xw_in[i], rail.x_m, rail.wheel_mean_m) for i in range(4)])
    cross_angle = (rail.left_m - rail.right_m) / (2 * p.b0)
    u_roll = np.vstack([np.interp(xw_in[i], rail.x_m, cross_angle) for i in range(4)])
    xw = xw_in[:, n_lead:]  # (4, n) true positions of wheelsets 1-4

    # dynamics: exact FOH by modes; only the instrumented wheelsets 1, 2 are output
    h = 1.0 / fs
    a, b, c, d = vertical_model(p).state_space()
    vert = ModalFOH.from_state_space(a, b, c[:2], d[:2], h)
    a, b, c, d = roll_model(p).state_space()
    roll = ModalFOH.from_state_space(a, b, c[:2], d[:2], h)
    q_sum = static_contact_forces(p)[:2, None] + vert.simulate(u_mean)[:, n_lead:]  # (2, n) N
    dq = roll.simulate(u_roll)[:, n_lead:]

    # quasi-static load transfer in curves (cant deficiency; + = more load on the left)
    if curves:
        for i in range(2):
            kappa, cant = profile.curvature_and_cant(xw[i], curves)
            a_nc = v**2 * np.abs(kappa) - G_MPS2 * cant / (2 * p.b0)
            dq[i] += -np.sign(kappa) * p.bogie_share_kg * a_nc * p.cog_height_m / (4 * p.b0)
    true_n = {
        "Q_fR": q_sum[0] / 2 - dq[0],
        "Q_fL": q_sum[0] / 2 + dq[0],
        "Q_rR": q_sum[1] / 2 - dq[1],
        "Q_rL": q_sum[1] / 2 + dq[1],
    }
    # a wheel cannot pull on the rail: where the linear model goes below zero
    # the wheel has lifted and the contact force is zero (counted in truth.json)
    contact_loss = {k: int(np.count_nonzero(q < 0.0)) for k, q in true_n.items()}
    true_n = {k: np.maximum(q, 0.0) for k, q in true_n.items()}

    # DAQ
    err = daq.draw_errors(
        config.noise,
        float(t[-1]),
        config.length_km,
        rng["daq"],
        FORCE_CHANNELS,
        contact_position=config.contact_position_error,
    )
    d_nom = config.wheel_diameter_nominal_m
    d_true = d_nom * (1.0 + err.wheel_diameter_error)
    theta = s / (d_true / 2)
    r_daq = rng["daq"]
    line8 = daq.narrow_band(n, fs, err.line_8hz_hz, err.line_8hz_rms_kn, r_daq)
    drop = daq.dropout_mask(t, err.dropouts_s)
    # lateral wheelset motion along the track (for the contact-position error)
    y_grid = daq.lateral_motion(
        rail.x_m.size, PROFILE_DX_M, err.lateral_rms_mm, err.lateral_wavelength_m, rng["lateral"]
    )
    lateral = {"f": np.interp(xw[0], rail.x_m, y_grid), "r": np.interp(xw[1], rail.x_m, y_grid)}
    forces_kn = {}
    for name in FORCE_CHANNELS:
        # each wheelset's wheel angle is offset by its own phase (drawn per channel)
        q = daq.apply_force_errors(
            true_n[name] / 1000.0,
            err.forces[name],
            line8,
            theta,
            r_daq,
            lateral_mm=lateral[name[2]],
            side=1.0 if name.endswith("L") else -1.0,
        )
        q[drop] = np.nan
        forces_kn[name] = q
    v_kmh = v * 3.6
    if config.noise:
        v_kmh = np.maximum(v_kmh + err.speed_noise_kmh * r_daq.standard_normal(n), 0.0)
        v_kmh[v == 0.0] = 0.0  # a Doppler radar reads zero at standstill

    static = static_contact_forces(p)
    vehicle = {
        "world": "a",
        "parameters": p.to_dict(),
        "source": SOURCE,
        "vertical_dof": list(vertical_model(p).dof_names),
        "roll_dof": list(roll_model(p).dof_names),
        "vertical_modes_hz": sorted(round(float(abs(x)) / (2 * np.pi), 3) for x in vert.lam),
        "roll_modes_hz": sorted(round(float(abs(x)) / (2 * np.pi), 3) for x in roll.lam),
        "wheelset_x_m_rel_leading_bogie": p.wheelset_positions_m().tolist(),
        "wheelset_x_m_rel_tg_point": xw_rel.tolist(),
        "instrumented": "leading bogie: Q_f* = wheelset 1 (front), Q_r* = wheelset 2 (rear)",
        "static_wheel_load_n": {
            "Q_fR": static[0] / 2,
            "Q_fL": static[0] / 2,
            "Q_rR": static[1] / 2,
            "Q_rL": static[1] / 2,
        },
        "static_bogie_load_n": float(static[0] + static[1]),
        "bogie_weight_share_n": p.bogie_share_kg * G_MPS2,
        "discretisation": "exact first-order hold, modal decomposition, lfilter per mode",
        "contact_loss_samples": contact_loss,
        "true_force_range_kn": {
            k: [round(float(q.min()) / 1e3, 3), round(float(q.max()) / 1e3, 3)] for k, q in true_n.items()
        },
    }
    return err, true_n, forces_kn, v_kmh, d_true, vehicle


def synthesise_run(config: SimConfig) -> SimData:
    """Simulate one run in memory (no files).  See :func:`simulate_run`."""
    config.validate()
    rng = _cfg_streams(config)
    p = CoachParams()
    fs = float(config.sample_rate_hz)
    length_m = config.length_km * 1000.0

    # motion of the TG reference point (true distance)
    t_c, v_c, phases = speed_plan(config.speed_kmh, length_m, config.accel_mps2, config.stop, rng["speed"])
    motion: Motion = sample_motion(t_c, v_c, length_m, fs, phases)
    t, v, s = motion.t_s, motion.v_mps, motion.s_m
    n = t.size

    # geometry, on a grid that covers every wheelset and the TG point
    coach: CoachParams | world_b.CoachB | world_c.CoachC = p
    if config.world == "b":
        coach = world_b.CoachB()
    elif config.world == "c":
        coach = world_c.CoachC()
    positions = coach.wheelset_positions_m()
    xw_rel = positions + config.iws_offset_m  # wheelsets relative to the TG point
    # a fixed extent (not speed-dependent), so the same track_seed and length
    # give the same track at any speed
    x_lo = -TRACK_MARGIN_M
    x_hi = length_m + TRACK_MARGIN_M
    if min(0.0, xw_rel.min()) - v[0] * LEAD_IN_S < x_lo + 1.0 or xw_rel.max() > TRACK_MARGIN_M - 1.0:
        raise _config_error("speed_kmh or iws_offset_m too large for the simulated track margin")
    # world B's wheels feel its discrete sleepers, world C's its continuous uniform
    # foundation, instead of world A's random support
    rail = rail_profile(
        replace(config, support_variation=False) if config.world in ("b", "c") else config, x_lo, x_hi
    )
    welds: dict = {}
    if config.world == "c" and not config.flat_track:  # welds every 25 m: geometry both see
        wl, wr, welds = world_c.weld_geometry(rail.x_m, rng["welds"])
        rail = replace(rail, left_m=rail.left_m + wl, right_m=rail.right_m + wr)
    curves = profile.draw_curves(length_m + 50.0, rng["curves"]) if config.curves else []
    r_temp = rng["temp"]
    temp_c = 18.0 + 6.0 * (1.0 - np.exp(-t / 900.0))
    if config.noise:
        temp_c = temp_c + 0.05 * r_temp.standard_normal(n)

    # the rail inputs each wheelset sees, in time; a lead-in at the initial
    # speed lets the start transient die out before the first recorded sample
    n_lead = int(round(LEAD_IN_S * fs))
    s_in = np.concatenate([s[0] + v[0] * np.arange(-n_lead, 0) / fs, s])
    if config.world in ("b", "c"):
        world = world_b if config.world == "b" else world_c
        wf = world.synthesise_forces(
            config, rail, curves, t, v, s_in, xw_rel, n_lead, fs, rng, temp_c, FORCE_CHANNELS
        )
        err, true_n, forces_kn, v_kmh = wf.errors, wf.true_n, wf.forces_kn, wf.v_kmh
        d_true = config.wheel_diameter_nominal_m * (1.0 + err.wheel_diameter_error)
        vehicle_truth: dict = wf.vehicle
        support_truth: dict = (
            {"enabled": not config.flat_track, "model": "discrete sleepers (world B)", **wf.support}
            if config.world == "b"
            else {
                "enabled": False,
                "model": "continuous uniform foundation under a rail beam (world C)",
                "welds": welds,
            }
        )
    else:
        err, true_n, forces_kn, v_kmh, d_true, vehicle_truth = _world_a_forces(
            config, p, rail, curves, t, v, s, s_in, xw_rel, n_lead, fs, rng
        )
        support_truth = {
            "enabled": config.support_variation and not config.flat_track,
            "stiffness_sd": SUPPORT_SD,
            "correlation_length_m": SUPPORT_CORRELATION_M,
            "model": "the wheels ride on mean level - Q0/k_t * eps(x), eps = k0/k(x) - 1; "
            "the optical reference sees the unloaded geometry only",
            "loaded_settlement_sd_mm": (
                float(np.std(rail.loaded_m) * 1e3) if rail.loaded_m is not None else 0.0
            ),
        }
    d_nom = config.wheel_diameter_nominal_m
    pulses = np.floor(s / (np.pi * d_true) * config.pulses_per_rev).astype(np.int64)

    # GNSS: antenna over the TG point, fixes every 1/gnss_rate_hz
    step = fs / config.gnss_rate_hz
    gi = np.unique(np.round(np.arange(0, n, step)).astype(np.int64))
    gi = gi[gi < n]
    lat, lon = plan_position(s[gi], curves, 43.7696, 11.2558, 150.0)
    if config.noise:
        rg = rng["gnss"]
        m = gi.size
        de = err.gnss_noise_m * rg.standard_normal(m) + daq.slow_noise(
            m, config.gnss_rate_hz, err.gnss_bias_m, 0.02, rg
        )
        dn = err.gnss_noise_m * rg.standard_normal(m) + daq.slow_noise(
            m, config.gnss_rate_hz, err.gnss_bias_m, 0.02, rg
        )
        lat = lat + np.rad2deg(dn / 6_371_000.0)
        lon = lon + np.rad2deg(de / (6_371_000.0 * np.cos(np.deg2rad(43.7696))))

    # optical reference on the odometer grid (it shares the tacho): odometer d
    # corresponds to true position d * D_true / D_nom of the TG point
    odo_end = float(pulses[-1]) / config.pulses_per_rev * np.pi * d_nom
    d_ref = np.arange(0.0, odo_end + 1e-9, REFERENCE_DX_M)
    x_ref = d_ref * d_true / d_nom
    ll_l = np.interp(x_ref, rail.x_m, rail.left_m) * 1e3
    ll_r = np.interp(x_ref, rail.x_m, rail.right_m) * 1e3
    if config.noise:
        rr = rng["reference"]
        for ll in (ll_l, ll_r):
            ll += err.reference_noise_mm * rr.standard_normal(d_ref.size)
            ll += daq.correlated_error(
                d_ref.size,
                REFERENCE_DX_M,
                err.reference_error_mm,
                err.reference_error_correlation_m,
                rr,
            )
    sign = 1.0 if config.direction == "increasing" else -1.0
    ref_km = (config.start_chainage_m + sign * d_ref) / 1000.0

    truth = _truth(config, rail, curves, motion, err, d_nom, d_true, vehicle_truth, support_truth, odo_end)
    return SimData(
        config,
        t,
        s,
        forces_kn,
        true_n,
        v_kmh,
        pulses,
        temp_c,
        t[gi],
        lat,
        lon,
        ref_km,
        ll_l,
        ll_r,
        truth,
    )


def _truth(config, rail, curves, motion, err, d_nom, d_true, vehicle, support, odo_end) -> dict:
    sign = 1.0 if config.direction == "increasing" else -1.0

    def chain(x: float) -> float:
        return round(config.start_chainage_m + sign * x, 3)

    t, v, s = motion.t_s, motion.v_mps, motion.s_m
    k1 = max(int(round(config.sample_rate_hz)), 1)
    return {
        "generator": {"module": "samples.simulate", "version": GENERATOR_VERSION, "world": config.world},
        # the defect edits and the ablations only when used, so that older truth files stay byte for byte
        "config": {
            k: v for k, v in asdict(config).items() if k not in ("grow_defects", "add_defects", "ablate") or v
        },
        "conventions": {
            "level": "mm, positive = rail up, a dip is negative",
            "x_m": "true distance along the run of the TG reference point; "
            "chainage = start_chainage_m " + ("+" if sign > 0 else "-") + " x_m",
            "odometer": "odometer_m = x_m * D_nominal / D_true (tacho counted on the true wheel, "
            "converted with the nominal diameter); the reference is on the odometer chainage",
            "iws_offset_m": "leading-bogie centre position relative to the TG point, +forward",
            "defects.chainage_m": "TRUE chainage of the dip centre; "
            "chainage_odometer_m is where the "
            "odometer-based recording and reference put it (they differ by the wheel-diameter "
            "error)",
        },
        "profile": {
            "spectrum": config.spectrum,
            "seed": config.seed if config.track_seed is None else config.track_seed,
            "seed_role": "track_seed" if config.track_seed is not None else "seed",
            "vertical_psd": "one-sided, m^2/(rad/m), of the mean of the two rails; "
            + (
                "S = Av Wc^2 / ((W^2 + Wr^2)(W^2 + Wc^2))"
                if config.spectrum in profile.GERMAN
                else "piecewise power law S ~ W^-n, continuous, from S at 10 m"
                if config.spectrum in profile.POWER_LAW
                else "S = k Av Wc^2 / (W^2 (W^2 + Wc^2)), Av in cm^2 rad/m"
            ),
            "parameters": (
                {
                    "S_10m_m2_per_rad_per_m": profile.POWER_LAW[config.spectrum][0],
                    "breakpoints_m": list(profile.POWER_LAW[config.spectrum][1]),
                    "slopes": list(profile.POWER_LAW[config.spectrum][2]),
                    "cross_level_Ws": profile.POWER_LAW_WS,
                }
                if config.spectrum in profile.POWER_LAW
                else {
                    "Av_m_rad": profile.GERMAN[config.spectrum][0],
                    "Wc": profile.GERMAN_WC,
                    "Wr": profile.GERMAN_WR,
                    "Ws": profile.GERMAN_WS,
                    "Ac_m_rad": profile.GERMAN[config.spectrum][1],
                }
                if config.spectrum in profile.GERMAN
                else {
                    "Av_cm2_rad_per_m": profile.FRA[config.spectrum][0],
                    "k": profile.FRA_K,
                    "Wc": profile.FRA_WC,
                    "Ws": profile.FRA[config.spectrum][1],
                }
            ),
            "cross_level_psd": "one-sided, m^2/(rad/m), of z_L - z_R (see samples/profile.py)",
            "wavelength_band_m": [profile.WAVELENGTH_MIN_M, profile.WAVELENGTH_MAX_M],
            "grid_dx_m": PROFILE_DX_M,
            "flat_track": config.flat_track,
            "cross_level": config.cross_level,
            "support_variation": support,
            "regenerate": "samples.simulate.rail_profile("
            "SimConfig(**truth['config']), x_lo_m, x_hi_m) "
            f"with x_lo_m={rail.x_m[0]:.3f}, x_hi_m={rail.x_m[-1]:.3f}",
            "x_lo_m": float(rail.x_m[0]),
            "x_hi_m": float(rail.x_m[-1]),
        },
        "defects": [
            {
                "chainage_m": chain(dd.x_centre_m),
                "depth_mm": dd.depth_mm,
                "length_m": dd.length_m,
                "rail": dd.rail,
                "kind": dd.kind,
                "x_start_m": dd.x_start_m,
                "chainage_start_m": chain(dd.x_start_m),
                "chainage_end_m": chain(dd.x_start_m + dd.length_m),
                "odometer_centre_m": round(dd.x_centre_m * d_nom / d_true, 3),
                # where the recording and the reference (odometer-based) put it
                "chainage_odometer_m": chain(dd.x_centre_m * d_nom / d_true),
            }
            for dd in rail.defects
        ],
        "curves": [
            {
                **asdict(cv),
                "chainage_start_m": chain(cv.x_start_m),
                "chainage_end_m": chain(cv.x_end_m),
            }
            for cv in curves
        ],
        "vehicle": vehicle,
        "odometry": {
            "wheel_diameter_nominal_m": d_nom,
            "wheel_diameter_true_m": d_true,
            "pulses_per_rev": config.pulses_per_rev,
            "odometer_end_m": odo_end,
            "true_end_m": float(s[-1]),
            "iws_offset_m": config.iws_offset_m,
        },
        "speed": {
            "phases": motion.phases,
            "mean_kmh": float(np.mean(v) * 3.6),
            "min_kmh": float(np.min(v) * 3.6),
            "max_kmh": float(np.max(v) * 3.6),
            "max_abs_accel_mps2": float(np.max(np.abs(np.diff(v))) * config.sample_rate_hz)
            if t.size > 1
            else 0.0,
            "duration_s": float(t[-1]),
            "per_second": {
                "t_s": [round(float(x), 3) for x in t[::k1]],
                "v_kmh": [round(float(x) * 3.6, 4) for x in v[::k1]],
                "x_m": [round(float(x), 4) for x in s[::k1]],
            },
        },
        "sensor_errors": err.to_dict(),
    }


def _write_all(out_dir: Path, jobs: list[tuple[Path, Callable[[Path], object]]]) -> None:
    """Write every file through :func:`schemas.atomic.atomic_file` (a unique
    temporary in ``out_dir``, never a guessable name a symlink could sit at),
    renaming them only when all are written; on any failure remove the
    temporaries (and ``out_dir`` if it was new)."""
    created = not out_dir.exists()
    out_dir.mkdir(parents=True, exist_ok=True)
    try:
        with contextlib.ExitStack() as stack:
            # keep the suffix in the temporary name: some libraries insist on it
            tmps = [(stack.enter_context(atomic_file(p, suffix=p.suffix)), w) for p, w in jobs]
            for tmp, writer in tmps:
                writer(tmp)
    except BaseException:
        if created and not any(out_dir.iterdir()):
            out_dir.rmdir()
        raise


def simulate_run(out_dir: Path, config: SimConfig = SimConfig()) -> SimResult:
    """Simulate one run and write it to ``out_dir`` (created if needed).

    Every file is first written to a temporary name in ``out_dir``; they are
    renamed only when all four are complete, so a failure leaves no partial
    output behind.

    Parameters
    ----------
    out_dir : target folder
    config : the run's parameters; bad values raise ConfigError (a ValueError)

    Returns
    -------
    SimResult with the paths written, n_samples, duration_s, length_m, elapsed_s

    Examples
    --------
    >>> import tempfile, pathlib
    >>> r = simulate_run(pathlib.Path(tempfile.mkdtemp()), SimConfig(length_km=0.1, format="tdms"))
    >>> r.recording.suffix
    '.tdms'
    """
    t0 = time.perf_counter()
    config.validate()
    out_dir = Path(out_dir)
    data = synthesise_run(config)
    raw_name = writers.RAW_NAME[config.format]
    raw = out_dir / raw_name
    cmap = out_dir / "channels.toml"
    ref = out_dir / "reference.csv"
    truth = out_dir / "truth.json"
    cmap_text = writers.channel_map(data, raw_name, ref.name)
    truth_text = json.dumps(data.truth, indent=1) + "\n"
    _write_all(
        out_dir,
        [
            (raw, lambda p: writers.write_raw(p, data)),
            (ref, lambda p: writers.write_reference(p, data)),
            (cmap, lambda p: p.write_text(cmap_text, encoding="utf-8")),
            (truth, lambda p: p.write_text(truth_text, encoding="utf-8")),
        ],
    )
    return SimResult(
        out_dir=out_dir,
        recording=raw,
        channel_map=cmap,
        reference=ref,
        truth=truth,
        n_samples=int(data.t_s.size),
        duration_s=float(data.t_s[-1]),
        length_m=float(data.truth["odometry"]["true_end_m"]),
        elapsed_s=time.perf_counter() - t0,
        format=config.format,
        files=(raw, cmap, ref, truth),
    )
