"""The README figure: profile, forces and the profile's spectrum of one run.

python -m samples.figure [OUT.png]
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import scipy.signal

from samples import profile
from samples.simulate import SimConfig, rail_profile, synthesise_run
from schemas.atomic import atomic_file


def make_figure(path: Path, config: SimConfig | None = None) -> Path:
    """Write a 3-panel PNG (rails + reference, measured forces, PSD vs target)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cfg = config or SimConfig(speed_kmh=160.0, length_km=2.0, seed=160, track_seed=7)
    data = synthesise_run(cfg)
    truth = data.truth
    d = max(truth["defects"], key=lambda e: e["depth_mm"] / e["length_m"])  # the sharpest dip
    x0 = d["chainage_odometer_m"] - cfg.start_chainage_m - 100.0  # window around the defect
    win = (x0, x0 + 200.0)
    rail = rail_profile(cfg, truth["profile"]["x_lo_m"], truth["profile"]["x_hi_m"])
    # plot everything on the odometer chainage, as the recording and the TG report it
    odo = truth["odometry"]["wheel_diameter_nominal_m"] / truth["odometry"]["wheel_diameter_true_m"]

    fig, ax = plt.subplots(3, 1, figsize=(8.0, 7.2), dpi=90)
    ch0 = cfg.start_chainage_m
    xo = rail.x_m * odo
    sel = (xo >= win[0]) & (xo <= win[1])
    ax[0].plot(ch0 + xo[sel], rail.left_m[sel] * 1e3, lw=1.0, label="left rail (true)")
    ax[0].plot(ch0 + xo[sel], rail.right_m[sel] * 1e3, lw=1.0, label="right rail (true)")
    rsel = (data.ref_km * 1000 >= ch0 + win[0]) & (data.ref_km * 1000 <= ch0 + win[1])
    ax[0].plot(
        data.ref_km[rsel] * 1000,
        data.ref_left_mm[rsel],
        ".",
        ms=1.5,
        color="k",
        label="TG reference, left",
    )
    ax[0].set_ylabel("level [mm]")
    ax[0].set_title(
        f"{d['kind']}: {d['depth_mm']} mm over {d['length_m']} m at "
        f"{d['chainage_odometer_m']:.0f} m ({d['rail']}); odometer chainage",
        fontsize=9,
    )
    ax[0].legend(fontsize=7, loc="lower left", ncol=3)

    # forces against the leading bogie's chainage
    s = np.interp(data.t_s, truth["speed"]["per_second"]["t_s"], truth["speed"]["per_second"]["x_m"])
    xb = s * odo + cfg.iws_offset_m
    fsel = (xb >= win[0]) & (xb <= win[1])
    for name in ("Q_fR", "Q_fL", "Q_rR", "Q_rL"):
        ax[1].plot(ch0 + xb[fsel], data.forces_kn[name][fsel], lw=0.3, alpha=0.6, label=name)
    qsum = sum(np.nan_to_num(data.forces_kn[k], nan=np.nanmean(data.forces_kn[k])) for k in data.forces_kn)
    sos = scipy.signal.butter(4, 20.0, fs=cfg.sample_rate_hz, output="sos")
    ax[1].plot(
        ch0 + xb[fsel],
        scipy.signal.sosfiltfilt(sos, qsum / 4)[fsel],
        "k",
        lw=1.2,
        label="mean of 4, < 20 Hz",
    )
    ax[1].set_ylabel("wheel force [kN]")
    ax[1].set_xlabel("chainage of the leading-bogie centre [m]")
    ax[1].legend(fontsize=7, ncol=5, loc="lower left")
    ax[1].set_title(f"measured IWS forces at {cfg.speed_kmh:g} km/h (with DAQ errors)", fontsize=9)

    # PSD of a long mean profile against the target
    long = rail_profile(SimConfig(spectrum=cfg.spectrum, n_defects=0, length_km=40.0, seed=3), 0.0, 40_000.0)
    dx = long.x_m[1] - long.x_m[0]
    f, p = scipy.signal.welch(long.mean_m, fs=1 / dx, nperseg=int(1024 / dx))
    lam = 1 / f[1:]
    ax[2].loglog(lam, p[1:] / (2 * np.pi), lw=0.8, label="synthesised mean profile (40 km)")
    ax[2].loglog(
        lam,
        profile.vertical_psd(cfg.spectrum, 2 * np.pi / lam),
        "k--",
        lw=1.0,
        label=f"target {cfg.spectrum}",
    )
    ax[2].axvspan(3, 70, color="0.9", zorder=0)
    ax[2].set_xlim(200, 1)
    target = profile.vertical_psd(cfg.spectrum, 2 * np.pi / np.array([200.0, 1.0]))
    ax[2].set_ylim(target[1] / 10, target[0] * 10)
    ax[2].set_xlabel("wavelength [m]  (shaded: 3-70 m, tested within +/-25 %)")
    ax[2].set_ylabel("PSD [m^2/(rad/m)]")
    ax[2].legend(fontsize=7)
    fig.tight_layout()
    path = Path(path)
    with atomic_file(path, suffix=path.suffix) as tmp:
        fig.savefig(tmp)
    plt.close(fig)
    return path


if __name__ == "__main__":
    out = Path(sys.argv[1]) if len(sys.argv) > 1 else Path(__file__).resolve().parent / "simulator.png"
    print(make_figure(out))
