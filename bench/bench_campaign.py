"""Campaign benchmark: `trackforce run` throughput with 2 workers against 1, the
whole campaign against the I/O floor, the cost of a call that has nothing to
do, and the peak memory of a worker.

    python bench/bench_campaign.py                    # 8 runs of 1 km, then 8 of 15 km, formats mixed
    python bench/bench_campaign.py --length-km 1      # the issue's 8 runs of 1 km only
    python bench/bench_campaign.py --scaling 1,4,16 --length-km 1   # how the cost grows with the number of runs

The I/O floor is measured in the same session on the same files: every raw
file read with its format's own library (pyarrow.csv, npTDMS, asammdf, mcap
+ json) and written as Parquet (zstd), one file after the other in this
process.  The campaign is run on a LocalCluster started here (its start-up
time is reported apart); simulated files are cached in --work.  Prints
Markdown tables; docs/scaling.md holds the figures measured with the
commands above.

Wall times on a shared machine are noise-bound, so beside them the bench
prints the load average, what two processes gain over one on the machine at
that moment, every task's CPU time (``Outcome.cpu_s``) summed by step, and
the wall time those CPU times would give on 1 and 2 idle cores (list
scheduling of the campaign's graph): a 2-worker speed-up that the graph
itself allows, apart from the machine's noise.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from samples.simulate import Format

FORMATS: tuple[Format, ...] = ("csv", "tdms", "mdf4", "mcap")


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
        # indexed, not iterated: asammdf types groups and channels as list[v3] | list[v4],
        # whose items mypy joins to object when iterated
        for gi in range(len(m.groups)):
            channels = m.groups[gi].channels
            for sig in m.select([(channels[ci].name, gi, ci) for ci in range(len(channels))]):
                cols[f"{gi}/{sig.name}"] = sig.samples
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


def io_floor(root: Path, work: Path) -> tuple[float, float]:
    """(wall s, CPU s) of reading every raw file with its format's library and writing Parquet."""
    out = work / "floor"
    out.mkdir(exist_ok=True)
    t, c = time.perf_counter(), time.process_time()
    for d in sorted(p for p in root.iterdir() if p.is_dir() and p.name.startswith("run")):
        raw = next(d.glob("recording.*"))
        _floor_one(raw, out / f"{d.name}.parquet")
    return time.perf_counter() - t, time.process_time() - c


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

    from trackforce.campaign.outcome import Status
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
        cpu0 = sum(client.run(time.process_time).values())
        t = time.perf_counter()
        first = run_campaign(
            root, out=out, client=client, figures=figures, echo=lambda _s: None, progress_stream=quiet
        )
        run_s = time.perf_counter() - t
        cpu_s = sum(client.run(time.process_time).values()) - cpu0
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
    tasks = list(first.outcomes.items())  # in the order of their completion
    return {
        "start_s": start_s,
        "run_s": run_s,
        "noop_s": noop_s,
        "worker_hwm_mb": hwm,
        "raw_mb": raw_mb,
        "out_mb": out_mb,
        "workers_cpu_s": cpu_s,  # every worker process's CPU time during the campaign
        "tasks": tasks,
        "task_wall_s": sum(o.seconds for _, o in tasks),
        "task_cpu_s": sum(o.cpu_s for _, o in tasks),
    }


def per_step(tasks: list) -> dict[str, tuple[int, float, float]]:
    """(tasks, wall s, CPU s) summed by step."""
    out: dict[str, tuple[int, float, float]] = {}
    for (_rid, step), o in tasks:
        n, w, c = out.get(step.value, (0, 0.0, 0.0))
        out[step.value] = (n + 1, w + o.seconds, c + o.cpu_s)
    return out


def modelled_makespan(tasks: list, workers: int) -> float:
    """The campaign's wall time on ``workers`` free cores, from each task's measured CPU
    time: list scheduling of the graph (a run's ingest -> estimate -> report; the export
    and the campaign report, side by side, after every report), ready tasks taken in
    run order, no scheduler overhead and no contention (what an idle machine bounds)."""
    from trackforce.campaign.outcome import Step

    cost = {k: o.cpu_s for k, o in tasks}
    runs = sorted({rid for rid, _ in cost if rid is not None})
    chain = [Step.INGEST, Step.ESTIMATE, Step.REPORT]
    order = [(r, s) for r in runs for s in chain] + [
        (None, s) for s in (Step.EXPORT, Step.CAMPAIGN_REPORT) if (None, s) in cost
    ]

    def deps(k: tuple) -> list:
        rid, s = k
        if rid is not None:
            i = chain.index(s)
            return [(rid, chain[i - 1])] if i else []
        if s == Step.EXPORT:
            return [(r, Step.REPORT) for r in runs]
        return [(r, Step.REPORT) for r in runs]  # the campaign report, beside the export

    done: dict[tuple, float] = {}
    free = [0.0] * workers
    pending = list(order)
    while pending:
        w = min(range(workers), key=free.__getitem__)
        ready = [k for k in pending if all(d in done for d in deps(k))]
        # the earliest a ready task can start on this worker
        k = min(ready, key=lambda k: (max([free[w], *[done[d] for d in deps(k)]]), order.index(k)))
        begin = max([free[w], *[done[d] for d in deps(k)]])
        done[k] = free[w] = begin + cost.get(k, 0.0)
        pending.remove(k)
    return max(done.values())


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


