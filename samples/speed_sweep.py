"""Accuracy across run speeds and calibration speeds (docs/accuracy.md "Speeds and
calibration speeds").

    .venv/bin/python -m samples.speed_sweep OUT_DIR --worlds a --seeds dev --quick
    .venv/bin/python -m samples.speed_sweep OUT_DIR --tables OUT_A/sweep.json OUT_B/sweep.json

A user brings runs at other speeds than the five of ``samples.accuracy`` and may
calibrate on a run at another speed than 160 km/h.  Per world it simulates and
ingests

- the **sweep**: one constant-speed run at each of ``--speeds`` (60 ... 250 km/h),
  all over the **same track** (``track_seed``; each run its own DAQ errors and speed
  wobble), so that the speed is the only thing that changes along the sweep;
- **calibration runs** at each of ``--cal-speeds``: 160 km/h is ``samples.accuracy``'s
  ``cal160``, the others run over cal160's track (its seed as their track seed), so
  that the calibration's speed is the only thing that changes between them;
- with ``--plan`` (the default) ``samples.accuracy``'s six runs (v200, v100,
  acc160, stop160, dec160 besides cal160), the runs the bars are stated on.

It calibrates the default model on each calibration run alone (``calibrate_run``,
the campaign's own call), writes ``OUT_DIR/VEHICLE-<world>-cal<speed>.toml``,
estimates every run with each calibration and reports R; ``OUT_DIR/sweep.json``
holds every row.  Runs already in ``OUT_DIR/campaign/runs`` are not simulated
again (copy a ``samples.accuracy`` campaign of the same world, seeds and length
into OUT_DIR first to reuse its runs).

Seeds: the sweep runs are ``base + 40 + i`` on track ``base + 40``, the calibration
runs other than cal160 ``base + 50 + i`` on track ``base + 1`` (cal160's seed), with
``base`` samples.accuracy's (``SEED_BASE[seeds] + WORLD_SEED[world]``): apart from
every seed the campaigns use.
"""

from __future__ import annotations

import argparse
import json
import re
import time
from pathlib import Path
from typing import Any

from samples.accuracy import _PLAN, SEED_BASE, WORLD_SEED, RunSpec, _ensure_runs, plan
from schemas import atomic

#: the sweep's run speeds [km/h]: below, inside and above the calibration's fit range
SWEEP_KMH = (60.0, 80.0, 100.0, 120.0, 140.0, 160.0, 180.0, 200.0, 220.0, 250.0)
#: the calibration runs' speeds [km/h] (160: samples.accuracy's cal160)
CAL_KMH = (120.0, 160.0, 200.0)
SWEEP_SEED_OFFSET = 40
CAL_SEED_OFFSET = 50


def sweep_runs(
    world: str, seeds: str, quick: bool, speeds: tuple[float, ...] = SWEEP_KMH
) -> tuple[RunSpec, ...]:
    """The sweep: a run ``<world>-s<speed>`` at each of ``speeds``, one track (as long as v100)."""
    base = SEED_BASE[seeds] + WORLD_SEED[world] + SWEEP_SEED_OFFSET
    length = next(r.length_km for r in plan(world, seeds, quick) if r.run_id.endswith("-v100"))
    return tuple(
        RunSpec(f"{world}-s{v:g}", v, length, base + i, world=world, track_seed=base)
        for i, v in enumerate(speeds)
    )


def calibration_runs(
    world: str, seeds: str, quick: bool, speeds: tuple[float, ...] = CAL_KMH
) -> dict[float, RunSpec]:
    """A calibration run per speed: cal160 is samples.accuracy's; the others run over its track."""
    cal160 = plan(world, seeds, quick)[0]
    base = SEED_BASE[seeds] + WORLD_SEED[world] + CAL_SEED_OFFSET
    out: dict[float, RunSpec] = {}
    for i, v in enumerate(speeds):
        if v == cal160.speed_kmh:
            out[v] = cal160
        else:
            out[v] = RunSpec(
                f"{world}-cal{v:g}", v, cal160.length_km, base + i, world=world, track_seed=cal160.seed
            )
    return out


