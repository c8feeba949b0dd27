"""Ingest benchmarks: throughput as ratios against the format libraries run
on the same file in the same session, peak memory, MCAP write cost.

    python bench/bench_ingest.py --hours 2            # the issue's figure (10 channels, 1 kHz)
    python bench/bench_ingest.py --hours 0.1 --formats csv,tdms   # quick look

Simulated files are cached in --work (default /tmp/trackforce-bench).  Each
measurement runs in a fresh child process so that its peak RSS
(``VmHWM``) is its own.  Prints a Markdown table; docs/ingest.md holds
the figures measured with the command above.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import textwrap
import time
from pathlib import Path
from typing import TYPE_CHECKING, cast

if TYPE_CHECKING:
    from samples.simulate import Format

RAW = {
    "csv": "recording.csv",
    "tdms": "recording.tdms",
    "mdf4": "recording.mf4",
    "mcap": "recording.mcap",
}

CHILD_PRELUDE = """
import json, resource, sys, time
from pathlib import Path
t0 = time.perf_counter()
"""
# VmHWM, not ru_maxrss: Linux carries ru_maxrss across execve, so a child of
# a big parent (the simulator ran in it) would report the parent's peak
CHILD_EPILOGUE = """
hwm = next(int(l.split()[1]) for l in open("/proc/self/status") if l.startswith("VmHWM:"))
out = {"s": time.perf_counter() - t0, "rss_mb": hwm / 1024}
print("RESULT " + json.dumps(out | extra))
"""

INGEST = """
from ingest.run_folder import ingest_run
d = Path(sys.argv[1]); camp = Path(sys.argv[2]); raw = d / sys.argv[3]
res = ingest_run(raw, d / "channels.toml", camp, run_id="bench", force=True, write_mcap=sys.argv[4] == "1")
meta = json.loads((res.run_dir / "run.json").read_text())
extra = {"rows": meta["tables"]["recording"]["rows"], "channels": sum(len(t["channels"]) + 1 for t in meta["tables"].values())}
"""

# trackforce's reader + assemble alone, chunk by chunk, nothing written: the
# like-for-like comparison with the format libraries reading alone
READ_ONLY = """
from ingest.assemble import assemble
from ingest.channel_map import load_channel_map
from ingest.readers import reader_for
d = Path(sys.argv[1]); raw = d / sys.argv[3]
cmap = load_channel_map(d / "channels.toml")
rows = 0
for chunk, _f in reader_for(raw, cmap.format).iter_read(raw, cmap, 1 << 19):
    rec = assemble(chunk, cmap, chunked=True)
    rows += sum(len(t) for t in rec.tables.values())
extra = {"rows": rows}
"""

BASELINE = {
    # pyarrow's own CSV read + Parquet write of the same file (what a hand-rolled converter does)
    "csv": """
import pyarrow.csv as pacsv, pyarrow.parquet as pq
t = pacsv.read_csv(Path(sys.argv[1]) / sys.argv[3])
pq.write_table(t, Path(sys.argv[2]) / "baseline.parquet", compression="zstd")
extra = {"rows": t.num_rows}
""",
    # npTDMS reading the file alone, every channel's data into memory
    "tdms": """
from nptdms import TdmsFile
f = TdmsFile.read(Path(sys.argv[1]) / sys.argv[3])
n = sum(len(c[:]) for g in f.groups() for c in g.channels())
extra = {"values": n}
""",
    # asammdf reading the file alone, every channel of every group (physical values)
    "mdf4": """
from asammdf import MDF
m = MDF(Path(sys.argv[1]) / sys.argv[3])
n = 0
for gi, g in enumerate(m.groups):
    picks = [(c.name, gi, ci) for ci, c in enumerate(g.channels)]
    n += sum(len(s.samples) for s in m.select(picks))
m.close()
extra = {"values": n}
""",
    # the mcap library iterating every message and json-decoding it
    "mcap": """
from mcap.reader import make_reader
n = 0
with open(Path(sys.argv[1]) / sys.argv[3], "rb") as f:
    for _s, _c, msg in make_reader(f).iter_messages():
        json.loads(msg.data)
        n += 1
