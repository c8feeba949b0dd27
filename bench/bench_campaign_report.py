"""The campaign report alone (``CAMPAIGN/report.html``, the serial tail of
``trackforce run`` beside the export): from the summaries the runs' reports
wrote (``RUN_DIR/report_summary.json``) against the baseline of computing
every run's analysis again (profile read, sections, defects, spectra, R by
speed: what the campaign report did before the summaries), in the same
process, on copies of one reported campaign.

    python bench/bench_campaign_report.py OUT            # OUT: a `trackforce run ... --out OUT` folder
    python bench/bench_campaign_report.py OUT --repeat 5

The copies are made in ``--work`` (default /tmp/trackforce-bench-report);
the input folder is not written.  A run whose summary is missing (reported
before summaries existed) gets one from its own report step first, outside
the timing.  Each variant runs ``--repeat`` times, alternating; the minimum
is kept.  The load average is printed beside every figure.
"""

from __future__ import annotations

import argparse
import os
import shutil
import sys
import time
from collections.abc import Callable
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def _timed(fn: Callable[..., object], *args: object) -> tuple[float, float]:
    w0, c0 = time.perf_counter(), time.process_time()
    fn(*args)
    return time.perf_counter() - w0, time.process_time() - c0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("campaign", type=Path, help="a reported campaign output folder (runs/<id>/metrics.json)")
    ap.add_argument("--work", type=Path, default=Path("/tmp/trackforce-bench-report"))
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()

    from schemas.limits import load_limits
    from trackforce.stages.report import campaign_summaries, report_campaign, report_run
    from trackforce.stages.report_summary import SUMMARY_FILE

    limits = load_limits()
    shutil.rmtree(args.work, ignore_errors=True)
    with_s, without = args.work / "with_summaries", args.work / "recomputed"
    # copytree keeps the files' times: a summary still describes its copied run
    shutil.copytree(args.campaign, with_s, ignore=shutil.ignore_patterns("dataset", "*.mcap"))
    summaries, computed = campaign_summaries(with_s, limits)
    if computed:
        print(f"# {computed} run(s) without a summary: their report step again (not timed)", file=sys.stderr)
        for s in summaries:
            if not (s.run_dir / SUMMARY_FILE).exists():
                report_run(s.run_dir, figures=True, limits=limits)
    assert campaign_summaries(with_s, limits)[1] == 0
    shutil.copytree(with_s, without, ignore=shutil.ignore_patterns(SUMMARY_FILE))
    n = len(summaries)
    km = sum(float(s.metrics.get("length_m") or 0.0) for s in summaries) / 1000
    report_campaign(with_s, limits)  # warm: imports, fonts, caches
    best: dict[str, tuple[float, float]] = {}
    for _ in range(args.repeat):
        for name, folder in (("summaries", with_s), ("recomputed", without)):
            w, c = _timed(report_campaign, folder, limits)
            b = best.get(name)
            best[name] = (min(w, b[0]), min(c, b[1])) if b else (w, c)
    load = os.getloadavg()
    print(
        f"campaign report over {n} runs, {km:.1f} km (load average {load[0]:.1f} {load[1]:.1f} {load[2]:.1f})"
    )
    print("| campaign report | wall | CPU | CPU per run |")
    print("|---|---|---|---|")
    for name, (w, c) in best.items():
        print(f"| {name} | {w:.2f} s | {c:.2f} s | {1000 * c / n:.1f} ms |")
    ratio = best["recomputed"][1] / best["summaries"][1]
    print(f"ratio recomputed / summaries (CPU): {ratio:.2f}")


if __name__ == "__main__":
    main()
