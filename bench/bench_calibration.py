"""Calibration benchmark: the multi-start fit against the single fit from the defaults
(``calibrate_runs(..., multi_start=False)``, the fit before the multi-start), on the same
prepared run(s), in this process, one after the other.

    python bench/bench_calibration.py RUN_DIR [RUN_DIR ...] [--model coach10] [--repeat 1]

Prints, per variant, the wall and CPU time of the parametric fit (the run's preparation is
done once, before both, and not timed: ``trackforce calibrate`` spends it either way), the
evaluations, the posterior cost of the result, each start's end and the competing modes, then
the ratio multi / single.  Wall times on a shared machine are noise-bound: the CPU time and
the load average are printed beside them.
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

from estimator.calibration import calibrate_runs
from trackforce.stages.calibrate import calibration_runs


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("runs", nargs="+", type=Path)
    ap.add_argument("--model", default=None)
    ap.add_argument("--repeat", type=int, default=1)
    a = ap.parse_args(argv)
    start, runs = calibration_runs(list(a.runs), a.model)
    times: dict[bool, list[tuple[float, float]]] = {False: [], True: []}
    for _ in range(a.repeat):
        for multi in (False, True):
            w0, c0 = time.perf_counter(), time.process_time()
            res = calibrate_runs(runs, start=start, multi_start=multi)
            wall, cpu = time.perf_counter() - w0, time.process_time() - c0
            times[multi].append((wall, cpu))
            name = "multi-start" if multi else "single fit"
            print(
                f"{name}: {wall:.1f} s wall, {cpu:.1f} s CPU, {res.evaluations} evaluations, "
                f"R {res.r_fit:.4f}, load {os.getloadavg()[0]:.1f}"
            )
            for s in res.starts:
                why = f", stopped: {s.stopped}" if s.stopped else ""
                print(f"  start {s.name}: cost {s.cost:.2f} ({s.evaluations} evaluations{why})")
            for m in res.modes:
                print(f"  {m.describe()}")
            if multi:  # what calibrate warns about with these parameters
                for t in res.transfer:
                    top = sorted(t.by_parameter.items(), key=lambda kv: -kv[1])[:3]
                    print(f"  at {t.speed_kmh:.0f} km/h: {t.relative_sd:.1%} (alone: {top})")
                for w in res.warnings():
                    print(f"  warning: {w}")
    (w1, c1), (wm, cm) = (tuple(map(sum, zip(*times[v], strict=True))) for v in (False, True))
    print(f"multi / single: {wm / w1:.2f} x wall, {cm / c1:.2f} x CPU")


if __name__ == "__main__":
    main()
