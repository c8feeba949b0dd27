"""Calibration benchmark: the multi-start fit against the single fit from the defaults
(``calibrate_runs(..., multi_start=False)``, the fit before the multi-start), on the same
prepared run(s), in this process, one after the other.

    python bench/bench_calibration.py RUN_DIR [RUN_DIR ...] [--model coach10] [--repeat 1] [--profile]

Prints, per variant, the wall and CPU time of the parametric fit (the run's preparation is
done once, before both, and not timed: ``trackforce calibrate`` spends it either way), the
evaluations, the posterior cost of the result, each start's end and the competing modes, then
the ratio multi / single.  ``--profile`` adds a third variant, the multi-start with the
profile-likelihood intervals (``calibrate --intervals profile``), and its ratio to the
multi-start alone (the same fit: its parameters are checked equal).  Wall times on a shared
machine are noise-bound: the CPU time and the load average are printed beside them.
"""

from __future__ import annotations

# ruff: noqa: E402
if __name__ == "__main__":  # one BLAS thread, set before numpy loads, as `trackforce` runs
    from trackforce.threads import set_one_thread

    set_one_thread()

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
    ap.add_argument("--profile", action="store_true", help="also the profile-likelihood intervals")
    a = ap.parse_args(argv)
    start, runs = calibration_runs(list(a.runs), a.model)
    variants = ["single fit", "multi-start"] + (["multi-start, profile intervals"] if a.profile else [])
    times: dict[str, list[tuple[float, float]]] = {v: [] for v in variants}
    for _ in range(a.repeat):
        fits = {}
        for name in variants:
            w0, c0 = time.perf_counter(), time.process_time()
            res = calibrate_runs(
                runs,
                start=start,
                multi_start=name != "single fit",
                intervals="profile" if "profile" in name else "factors",
            )
            wall, cpu = time.perf_counter() - w0, time.process_time() - c0
            times[name].append((wall, cpu))
            fits[name] = res
            multi = name != "single fit"
            print(
                f"{name}: {wall:.1f} s wall, {cpu:.1f} s CPU, {res.evaluations} evaluations"
                + (f" + {res.profile_evaluations} for the profile" if res.profile_evaluations else "")
                + f", R {res.r_fit:.4f}, load {os.getloadavg()[0]:.1f}"
            )
            if res.intervals == "profile":
                same = res.params == fits["multi-start"].params and res.r_fit == fits["multi-start"].r_fit
                print(f"  the same fit as the multi-start's: {same}")
                for f, g in zip(res.fitted, fits["multi-start"].fitted, strict=True):
                    print(
                        f"  {f.name}: 68 % {f.interval(68)[0]:.4g}-{f.interval(68)[1]:.4g} (factors "
                        f"{g.interval(68)[0]:.4g}-{g.interval(68)[1]:.4g}), 95 % {f.interval(95)[0]:.4g}-"
                        f"{f.interval(95)[1]:.4g} (factors {g.interval(95)[0]:.4g}-{g.interval(95)[1]:.4g})"
                    )
                continue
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
    total = {v: tuple(map(sum, zip(*times[v], strict=True))) for v in variants}
    (w1, c1), (wm, cm) = total["single fit"], total["multi-start"]
    print(f"multi / single: {wm / w1:.2f} x wall, {cm / c1:.2f} x CPU")
    if a.profile:
        wp, cp = total["multi-start, profile intervals"]
        print(f"multi-start with the profile / multi-start: {wp / wm:.2f} x wall, {cp / cm:.2f} x CPU")


if __name__ == "__main__":
    main()
