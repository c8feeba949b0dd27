"""Peak memory of estimate and calibrate on a long run, as a ratio against
the run's own input arrays loaded in the same kind of process.

    python bench/bench_memory.py --hours 2          # the issue's figure: 2 h x 1 kHz, 160 km/h
    python bench/bench_memory.py --hours 0.25       # quick look

The run is simulated (TDMS, seed 1) and ingested (Parquet only) once into
--work (default /tmp/trackforce-bench-mem).  Each measurement runs in a
fresh child process, so its peak RSS (``VmHWM``) is its own:

- baseline: ``load_inputs`` alone (time, the four forces,
  speed, tacho as arrays: the floor any estimate of this run needs);
- estimate: batch (the default model, zero-phase), ``--streaming`` as the
  command runs it by default (held back 2 s) and causal (``--lookahead 0``);
- calibrate: the default model fitted on the run (``--max-nfev`` evaluations
  of the model, 40 by default: the memory of one evaluation is the
  question, not the fit's length).

Prints a Markdown table; docs/estimator.md holds the figures measured with
the first command.  ``--phases`` also samples each child's RSS (every 5 ms,
in a thread) inside the steps of the chain (the functions in ``PHASES``) and
prints the peak seen in each: where the peak is.  The sampler costs a little
CPU; the wall times of a ``--phases`` run are not the figures.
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

#: argv[2]: batch | streaming (the command's default: held back 2 s) | causal (--lookahead 0)
ESTIMATE = """
from trackforce.stages.estimate import estimate_run, streaming_lookahead
mode = sys.argv[2]
assert mode in ("batch", "streaming", "causal"), mode
estimate_run(Path(sys.argv[1]), streaming=mode != "batch",
             lookahead=streaming_lookahead(0.0 if mode == "causal" else None))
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


#: the steps whose peak RSS ``--phases`` reports (module:attribute, patched where they are called from)
PHASES = (
    "trackforce.stages.estimate:load_inputs",
    "trackforce.stages.calibrate:load_inputs",
    "trackforce.stages.common:read_stacked",
    "trackforce.stages.estimate:batch_inputs",
    "trackforce.stages.calibrate:batch_inputs",
    "estimator.batch:prepare_inputs",
    "estimator.inputs:bridge",
    "estimator.inputs:smooth_distance",
    "estimator.inputs:decimation_factor",
    "estimator.models.coach10:delayed",
    "trackforce.stages.estimate:estimate_prepared",
    "trackforce.stages.calibrate:estimate_prepared",
    "estimator.batch:grid_whole",
    "estimator.models.base:ModalTime.apply",
    "estimator.streaming:StreamingEstimator.push",
    "estimator.streaming:StreamingEstimator.assemble",
    "estimator.lookahead:LookaheadEstimator.push",
    "estimator.lookahead:LookaheadEstimator.assemble",
    "estimator.lookahead:estimate_prepared",
    "estimator.calibration:calibrate_runs",
    "estimator.calibration:_Problem.__init__",
    "estimator.calibration:_Problem.estimate",
    "trackforce.stages.estimate:write_parquet",
)

PHASE_PRELUDE = """
import importlib, threading
_stack, _peak, _done = [], {}, []
def _rss_mb():
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * 4096 / 2**20
def _sample():
    while not _done:
        k = " > ".join(_stack[-2:]) or "(between steps)"
        _peak[k] = max(_peak.get(k, 0.0), _rss_mb())
        time.sleep(0.005)
def _wrap(target):
    mod, attr = target.split(":")
    owner = importlib.import_module(mod)
    *path, name = attr.split(".")
    for p in path:
        owner = getattr(owner, p)
    f = getattr(owner, name)
    label = attr.replace(".__init__", "")
    def g(*a, **k):
        _stack.append(label)
        try:
            return f(*a, **k)
        finally:
            _stack.pop()
    setattr(owner, name, g)
for _t in sys.argv[-1].split(","):
    _wrap(_t)
threading.Thread(target=_sample, daemon=True).start()
"""
PHASE_EPILOGUE = """
_done.append(1)
extra["phases"] = _peak
"""


def child(code: str, *args: str, phases: bool = False) -> dict:
    body = textwrap.dedent(code)
    if phases:
        body = PHASE_PRELUDE + body + PHASE_EPILOGUE
        args = (*args, ",".join(PHASES))
    src = CHILD_PRELUDE + body + CHILD_EPILOGUE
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
    ap.add_argument("--phases", action="store_true", help="also the peak RSS inside each step of the chain")
    args = ap.parse_args()
    run = prepared(args.work, args.hours)
    ph = args.phases
    base = child(BASELINE, str(run), phases=ph)
    rows = [("inputs alone (baseline)", base)]
    rows.append(("estimate (batch)", child(ESTIMATE, str(run), "batch", phases=ph)))
    rows.append(
        ("estimate --streaming (held back, the default)", child(ESTIMATE, str(run), "streaming", phases=ph))
    )
    rows.append(
        ("estimate --streaming --lookahead 0 (causal)", child(ESTIMATE, str(run), "causal", phases=ph))
    )
    rows.append(
        (
            f"calibrate ({args.max_nfev} evaluations)",
            child(CALIBRATE, str(run), str(args.max_nfev), phases=ph),
        )
    )
    print(f"run: {args.hours:g} h at 1 kHz, {base['samples']:,} samples; load average {load_average()}\n")
    print("| command | wall | peak RSS | ratio to the baseline's RSS |")
    print("|---|---|---|---|")
    for name, r in rows:
        print(f"| {name} | {r['s']:.1f} s | {r['rss_mb']:.0f} MB | {r['rss_mb'] / base['rss_mb']:.2f} |")
    for name, r in rows if ph else []:
        print(f"\n{name}: peak RSS sampled inside each step [MB]")
        for step, mb in sorted(r["phases"].items(), key=lambda kv: -kv[1])[:8]:
            print(f"  {mb:6.0f}  {step}")


def load_average() -> str:
    """The 1, 5 and 15 min load averages (the machine is shared: timings are upper bounds)."""
    return " ".join(Path("/proc/loadavg").read_text().split()[:3])


if __name__ == "__main__":
    main()
