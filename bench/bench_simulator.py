"""Benchmark of the reference simulator: a 30 km run at 160 km/h, 1 kHz.

Target (issue 3): <= 30 s on the project machine (2 cores).  Reports the
wall time of each stage and, as the in-process baseline DESIGN.md asks for,
the ratio of the modal FOH filter to scipy.signal.lsim on the same model
(lsim timed on a 10 s slice and scaled, the modal filter on the whole run).

    python bench/bench_simulator.py [--length-km 30] [--format csv]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np
import scipy.signal

from samples.simulate import FORMATS, SimConfig, simulate_run, synthesise_run
from samples.vehicle import CoachParams, ModalFOH, vertical_model


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--length-km", type=float, default=30.0)
    ap.add_argument("--speed-kmh", type=float, default=160.0)
    ap.add_argument("--format", choices=FORMATS, default="csv")
    args = ap.parse_args()
    cfg = SimConfig(speed_kmh=args.speed_kmh, length_km=args.length_km, format=args.format)

    t0 = time.perf_counter()
    data = synthesise_run(cfg)
    t_sim = time.perf_counter() - t0
    with tempfile.TemporaryDirectory() as tmp:
        res = simulate_run(Path(tmp) / "run", cfg)
        size_mb = sum(p.stat().st_size for p in res.files) / 1e6
    n = data.t_s.size

    # baseline: lsim of the vertical model on a 10 s slice, scaled to the run
    # (lsim is linear in the length); the modal filter on the whole run
    a, b, c, d = vertical_model(CoachParams()).state_space()
    m = 10_000
    rng = np.random.default_rng(0)
    u = np.cumsum(rng.standard_normal((4, n)), axis=1) * 1e-6
    t1 = time.perf_counter()
    scipy.signal.lsim((a, b, c[:2], d[:2]), u[:, :m].T, np.arange(m) * 1e-3, interp=True)
    t_lsim = (time.perf_counter() - t1) * n / m
    modal = ModalFOH.from_state_space(a, b, c[:2], d[:2], 1e-3)
    t2 = time.perf_counter()
    modal.simulate(u)
    t_modal = time.perf_counter() - t2

    print(
        f"run: {cfg.length_km:g} km at {cfg.speed_kmh:g} km/h, {n} samples "
        f"({n / cfg.sample_rate_hz:.0f} s), "
        f"format {cfg.format}"
    )
    print(f"synthesise (physics + DAQ, no files): {t_sim:6.2f} s")
    print(
        f"simulate_run (incl. writing {size_mb:.0f} MB): {res.elapsed_s:6.2f} s   target <= 30 s: "
        f"{'OK' if res.elapsed_s <= 30 else 'MISSED'}"
    )
    print(
        f"vertical model only: modal FOH {t_modal:.2f} s vs lsim {t_lsim:.2f} s (ratio "
        f"{t_lsim / t_modal:.0f}x)"
    )


if __name__ == "__main__":
    main()