extra = {"messages": n}
""",
}


def child(code: str, *args: str) -> dict:
    src = CHILD_PRELUDE + textwrap.dedent(code) + CHILD_EPILOGUE
    proc = subprocess.run([sys.executable, "-c", src, *args], capture_output=True, text=True)
    if proc.returncode != 0:
        raise RuntimeError(proc.stderr[-3000:])
    line = next(x for x in proc.stdout.splitlines() if x.startswith("RESULT "))
    return json.loads(line[len("RESULT ") :])


def simulated(work: Path, fmt: Format, hours: float) -> Path:
    from samples.simulate import SimConfig, simulate_run

    speed_kmh = 160.0
    d = work / f"{fmt}_{hours:g}h"
    if not (d / RAW[fmt]).exists():
        t = time.perf_counter()
        simulate_run(d, SimConfig(format=fmt, speed_kmh=speed_kmh, length_km=speed_kmh * hours, seed=1))
        print(f"# simulated {d / RAW[fmt]} in {time.perf_counter() - t:.0f} s", file=sys.stderr)
    return d


def mcap_write_cost(run_dir: Path, minutes: float) -> list[dict]:
    """Write time of the MCAP layouts on the first ``minutes`` of an ingested run."""
    import io

    import numpy as np

    from ingest.mcap_writer import McapRunWriter
    from ingest.recording import Recording, Table
    from ingest.run_reader import load_run

    run = load_run(run_dir)
    main = run.main
    n = min(len(main), int(minutes * 60 * 1000))
    sliced = Table(
        main.name,
        main.time_ns[:n].copy(),
        {
            k: type(s)(s.name, s.values[:n].copy(), s.unit, s.source_column, s.source_unit, s.canonical)
            for k, s in main.channels.items()
        },
    )
    rec = Recording({"recording": sliced}, run.channel_map.run, [], "")
    samples = n * len(sliced.channels)
    out = []
    for label, block_s in (
        ("block 0.1 s (chosen)", 0.1),
        ("block 1 s", 1.0),
        ("one message per sample", 0.0),
    ):
        buf = io.BytesIO()
        t = time.perf_counter()
        w = McapRunWriter(buf, block_s=block_s)
        w.add(rec)
        counts = w.finish({}, [], "")
        dt = time.perf_counter() - t
        msgs = sum(counts.values())
        out.append(
            {
                "layout": label,
                "rows": n,
                "messages": msgs,
                "s": dt,
                "s_per_million_samples": dt / samples * 1e6,
                "us_per_message": dt / msgs * 1e6,
                "bytes_per_sample": buf.tell() / samples,
            }
        )
        del buf
        _ = np
    return out


def _row(r: tuple) -> str:
    fmt, size_mb, full, pq_only, read_only, base = r
    return (
        f"| {fmt} | {size_mb:.0f} MB | {full['rows']:,} x {full['channels']} | {full['s']:.1f} s | {full['rss_mb']:.0f} MB "
        f"| {pq_only['s']:.1f} s | {pq_only['rss_mb']:.0f} MB | {read_only['s']:.1f} s | {base['s']:.1f} s | {base['rss_mb']:.0f} MB "
        f"| {full['s'] / base['s']:.2f} | {pq_only['s'] / base['s']:.2f} | {read_only['s'] / base['s']:.2f} |"
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--hours", type=float, default=2.0, help="recording length [h] at 1 kHz")
    ap.add_argument("--work", type=Path, default=Path("/tmp/trackforce-bench"))
    ap.add_argument("--formats", default="csv,tdms,mdf4,mcap")
    ap.add_argument(
        "--repeat-read",
        type=int,
        default=7,
        help="alternating read-only pairs for the TDMS/MDF4 median ratio",
    )
    ap.add_argument(
        "--mcap-minutes", type=float, default=10.0, help="span used for the MCAP layout comparison"
    )
    args = ap.parse_args()
    unknown = [f for f in args.formats.split(",") if f not in RAW]
    if unknown:
        ap.error(f"--formats: {', '.join(unknown)} not among {', '.join(RAW)}")
    formats = [cast("Format", f) for f in args.formats.split(",")]  # checked just above
    args.work.mkdir(parents=True, exist_ok=True)
    rows = []
    for fmt in formats:
        d = simulated(args.work, fmt, args.hours)
        camp = args.work / f"camp_{fmt}"
        size_mb = (d / RAW[fmt]).stat().st_size / 1e6
        base = child(BASELINE[fmt], str(d), str(args.work), RAW[fmt])
        full = child(INGEST, str(d), str(camp), RAW[fmt], "1")
        pq_only = child(INGEST, str(d), str(camp), RAW[fmt], "0")
        read_only = child(READ_ONLY, str(d), str(camp), RAW[fmt])
        rows.append((fmt, size_mb, full, pq_only, read_only, base))
        print(_row(rows[-1]), flush=True)
    print()
    print(
        "| format | file | rows x channels | ingest: Parquet+MCAP | peak RSS | Parquet only | peak RSS "
        "| read+assemble only | baseline | baseline RSS | ratio full | ratio Parquet only | ratio read only |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(_row(r))
    if args.repeat_read > 0:
        import statistics

        print()
        print(
            f"| format | read+assemble (median of {args.repeat_read}) | library alone (median) | ratio: median | min | max |"
        )
        print("|---|---|---|---|---|---|")
        for fmt in formats:
            if fmt not in ("tdms", "mdf4"):
                continue
            d = simulated(args.work, fmt, args.hours)
            ours, libs, ratios = [], [], []
            for _ in range(args.repeat_read):  # alternating, so that machine noise hits both
                r = child(READ_ONLY, str(d), str(args.work), RAW[fmt])["s"]
                lib = child(BASELINE[fmt], str(d), str(args.work), RAW[fmt])["s"]
                ours.append(r)
                libs.append(lib)
                ratios.append(r / lib)
            print(
                f"| {fmt} | {statistics.median(ours):.2f} s | {statistics.median(libs):.2f} s "
                f"| {statistics.median(ratios):.2f} | {min(ratios):.2f} | {max(ratios):.2f} |"
            )
    fmt0 = formats[0]
    cost = mcap_write_cost(args.work / f"camp_{fmt0}" / "runs" / "bench", args.mcap_minutes)
    print()
    print(
        "| MCAP layout | rows | messages | write | s per 10^6 samples | us per message | bytes per sample |"
    )
    print("|---|---|---|---|---|---|---|")
    for c in cost:
        print(
            f"| {c['layout']} | {c['rows']:,} | {c['messages']:,} | {c['s']:.2f} s | {c['s_per_million_samples']:.3f} | {c['us_per_message']:.1f} | {c['bytes_per_sample']:.2f} |"
        )


if __name__ == "__main__":
    main()
