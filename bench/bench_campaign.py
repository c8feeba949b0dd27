"""Campaign benchmark: `trackforce run` throughput with 2 workers against 1, the
whole campaign against the I/O floor, the cost of a call that has nothing to
do, and the peak memory of a worker.

    python bench/bench_campaign.py                    # 8 runs of 1 km, formats mixed (the issue's figures)
    python bench/bench_campaign.py --scaling 1,4,16   # how the cost grows with the number of runs

The I/O floor is measured in the same session on the same files: every raw
file read with its format's own library (pyarrow.csv, npTDMS, asammdf, mcap
+ json) and written as Parquet (zstd), one file after the other in this
process.  The campaign is run on a LocalCluster started here (its start-up
time is reported apart); simulated files are cached in --work.  Prints
Markdown tables; docs/scaling.md holds the figures measured with the
commands above.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
import time
from pathlib import Path

FORMATS = ("csv", "tdms", "mdf4", "mcap")


def simulated_campaign(work: Path, n_runs: int, length_km: float) -> Path:
    """``n_runs`` simulated runs (formats in turn, speeds 100-200 km/h) and their campaign.toml."""
    from samples.simulate import SimConfig, simulate_run

    root = work / f"campaign_{n_runs}x{length_km:g}km"
    lines = []
    for i in range(n_runs):
        fmt = FORMATS[i % len(FORMATS)]
        d = root / f"run{i:03d}"
        raw = next(iter(d.glob("recording.*")), None)
        if raw is None:
            speed = 100.0 + 100.0 * (i % 5) / 4
            res = simulate_run(
                d, SimConfig(speed_kmh=speed, length_km=length_km, seed=100 + i, track_seed=3, format=fmt)
            )
            raw = res.recording
        lines.append(
            f'[[run]]\nid = "run{i:03d}"\nraw = "{d.name}/{raw.name}"\nmap = "{d.name}/channels.toml"\n'
        )
    (root / "campaign.toml").write_text("\n".join(lines))
    return root


def _floor_one(raw: Path, out: Path) -> None:
    """Read ``raw`` with its format's library, write every column to Parquet."""
    import numpy as np
    import pyarrow as pa
    import pyarrow.parquet as pq

    if raw.suffix == ".csv":
        import pyarrow.csv as pacsv

        table = pacsv.read_csv(raw)
    elif raw.suffix == ".tdms":
        from nptdms import TdmsFile

        f = TdmsFile.read(raw)
        cols = {f"{g.name}/{c.name}": c[:] for g in f.groups() for c in g.channels()}
        n = max(len(v) for v in cols.values())
        table = pa.table({k: np.resize(v, n) if len(v) != n else v for k, v in cols.items()})
    elif raw.suffix == ".mf4":
        from asammdf import MDF

        m = MDF(raw)
        cols = {}
        for gi, g in enumerate(m.groups):
            for s in m.select([(c.name, gi, ci) for ci, c in enumerate(g.channels)]):
                cols[f"{gi}/{s.name}"] = s.samples
        m.close()
        n = max(len(v) for v in cols.values())
        table = pa.table({k: np.resize(v, n) if len(v) != n else v for k, v in cols.items()})
    elif raw.suffix == ".mcap":
        from mcap.reader import make_reader

        rows: dict[str, list] = {}
        with raw.open("rb") as fh:
            for _s, channel, msg in make_reader(fh).iter_messages():
                if channel.topic == "/iws":
                    for k, v in json.loads(msg.data).items():
                        rows.setdefault(k, []).append(v)
        table = pa.table(rows)
    else:
        raise ValueError(raw)
    pq.write_table(table, out, compression="zstd")


def io_floor(root: Path, work: Path) -> float:
    out = work / "floor"
    out.mkdir(exist_ok=True)
    t = time.perf_counter()
    for d in sorted(p for p in root.iterdir() if p.is_dir() and p.name.startswith("run")):
        raw = next(d.glob("recording.*"))
        _floor_one(raw, out / f"{d.name}.parquet")
    return time.perf_counter() - t


def _hwm_mb() -> float:
    return next(int(x.split()[1]) for x in open("/proc/self/status") if x.startswith("VmHWM:")) / 1024


def _warm_up() -> None:
    """Import what the steps use (readers, estimator, figures), as a worker's first task would."""
    import asammdf  # noqa: F401
    import matplotlib.pyplot  # noqa: F401
    import mcap.reader  # noqa: F401
    import nptdms  # noqa: F401

    import ingest.run_folder  # noqa: F401
    import trackforce.stages.calibrate  # noqa: F401
    import trackforce.stages.estimate  # noqa: F401
    import trackforce.stages.report  # noqa: F401
    import viz.figures  # noqa: F401


