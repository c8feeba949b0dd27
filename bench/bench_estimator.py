"""Estimator speed, as ratios against a baseline run in the same process.

    .venv/bin/python bench/bench_estimator.py [--campaign DIR] [--n-core 10000000]

1. Core: the discretised model filters (force sum -> high-passed
   displacement) in M samples/s, against a literal ``scipy.signal.lsim`` of
   the same model (the 6-state METHOD.md state space in series with the
   high-pass) on the same samples.
2. End to end: a 30 km run at 160 km/h (simulated once into a temporary
   campaign unless --campaign has runs/b30): read Parquet, estimate, write
   profile.parquet, per model; wall and process CPU time; then coach10's
   ``--streaming``: the command's default (held back 2 s) and the causal
   stream (``--lookahead 0``), each as a ratio to the batch's CPU.
Nothing here is asserted: the figures are printed (and docs/estimator.md
quotes them).
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import scipy.signal

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from estimator.linear import highpass_state_space
from estimator.models import (
    get_model,  # noqa: E402
    halfcoach3,  # noqa: E402
)
from estimator.models.halfcoach3 import (
    HalfCoach3Params,  # noqa: E402
    literal_state_space,  # noqa: E402
)

FS = 1000.0


def _best(fn, repeat: int = 3) -> float:
    best = np.inf
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t)
    return best


def bench_core(n: int, n_lsim: int) -> None:
    rng = np.random.default_rng(0)
    u = 200e3 + np.cumsum(rng.standard_normal(n)) * 30.0
    p = HalfCoach3Params()
    f = halfcoach3.design(p, FS)
    t_core = _best(lambda: f.apply(u, start="steady"))
    A, B, C, D = literal_state_space(p)
    Ah, Bh, Ch, Dh = highpass_state_space(0.1)
    sys_hp = (
        np.block([[A, np.zeros((6, 2))], [Bh @ C, Ah]]),
        np.vstack([B, Bh @ D]),
        np.hstack([Dh @ C, Ch]),
        Dh @ D,
    )
    t_axis = np.arange(n_lsim) / FS
    x = u[:n_lsim] - u[0]
    t_lsim = _best(lambda: scipy.signal.lsim(sys_hp, x, t_axis), repeat=1)
    core = n / t_core / 1e6
    lsim_rate = n_lsim / t_lsim / 1e6
    print(f"core halfcoach3   : {core:8.1f} M samples/s  ({n:,} samples in {t_core * 1e3:.1f} ms)")
    print(f"literal lsim      : {lsim_rate:8.3f} M samples/s  ({n_lsim:,} samples in {t_lsim:.2f} s)")
    print(f"ratio core / lsim : {core / lsim_rate:8.0f} x")
    for name in ("halfcoach5", "coach10"):
        spec = get_model(name)
        filt = spec.design(spec.params_type(), FS, 0.1)
        uu = np.vstack([u] * spec.inputs(np.zeros((4, 1))).shape[0])
        uu = spec.expand(uu, np.arange(n) * 0.04, spec.params_type())
        t = _best(lambda filt=filt, uu=uu: filt.apply(uu - uu[:, :1]), repeat=2)
        print(
            f"core {name:12} : {n / t / 1e6:8.1f} M samples/s (time steps; {uu.shape[0]} inputs, {filt.n_out} outputs)"
        )


def bench_end_to_end(campaign: Path | None) -> None:
    from trackforce.stages.estimate import estimate_run

    if campaign is None or not (campaign / "runs" / "b30").exists():
        from ingest.run_folder import ingest_run
        from samples.simulate import SimConfig, simulate_run

        tmp = Path(tempfile.mkdtemp(prefix="tf-bench-"))
        raw = tmp / "raw"
        t = time.perf_counter()
        simulate_run(raw, SimConfig(speed_kmh=160.0, length_km=30.0, seed=1))
        campaign = tmp / "camp"
        ingest_run(raw / "recording.csv", raw / "channels.toml", campaign, run_id="b30")
        print(f"(simulated + ingested a 30 km run in {time.perf_counter() - t:.0f} s: {campaign})")
    run = campaign / "runs" / "b30"
    batch_cpu: dict[str, float] = {}
    for model in ("halfcoach3", "halfcoach5", "coach10"):
        estimate_run(run, model=model)  # warm caches (imports, file system)
        w = c = np.inf
        for _ in range(3):
            t0, c0 = time.perf_counter(), time.process_time()
            estimate_run(run, model=model)
            w, c = min(w, time.perf_counter() - t0), min(c, time.process_time() - c0)
        batch_cpu[model] = c
        print(
            f"30 km end to end {model:10}: {w:.3f} s wall, {c:.3f} s CPU (read Parquet, estimate, write profile)"
        )
    for model in ("coach10",):
        for label, seconds in STREAMS:
            w, c = time_stream(run, model, seconds)
            print(
                f"30 km streaming   {model:10}: {w:.3f} s wall, {c:.3f} s CPU (1 s chunks, {label}; "
                f"{c / batch_cpu[model]:.1f}x the batch's CPU)"
            )


#: the streams of ``estimate --streaming`` timed: its default first (held back
#: ``--lookahead`` 2 s), then the causal one (``--lookahead 0``)
STREAMS: tuple[tuple[str, float | None], ...] = (
    ("held back, the default", None),
    ("causal, --lookahead 0", 0.0),
)


def time_stream(run: Path, model: str, lookahead_s: float | None) -> tuple[float, float]:
    """(wall, process CPU) [s] of ``estimate RUN --streaming --lookahead S`` (None: the
    command's default), 1 s chunks; it writes RUN/profile.parquet as the command does."""
    from trackforce.stages.estimate import estimate_run, streaming_lookahead

    t0, c0 = time.perf_counter(), time.process_time()
    estimate_run(run, model=model, streaming=True, chunk_s=1.0, lookahead=streaming_lookahead(lookahead_s))
    return time.perf_counter() - t0, time.process_time() - c0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--campaign", type=Path, default=None, help="a campaign with runs/b30 (30 km, 160 km/h)")
    ap.add_argument("--n-core", type=int, default=10_000_000)
    ap.add_argument("--n-lsim", type=int, default=200_000)
    ap.add_argument("--no-end-to-end", action="store_true")
    a = ap.parse_args()
    bench_core(a.n_core, a.n_lsim)
    if not a.no_end_to_end:
        bench_end_to_end(a.campaign)


if __name__ == "__main__":
    main()