def throughput(args: argparse.Namespace, length_km: float) -> None:
    """2 workers against 1 and the campaign against the I/O floor, ``args.runs`` runs of ``length_km``."""
    root = simulated_campaign(args.work, args.runs, length_km)
    floor_s, floor_cpu = io_floor(root, args.work)
    head0 = machine_headroom()
    l0 = load()
    one = campaign(root, args.work / "out1", 1, args.figures)
    l1 = load()
    two = campaign(root, args.work / "out2", 2, args.figures)
    l2 = load()
    head1 = machine_headroom()
    floor2_s, floor2_cpu = io_floor(root, args.work)  # again, after: machine noise hits both sides
    floor_s, floor_cpu = min(floor_s, floor2_s), min(floor_cpu, floor2_cpu)
    speedup = one["run_s"] / two["run_s"]
    ideal1 = modelled_makespan(one["tasks"], 1)
    ideal2 = modelled_makespan(one["tasks"], 2)
    n_tasks = len(one["tasks"])
    print(
        f"\n## {args.runs} runs of {length_km:g} km, formats {', '.join(FORMATS)} in turn, "
        f"speeds 100-200 km/h; figures {args.figures}\n"
    )
    print(
        f"load average (1/5/15 min): {l0} before the 1-worker campaign, {l1} before the 2-worker one, {l2} after\n"
    )
    print("| measure | time | ratio | target |")
    print("|---|---|---|---|")
    print(
        f"| I/O floor (read with the format's library + write Parquet, serial), wall / CPU "
        f"| {floor_s:.1f} / {floor_cpu:.1f} s | 1 | |"
    )
    print(f"| campaign, 1 worker | {one['run_s']:.1f} s | {one['run_s'] / floor_s:.2f} x floor | |")
    print(f"| campaign, 2 workers | {two['run_s']:.1f} s | {two['run_s'] / floor_s:.2f} x floor | <= 4 |")
    print(f"| throughput 2 workers / 1 worker | | {speedup:.2f} | >= 1.6 |")
    print(
        f"| the machine's own 2-process / 1-process speed-up, before / after (pure Python) | | {head0:.2f} / {head1:.2f} | |"
    )
    print(
        f"| CPU of the campaign's tasks, 1 worker (sum over tasks) | {one['task_cpu_s']:.1f} s "
        f"| {one['task_cpu_s'] / floor_cpu:.2f} x floor CPU | |"
    )
    print(
        f"| modelled from those task CPU times on 1 / 2 idle cores (list scheduling of the graph) "
        f"| {ideal1:.1f} / {ideal2:.1f} s | 2/1 = {ideal1 / ideal2:.2f}; 2 workers = {ideal2 / floor_cpu:.2f} x floor CPU | |"
    )
    print(
        f"| scheduler and client overhead per task, 1 worker ((wall - task wall) / {n_tasks} tasks) "
        f"| {(one['run_s'] - one['task_wall_s']) / n_tasks * 1000:.0f} ms | | |"
    )
    print(f"| second call (all skipped), 2 workers | {two['noop_s']:.2f} s | | |")
    print(
        f"| cluster start-up incl. imports (1 / 2 workers), not in the times above | {one['start_s']:.1f} / {two['start_s']:.1f} s | | |"
    )
    print(
        f"| worker peak RSS (1 / 2 workers) | {one['worker_hwm_mb']:.0f} / {two['worker_hwm_mb']:.0f} MB | | |"
    )
    print("\nper step, 1 worker (tasks, wall, CPU):\n")
    print("| step | tasks | wall s | CPU s | CPU s per task |")
    print("|---|---|---|---|---|")
    for step, (n, w, c) in per_step(one["tasks"]).items():
        print(f"| {step} | {n} | {w:.2f} | {c:.2f} | {c / n:.3f} |")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--runs", type=int, default=8)
    ap.add_argument(
        "--length-km",
        default="1,15",
        help="comma-separated run lengths, one table each (default 1,15: the issue's 1 km runs, "
        "where fixed per-run costs dominate, and runs of the paper's length, 13-33 km)",
    )
    ap.add_argument("--work", type=Path, default=Path("/tmp/trackforce-bench-campaign"))
    ap.add_argument("--figures", action=argparse.BooleanOptionalAction, default=True)
    ap.add_argument("--scaling", default="", help="comma-separated run counts, e.g. 1,4,16 (2 workers)")
    args = ap.parse_args()
    args.work.mkdir(parents=True, exist_ok=True)
    lengths = [float(x) for x in args.length_km.split(",")]
    print(f"# {os.cpu_count()} cores, load average {load()} at start, python {sys.version.split()[0]}")
    if args.scaling:
        print(
            "\n| runs | km | raw MB | output MB | I/O floor | campaign (2 workers) | per run | x floor "
            "| task CPU | per run | no-op call | cluster start | worker peak RSS | load average |"
        )
        print("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|")
        for length_km in lengths:
            for n in (int(x) for x in args.scaling.split(",")):
                root = simulated_campaign(args.work, n, length_km)
                floor_s, _ = io_floor(root, args.work)
                r = campaign(root, args.work / "out", 2, args.figures)
                print(
                    f"| {n} | {n * length_km:g} | {r['raw_mb']:.0f} | {r['out_mb']:.0f} | {floor_s:.1f} s "
                    f"| {r['run_s']:.1f} s | {r['run_s'] / n:.2f} s | {r['run_s'] / floor_s:.2f} "
                    f"| {r['task_cpu_s']:.1f} s | {r['task_cpu_s'] / n:.2f} s "
                    f"| {r['noop_s']:.2f} s | {r['start_s']:.1f} s | {r['worker_hwm_mb']:.0f} MB | {load()} |",
                    flush=True,
                )
        print(f"# load average {load()} at the end")
        return
    for length_km in lengths:
        throughput(args, length_km)
    print(f"\n# load average {load()} at the end")


if __name__ == "__main__":
    main()