def run_sweep(
    out: Path,
    world: str,
    seeds: str,
    quick: bool = True,
    speeds: tuple[float, ...] = SWEEP_KMH,
    cal_speeds: tuple[float, ...] = CAL_KMH,
    with_plan: bool = True,
    echo=print,
) -> dict[str, Any]:
    """Simulate what is missing, calibrate the default model on each calibration run,
    estimate every run with each calibration; returns (and writes OUT/sweep.json) the rows."""
    from estimator.models import DEFAULT_MODEL
    from trackforce.stages.calibrate import calibrate_run
    from trackforce.stages.estimate import estimate_run
    from trackforce.stages.report import report_run
    from trackforce.vehicle import write_vehicle

    out.mkdir(parents=True, exist_ok=True)
    cals = calibration_runs(world, seeds, quick, cal_speeds)
    runs: list[RunSpec] = list(sweep_runs(world, seeds, quick, speeds))
    runs += [r for r in cals.values() if r not in runs]
    if with_plan:
        runs += [r for r in plan(world, seeds, quick) if r not in runs]
    camp = _ensure_runs(out, tuple(runs), echo)
    rows: list[dict[str, Any]] = []
    cal_info: dict[str, Any] = {}
    result: dict[str, Any] = {}
    for v_cal, spec in cals.items():
        t = time.perf_counter()
        res = calibrate_run(camp / "runs" / spec.run_id, DEFAULT_MODEL)
        path = write_vehicle(res, camp / "runs" / spec.run_id, out / f"VEHICLE-{world}-cal{v_cal:g}.toml")
        cal_info[f"{v_cal:g}"] = {"file": str(path), "run": spec.run_id} | res.to_dict()
        echo(
            f"{world} {seeds}: calibrated {DEFAULT_MODEL} on {spec.run_id}: R {res.r_start:.4f} -> "
            f"{res.r_fit:.4f} in {time.perf_counter() - t:.0f} s, unidentified: {res.unidentified}"
        )
        for r in runs:
            run_dir = camp / "runs" / r.run_id
            estimate_run(run_dir, path, DEFAULT_MODEL)
            m = report_run(run_dir, figures=False)
            rows.append(
                {
                    "world": world,
                    "seeds": seeds,
                    "cal_kmh": v_cal,
                    "run": r.run_id.split("-", 1)[1],
                    "run_kmh": r.speed_kmh,
                    "in_sample": r == spec,
                    "r": m["r"],
                    "masked_share": m["masked_share"],
                    "speed_kmh_mean": m["speed_kmh_mean"],
                    "notes": m.get("notes", []),
                }
            )
            echo(f"  {r.run_id}: R {m['r']:.4f}, masked {m['masked_share']:.1%}")
        result = {
            "world": world,
            "seeds": seeds,
            "quick": quick,
            "model": DEFAULT_MODEL,
            "runs": [r.__dict__ for r in runs],
            "calibration": cal_info,
            "rows": rows,
        }
        atomic.write_text(out / "sweep.json", json.dumps(result, indent=1, default=str))
    return result


def markdown(results: list[dict[str, Any]]) -> str:
    """One table: a row per run, a column per (world, seeds, calibration speed); the worst
    per column over the out-of-sample runs, and over the five bar runs and the sweep."""
    rows = [x for res in results for x in res["rows"]]
    cols = sorted({(x["world"], x["seeds"], x["cal_kmh"]) for x in rows})
    order: dict[str, float] = {}
    for x in rows:
        order.setdefault(x["run"], x["run_kmh"])

    def kind(n: str) -> int:  # the sweep, the calibration runs, samples.accuracy's
        return 0 if _is_sweep(n) else 1 if n.startswith("cal") and n != "cal160" else 2

    plan_order = [rid for rid, *_ in _PLAN]
    names = sorted(
        order,
        key=lambda n: (
            kind(n),
            order[n] if kind(n) < 2 else plan_order.index(n) if n in plan_order else 99,
            n,
        ),
    )
    cell = {(x["world"], x["seeds"], x["cal_kmh"], x["run"]): x for x in rows}
    head = "| run | km/h | " + " | ".join(f"{w} {s} cal{c:g}" for w, s, c in cols) + " |"
    lines = [head, "|---|---|" + "---|" * len(cols)]
    for n in names:
        vals = []
        for c in cols:
            x = cell.get((*c, n))
            vals.append("-" if x is None else f"{x['r']:.4f}" + (" (in)" if x["in_sample"] else ""))
        lines.append(f"| {n} | {order[n]:g} | " + " | ".join(vals) + " |")
    for label, pick in (
        ("worst, sweep", _is_sweep),
        ("worst, the five bar runs", lambda n: n in ("v200", "v100", "acc160", "stop160", "cal160")),
        ("worst, all out of sample", lambda n: True),
    ):
        vals = []
        for c in cols:
            xs = [
                cell[(*c, n)] for n in names if (*c, n) in cell and pick(n) and not cell[(*c, n)]["in_sample"]
            ]
            w = min(xs, key=lambda x: x["r"]) if xs else None
            vals.append("-" if w is None else f"{w['r']:.4f} ({w['run']})")
        lines.append(f"| {label} | | " + " | ".join(vals) + " |")
    return "\n".join(lines)


def _is_sweep(run: str) -> bool:
    return re.fullmatch(r"s\d+(\.\d+)?", run) is not None


def _floats(text: str) -> tuple[float, ...]:
    return tuple(float(v) for v in text.split(",") if v)


def main() -> None:
    ap = argparse.ArgumentParser(description="accuracy across run speeds and calibration speeds")
    ap.add_argument("out", type=Path)
    ap.add_argument("--worlds", default="a", help="simulator families, comma-separated (a, b)")
    ap.add_argument("--seeds", choices=tuple(SEED_BASE), default="dev")
    ap.add_argument("--quick", action="store_true", help="5 km runs")
    ap.add_argument("--speeds", default=",".join(f"{v:g}" for v in SWEEP_KMH), help="sweep run speeds [km/h]")
    ap.add_argument(
        "--cal-speeds", default=",".join(f"{v:g}" for v in CAL_KMH), help="calibration run speeds [km/h]"
    )
    ap.add_argument("--no-plan", action="store_true", help="leave out samples.accuracy's six runs")
    ap.add_argument(
        "--tables", nargs="+", type=Path, metavar="SWEEP_JSON", help="only print these results' table"
    )
    a = ap.parse_args()
    if a.tables:
        print(markdown([json.loads(p.read_text()) for p in a.tables]))
        return
    t = time.perf_counter()
    results = []
    for w in a.worlds.split(","):
        o = a.out if "," not in a.worlds else a.out / w
        results.append(
            run_sweep(o, w, a.seeds, a.quick, _floats(a.speeds), _floats(a.cal_speeds), not a.no_plan)
        )
    print(markdown(results))
    print(f"\n({time.perf_counter() - t:.0f} s)")


if __name__ == "__main__":
    main()
