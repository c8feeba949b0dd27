"""The accuracy campaign of docs/accuracy.md, regenerated from scratch.

    .venv/bin/python -m samples.accuracy OUT_DIR [--quick] [--worlds a,b] [--seeds report|dev]

For each simulator family (world A: samples/vehicle.py, world B:
samples/world_b.py) it simulates and ingests six runs: the calibration run
at 160 km/h, 200 and 100 km/h, 160 km/h with braking/traction phases at
+/-0.4 m/s^2, 160 km/h with a stop at a signal mid-run, and 160 km/h on
decreasing chainage.  It estimates every run in seed mode (each model's
defaults: Table 2 for the paper's model), calibrates every model on that
world's 160 km/h run only, estimates every run again with those
parameters, and prints the tables (markdown) that docs/accuracy.md quotes.

Seeds: ``report`` (the default) are the seeds the docs quote; ``dev`` are
other seeds, for choosing defaults and constants (never tune on the
reported ones).  ``--quick`` uses 5 km runs.
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from estimator.models import MODELS
from schemas import atomic


@dataclass(frozen=True)
class RunSpec:
    run_id: str
    speed_kmh: float
    length_km: float
    seed: int
    accel_mps2: float = 0.0
    stop: bool = False
    direction: str = "increasing"
    world: str = "a"
    #: the track's seed (profile, defects, curves); None: ``seed`` (runs with the same
    #: track seed and length run over the same track: samples/speed_sweep.py)
    track_seed: int | None = None
    #: world B's features switched off (samples.world_b.ABLATIONS; samples/ablation.py)
    ablate: tuple[str, ...] = ()

    def simulate_args(self) -> list[str]:
        a = [
            "--world",
            self.world,
            "--speed-kmh",
            f"{self.speed_kmh:g}",
            "--length-km",
            f"{self.length_km:g}",
        ]
        a += ["--seed", str(self.seed)]
        a += ["--accel-mps2", f"{self.accel_mps2:g}"] if self.accel_mps2 else []
        a += ["--stop"] if self.stop else []
        a += ["--track-seed", str(self.track_seed)] if self.track_seed is not None else []
        return a + (["--direction", self.direction] if self.direction != "increasing" else [])


#: (run, speed, length, seed offset, accel, stop, direction); the calibration run first.
#: Shorter than the paper's Table 4 runs (29-33 km) so that both worlds regenerate in
#: ~15 min on 2 cores (world B's non-linear simulation costs ~0.1 s per simulated second)
_PLAN = (
    ("cal160", 160.0, 12.0, 1, 0.0, False, "increasing"),
    ("v200", 200.0, 15.0, 2, 0.0, False, "increasing"),
    ("v100", 100.0, 10.0, 3, 0.0, False, "increasing"),
    ("acc160", 160.0, 15.0, 4, 0.4, False, "increasing"),
    ("stop160", 160.0, 15.0, 5, 0.0, True, "increasing"),
    ("dec160", 160.0, 10.0, 6, 0.0, False, "decreasing"),
)
#: seeds: report (quoted in the docs) and dev (for choosing defaults); world B adds 10,
#: world C (samples/world_c.py, the held-out check: measured, never tuned on) 20
SEED_BASE = {"report": 0, "dev": 100, "dev2": 200}
WORLD_SEED = {"a": 0, "b": 10, "c": 20}
#: issue #11's figures for the default model calibrated on cal160 (None: no bar)
BAR = {"cal160": 0.975, "v200": 0.975, "v100": 0.95, "acc160": 0.975, "stop160": 0.94, "dec160": None}
PAPER_R = {"cal160": 0.827, "v200": 0.798, "v100": 0.579, "acc160": 0.843}  # Table 4: runs 1, 3, 4, 2


#: the seed offset of the first extra run speed (``--add-speed``), after _PLAN's
EXTRA_SEED_OFFSET = 7


def plan(
    world: str, seeds: str = "report", quick: bool = False, extra_kmh: tuple[float, ...] = ()
) -> tuple[RunSpec, ...]:
    """The runs of one world: _PLAN, then a run at each of ``extra_kmh`` (``v<speed>``, as
    long as v100, constant speed, seeds after _PLAN's)."""
    base = SEED_BASE[seeds] + WORLD_SEED[world]
    v100 = next(length for rid, _, length, *_ in _PLAN if rid == "v100")
    extra = tuple(
        RunSpec(
            f"{world}-v{v:g}",
            v,
            min(v100, 5.0) if quick else v100,
            base + EXTRA_SEED_OFFSET + i,
            world=world,
        )
        for i, v in enumerate(extra_kmh)
    )
    return (
        tuple(
            RunSpec(
                f"{world}-{rid}",
                v,
                min(length, 5.0) if quick else length,
                base + k,
                acc,
                stop,
                direction,
                world,
            )
            for rid, v, length, k, acc, stop, direction in _PLAN
        )
        + extra
    )


def _ensure_runs(out: Path, runs: tuple[RunSpec, ...], echo) -> Path:
    from ingest.run_folder import ingest_run
    from samples.simulate import SimConfig, simulate_run

    camp = out / "campaign"
    for r in runs:
        if (camp / "runs" / r.run_id / "recording.parquet").exists():
            continue
        raw = out / "raw" / r.run_id
        t = time.perf_counter()
        simulate_run(
            raw,
            SimConfig(
                speed_kmh=r.speed_kmh,
                length_km=r.length_km,
                seed=r.seed,
                accel_mps2=r.accel_mps2,
                stop=r.stop,
                direction=r.direction,  # type: ignore[arg-type]
                world=r.world,  # type: ignore[arg-type]
                track_seed=r.track_seed,
                ablate=r.ablate,
            ),
        )
        ingest_run(raw / "recording.csv", raw / "channels.toml", camp, run_id=r.run_id, force=True)
        echo(f"simulated + ingested {r.run_id} in {time.perf_counter() - t:.0f} s")
    return camp


METRIC_KEYS = (
    "r",
    "r2",
    "rmse_mm",
    "mean_abs_residual_mm",
    "lag_m",
    "masked_share",
    "speed_kmh_mean",
    "length_m",
    "delay_m",
)


def run_campaign(
    out: Path,
    quick: bool = False,
    echo=print,
    worlds: tuple[str, ...] = ("a", "b"),
    seeds: str = "report",
    models: tuple[str, ...] = MODELS,
    extras: bool = True,
    lines: str = "default",
    extra_kmh: tuple[float, ...] = (),
) -> dict[str, Any]:
    """Simulate, ingest, estimate (seed mode), calibrate on each world's cal160,
    estimate again; returns (and writes OUT/accuracy.json) every row.
    ``lines``: the time-domain line handling of every estimate and
    calibration (:func:`parse_lines`; "default": each model's)."""
    from estimator.models import DEFAULT_MODEL
    from trackforce.stages.calibrate import calibrate_run
    from trackforce.stages.estimate import estimate_run
    from trackforce.stages.report import report_run
    from trackforce.vehicle import write_vehicle

    out.mkdir(parents=True, exist_ok=True)
    line_kw = parse_lines(lines)
    rows: list[dict[str, Any]] = []
    cal: dict[str, Any] = {}
    all_runs: list[RunSpec] = []
    for world in worlds:
        runs = plan(world, seeds, quick, extra_kmh)
        all_runs += runs
        camp = _ensure_runs(out, runs, echo)

        def measure(
            label: str, model: str, params: Path | None, runs=runs, camp=camp, world=world, **kw: Any
        ) -> None:
            for r in runs:
                run_dir = camp / "runs" / r.run_id
                estimate_run(run_dir, params, model, **(line_kw | kw))
                m = report_run(run_dir, figures=False)
                rows.append(
                    {"world": world, "mode": label, "model": model, "run": r.run_id.split("-", 1)[1]}
                    | {k: m.get(k) for k in METRIC_KEYS}
                )

        for model in models:
            measure("seed", model, None)
        cal_dir = camp / "runs" / runs[0].run_id
        variants = [(m, True) for m in models] + ([("halfcoach3", False)] if "halfcoach3" in models else [])
        for model, bounded in variants:
            label = "calibrated" if bounded else "calibrated, unbounded"
            res = calibrate_run(cal_dir, model, bounded=bounded, **line_kw)
            name = f"VEHICLE-{world}-{model}{'' if bounded else '-unbounded'}.toml"
            path = write_vehicle(res, cal_dir, out / name)
            cal[f"{world}/{model}/{label}"] = {"file": str(path)} | res.to_dict()
            echo(
                f"{world}: calibrated {model}{'' if bounded else ' (unbounded)'}: R {res.r_start:.4f} -> "
                f"{res.r_fit:.4f} in {res.elapsed_s:.1f} s, at bound: {res.at_bound}, "
                f"unidentified: {res.unidentified}"
            )
            measure(label, model, path)
        if extras and DEFAULT_MODEL in models:
            path = out / f"VEHICLE-{world}-{DEFAULT_MODEL}.toml"
            measure("calibrated, notches", DEFAULT_MODEL, path, notches=True)
            measure("calibrated, streaming", DEFAULT_MODEL, path, streaming=True)
            from estimator.lookahead import Lookahead

            measure("calibrated, held-back", DEFAULT_MODEL, path, streaming=True, lookahead=Lookahead())
            if cal.get(f"{world}/{DEFAULT_MODEL}/calibrated", {}).get("equalizer"):  # the file's, left out
                measure("calibrated, no equalizer", DEFAULT_MODEL, path, equalizer=False)
        (out / "accuracy.json").write_text(
            json.dumps(
                {"runs": [r.__dict__ for r in all_runs], "rows": rows, "calibration": cal},
                indent=1,
                default=str,
            )
        )
    result = {
        "runs": [r.__dict__ for r in all_runs],
        "rows": rows,
        "calibration": cal,
        "quick": quick,
        "seeds": seeds,
        "default_model": DEFAULT_MODEL,
        "objective": _objective(),
        "lines": lines,
    }
    atomic.write_text(out / "accuracy.json", json.dumps(result, indent=1, default=str))
    return result


def parse_lines(text: str) -> dict[str, Any]:
    """``--lines``: "default" (each model's), "off", or METHOD:WIDTH_HZ
    ("notch:0.15", "cancel:0.15"): the keywords of ``estimate_run`` and
    ``calibrate_run`` (the once-per-revolution notch stays the model's)."""
    from estimator.lines import LineHandling

    if text == "default":
        return {}
    if text == "off":
        return {"lines": False}
    method, _, width = text.partition(":")
    try:
        handling = LineHandling(method, float(width))  # type: ignore[arg-type]
    except ValueError:
        raise SystemExit(
            f"--lines {text!r}: give default, off or METHOD:WIDTH_HZ (notch:0.15, cancel:0.15)"
        ) from None
    return {"lines": True, "line_handling": handling}


def _objective() -> str:
    import estimator.calibration

    return estimator.calibration.OBJECTIVE


def get_r(result: dict[str, Any], world: str, mode: str, model: str, run: str) -> float | None:
    return next(
        (
            x["r"]
            for x in result["rows"]
            if x["world"] == world and x["mode"] == mode and x["model"] == model and x["run"] == run
        ),
        None,
    )


def markdown(result: dict[str, Any]) -> str:
    """The tables of docs/accuracy.md: the bars per world, then every row."""
    dm = result["default_model"]
    worlds = sorted({x["world"] for x in result["rows"]})
    runs = [rid for rid, *_ in _PLAN]
    lines = [
        f"| run | bar ({dm} calibrated) | "
        + " | ".join(
            f"world {w}: {dm} seed | {dm} calibrated | halfcoach3 calibrated | halfcoach3 unbounded"
            for w in worlds
        )
        + " | paper Table 4 |",
        "|---|---|" + "---|---|---|---|" * len(worlds) + "---|",
    ]

    def f(v: float | None) -> str:
        return "-" if v is None else f"{v:.3f}"

    for run in runs:
        cells = []
        for w in worlds:
            cells += [
                f(get_r(result, w, "seed", dm, run)),
                f(get_r(result, w, "calibrated", dm, run)),
                f(get_r(result, w, "calibrated", "halfcoach3", run)),
                f(get_r(result, w, "calibrated, unbounded", "halfcoach3", run)),
            ]
        bar = BAR.get(run)
        lines.append(
            f"| {run} | {'-' if bar is None else f'>= {bar:.3f}'} | "
            + " | ".join(cells)
            + f" | {f(PAPER_R.get(run))} |"
        )
    lines += [
        "",
        "| world | mode | model | run | R | R² | RMSE mm | mean abs res mm | lag m | masked | delay m |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for x in result["rows"]:
        lines.append(
            f"| {x['world']} | {x['mode']} | {x['model']} | {x['run']} | {x['r']:.3f} | {x['r2']:.3f} | "
            f"{x['rmse_mm']:.3f} | {x['mean_abs_residual_mm']:.3f} | {x['lag_m']:+.2f} | {x['masked_share']:.1%} | "
            f"{x['delay_m'] or 0.0:+.2f} |"
        )
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description="regenerate docs/accuracy.md's tables")
    ap.add_argument("out", type=Path)
    ap.add_argument("--quick", action="store_true", help="5 km runs")
    ap.add_argument("--worlds", default="a,b", help="simulator families, comma-separated (a, b, c)")
    ap.add_argument("--seeds", choices=tuple(SEED_BASE), default="report", help="report (docs) or dev seeds")
    ap.add_argument("--models", default=",".join(MODELS), help="models, comma-separated")
    ap.add_argument("--no-extras", action="store_true", help="skip the notch and streaming rows")
    ap.add_argument(
        "--add-speed",
        type=float,
        action="append",
        default=[],
        metavar="KMH",
        help="add a constant-speed run at KMH (as long as v100; repeatable), e.g. 80: a user below TRANSFER_KMH",
    )
    ap.add_argument(
        "--objective",
        choices=("speeds", "band", "d1"),
        help="the calibration's fit objective (estimator.calibration.OBJECTIVE; default: its default)",
    )
    ap.add_argument(
        "--lines",
        default="default",
        help="time-domain line handling of every estimate and calibration: default (the model's), "
        "off, or METHOD:WIDTH_HZ (notch:0.15, cancel:0.15); docs/accuracy-log.md 'Lines'",
    )
    ap.add_argument(
        "--tables",
        nargs="+",
        type=Path,
        metavar="ACCURACY_JSON",
        help="only print the tables of these results (merged)",
    )
    a = ap.parse_args()
    if a.tables:  # e.g. the two worlds run as two processes
        parts = [json.loads(p.read_text()) for p in a.tables]
        merged = parts[0] | {
            "rows": [x for p in parts for x in p["rows"]],
            "runs": [x for p in parts for x in p["runs"]],
        }
        print(markdown(merged))
        return
    if a.objective:  # the comparison of docs/accuracy-log.md ("Decisions")
        import estimator.calibration

        estimator.calibration.OBJECTIVE = a.objective
    t = time.perf_counter()
    result = run_campaign(
        a.out,
        a.quick,
        worlds=tuple(a.worlds.split(",")),
        seeds=a.seeds,
        models=tuple(a.models.split(",")),
        extras=not a.no_extras,
        lines=a.lines,
        extra_kmh=tuple(a.add_speed),
    )
    print(markdown(result))
    print(f"\n({time.perf_counter() - t:.0f} s; {a.out / 'accuracy.json'})")


if __name__ == "__main__":
    main()
