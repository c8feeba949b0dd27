"""Peak memory of estimate and calibrate on a long run, as a ratio against
the run's own input arrays loaded in the same kind of process.

    python bench/bench_memory.py --hours 2          # the issue's figure: 2 h x 1 kHz, 160 km/h
    python bench/bench_memory.py --hours 0.25       # quick look

The run is simulated (TDMS, seed 1) and ingested (Parquet only) once into
--work (default /tmp/trackforce-bench-mem).  Each measurement runs in a
fresh child process, so its peak RSS (``VmHWM``) is its own:

- baseline: ``load_inputs`` alone (time, the four forces,
  speed, tacho as arrays: the floor any estimate of this run needs);
- estimate: batch (the default model, zero-phase) and ``--streaming``;
- calibrate: the default model fitted on the run (``--max-nfev`` evaluations
  of the model, 40 by default: the memory of one evaluation is the
  question, not the fit's length).

Prints a Markdown table; docs/estimator.md holds the figures measured with
the first command.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import textwrap
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.bench_ingest import CHILD_EPILOGUE, CHILD_PRELUDE  # noqa: E402

BASELINE = """
from trackforce.stages.common import load_inputs
run, x = load_inputs(Path(sys.argv[1]))
extra = {"samples": int(x.time_ns.size)}
"""

ESTIMATE = """
from trackforce.stages.estimate import estimate_run
estimate_run(Path(sys.argv[1]), streaming=sys.argv[2] == "1")
extra = {}
"""

CALIBRATE = """
from estimator.calibration import calibrate_runs
from trackforce.stages.calibrate import _calibration_run
from trackforce.vehicle import load_vehicle
name, start = load_vehicle(None, None)
res = calibrate_runs([_calibration_run(Path(sys.argv[1]), name, start, "D1")], start=start,
                     max_evaluations=int(sys.argv[2]))
extra = {"r_fit": res.r_fit}
"""


def child(code: str, *args: str) -> dict:
    src = CHILD_PRELUDE + textwrap.dedent(code) + CHILD_EPILOGUE
    proc = subprocess.run(
        [sys.executable, "-c", src, *args], capture_output=True, text=True, cwd=Path(__file__).parents[1]
    )
    if proc.returncode != 0:
        raise RuntimeError(proc.stderr[-3000:])
    line = next(x for x in proc.stdout.splitlines() if x.startswith("RESULT "))
    return json.loads(line[len("RESULT ") :])


def prepared(work: Path, hours: float) -> Path:
    """A simulated, ingested run of ``hours`` at 160 km/h (cached)."""
    from ingest.run_folder import ingest_run
    from samples.simulate import SimConfig, simulate_run

    sim = work / f"sim_{hours:g}h"
    run = work / "camp" / "runs" / f"r{hours:g}h"
    if not (run / "run.json").exists():
        t = time.perf_counter()
        if not (sim / "recording.tdms").exists():
            simulate_run(sim, SimConfig(format="tdms", speed_kmh=160.0, length_km=160.0 * hours, seed=1))
        ingest_run(
            sim / "recording.tdms",
            sim / "channels.toml",
            work / "camp",
            run_id=run.name,
            force=True,
            write_mcap=False,
        )
        print(f"# prepared {run} in {time.perf_counter() - t:.0f} s", file=sys.stderr)
    return run


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--hours", type=float, default=2.0)
    ap.add_argument("--work", type=Path, default=Path("/tmp/trackforce-bench-mem"))
    ap.add_argument("--max-nfev", type=int, default=40)
    args = ap.parse_args()
    run = prepared(args.work, args.hours)
    base = child(BASELINE, str(run))
    rows = [("inputs alone (baseline)", base)]
    rows.append(("estimate (batch)", child(ESTIMATE, str(run), "0")))
    rows.append(("estimate --streaming", child(ESTIMATE, str(run), "1")))
    rows.append((f"calibrate ({args.max_nfev} evaluations)", child(CALIBRATE, str(run), str(args.max_nfev))))
    print(f"run: {args.hours:g} h at 1 kHz, {base['samples']:,} samples\n")
    print("| command | wall | peak RSS | ratio to the baseline's RSS |")
    print("|---|---|---|---|")
    for name, r in rows:
        print(f"| {name} | {r['s']:.1f} s | {r['rss_mb']:.0f} MB | {r['rss_mb'] / base['rss_mb']:.2f} |")


if __name__ == "__main__":
    main()