def campaign(root: Path, out: Path, workers: int, figures: bool) -> dict:
    """One fresh campaign on a new LocalCluster of ``workers``; then the same call again."""
    from distributed import Client, LocalCluster

    from trackforce.campaign.steps import Status
    from trackforce.stages.run import run_campaign

    shutil.rmtree(out, ignore_errors=True)
    quiet = open(os.devnull, "w")  # noqa: SIM115 - the progress lines are not the benchmark's output
    t = time.perf_counter()
    with (
        LocalCluster(
            n_workers=workers, threads_per_worker=1, dashboard_address=None, memory_limit="2GiB"
        ) as c,
        Client(c) as client,
    ):
        client.run(_warm_up)  # imports are start-up, not campaign
        start_s = time.perf_counter() - t
        t = time.perf_counter()
        first = run_campaign(
            root, out=out, client=client, figures=figures, echo=lambda _s: None, progress_stream=quiet
        )
        run_s = time.perf_counter() - t
        t = time.perf_counter()
        again = run_campaign(
            root, out=out, client=client, figures=figures, echo=lambda _s: None, progress_stream=quiet
        )
        noop_s = time.perf_counter() - t
        hwm = max(client.run(_hwm_mb).values())
    assert first.exit_code == 0, [o.message for _, o in first.failed_runs()]
    assert again.counts()[Status.SKIPPED] == len(again.outcomes), "the second call redid something"
    raw_mb = sum(f.stat().st_size for f in root.glob("run*/recording.*")) / 1e6
    out_mb = sum(f.stat().st_size for f in (out / "runs").rglob("*") if f.is_file()) / 1e6
    return {
        "start_s": start_s,
        "run_s": run_s,
        "noop_s": noop_s,
        "worker_hwm_mb": hwm,
        "raw_mb": raw_mb,
        "out_mb": out_mb,
    }


def _burn(n: int) -> int:
    s = 0
    for i in range(n):
        s += i * i
    return s


def machine_headroom(n: int = 4_000_000) -> float:
    """What two processes gain over one on this machine right now (pure Python, no I/O):
    the ceiling of any 2-worker speed-up while other work shares the cores."""
    import multiprocessing as mp

    t = time.perf_counter()
    _burn(n)
    _burn(n)
    serial = time.perf_counter() - t
    with mp.get_context("spawn").Pool(2) as pool:
        pool.map(_burn, [1000, 1000])  # start-up out of the timing
        t = time.perf_counter()
        pool.map(_burn, [n, n])
        parallel = time.perf_counter() - t
    return serial / parallel


def load() -> str:
    return " / ".join(f"{x:.1f}" for x in os.getloadavg())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--runs", type=int, default=8)
    ap.add_argument("--length-km", type=float, default=1.0)
    ap.add_argument("--work", type=Path, default=Path("/tmp/trackforce-bench-campaign"))
    ap.add_argument("--figures", action=argparse.BooleanOptionalAction, default=True)
    ap.add_argument("--scaling", default="", help="comma-separated run counts, e.g. 1,4,16 (2 workers)")
    args = ap.parse_args()
    args.work.mkdir(parents=True, exist_ok=True)
    print(f"# {os.cpu_count()} cores, load average {load()} at start, python {sys.version.split()[0]}")
    if args.scaling:
        print(
            "\n| runs | km | raw MB | output MB | I/O floor | campaign (2 workers) | per run | x floor "
            "| no-op call | cluster start | worker peak RSS |"
        )
        print("|---|---|---|---|---|---|---|---|---|---|---|")
        for n in (int(x) for x in args.scaling.split(",")):
            root = simulated_campaign(args.work, n, args.length_km)
            floor_s = io_floor(root, args.work)
            r = campaign(root, args.work / "out", 2, args.figures)
            print(
                f"| {n} | {n * args.length_km:g} | {r['raw_mb']:.0f} | {r['out_mb']:.0f} | {floor_s:.1f} s "
                f"| {r['run_s']:.1f} s | {r['run_s'] / n:.2f} s "
                f"| {r['run_s'] / floor_s:.2f} | {r['noop_s']:.2f} s | {r['start_s']:.1f} s | {r['worker_hwm_mb']:.0f} MB |",
                flush=True,
            )
        print(f"# load average {load()} at the end")
        return
    root = simulated_campaign(args.work, args.runs, args.length_km)
    floor_s = io_floor(root, args.work)
    head0 = machine_headroom()
    one = campaign(root, args.work / "out1", 1, args.figures)
    two = campaign(root, args.work / "out2", 2, args.figures)
    head1 = machine_headroom()
    floor2_s = io_floor(root, args.work)  # again, after: machine noise hits both sides
    floor_s = min(floor_s, floor2_s)
    speedup = one["run_s"] / two["run_s"]
    print(
        f"\n{args.runs} runs of {args.length_km:g} km, formats {', '.join(FORMATS)} in turn; figures {args.figures}\n"
    )
    print("| measure | time | ratio | target |")
    print("|---|---|---|---|")
    print(f"| I/O floor (read with the format's library + write Parquet, serial) | {floor_s:.1f} s | 1 | |")
    print(f"| campaign, 1 worker | {one['run_s']:.1f} s | {one['run_s'] / floor_s:.2f} x floor | |")
    print(f"| campaign, 2 workers | {two['run_s']:.1f} s | {two['run_s'] / floor_s:.2f} x floor | <= 4 |")
    print(f"| throughput 2 workers / 1 worker | | {speedup:.2f} | >= 1.6 |")
    print(
        f"| the machine's own 2-process / 1-process speed-up, before / after (pure Python) | | {head0:.2f} / {head1:.2f} | |"
    )
    print(f"| second call (all skipped), 2 workers | {two['noop_s']:.2f} s | | |")
    print(
        f"| cluster start-up (1 / 2 workers), not in the times above | {one['start_s']:.1f} / {two['start_s']:.1f} s | | |"
    )
    print(
        f"| worker peak RSS (1 / 2 workers) | {one['worker_hwm_mb']:.0f} / {two['worker_hwm_mb']:.0f} MB | | |"
    )
    print(f"# load average {load()} at the end")


if __name__ == "__main__":
    main()
