"""The accuracy campaign of docs/accuracy.md, regenerated from scratch.

    .venv/bin/python -m samples.accuracy OUT_DIR [--quick]

Simulates the four runs with the reference simulator (samples/), ingests
them, estimates every run in seed mode (each model's default parameters:
Table 2 for the paper's model), calibrates every model on the 160 km/h run,
estimates every run again with those parameters, and prints the tables
(markdown) that docs/accuracy.md quotes.  Equivalent commands per run are
printed too.  ``--quick`` uses 5 km runs (a few tens of seconds).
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

    def simulate_args(self) -> list[str]:
        a = [
            "--speed-kmh",
            f"{self.speed_kmh:g}",
            "--length-km",
            f"{self.length_km:g}",
            "--seed",
            str(self.seed),
        ]
        return a + (["--accel-mps2", f"{self.accel_mps2:g}"] if self.accel_mps2 else [])


#: calibration run first; lengths as the paper's Table 4 runs (29-33 km, 13 km at 100 km/h)
RUNS = (
    RunSpec("cal160", 160.0, 30.0, 1),
    RunSpec("v200", 200.0, 30.0, 2),
    RunSpec("v100", 100.0, 15.0, 3),
    RunSpec("acc160", 160.0, 30.0, 4, 0.4),
)
BAR = {"halfcoach3": (0.93, 0.92, 0.87, 0.92), "best": (0.97, 0.97, 0.94, 0.97)}
PAPER_R = (
    0.827,
    0.798,
    0.579,
    0.843,
)  # Table 4: runs 1 (cal), 3 (200), 4 (100), 2 (160, a second run)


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
            SimConfig(speed_kmh=r.speed_kmh, length_km=r.length_km, seed=r.seed, accel_mps2=r.accel_mps2),
        )
        ingest_run(raw / "recording.csv", raw / "channels.toml", camp, run_id=r.run_id, force=True)
        echo(f"simulated + ingested {r.run_id} in {time.perf_counter() - t:.0f} s")
    return camp


def run_campaign(out: Path, quick: bool = False, echo=print) -> dict[str, Any]:
    from trackforce.stages.calibrate import calibrate_run
    from trackforce.stages.estimate import estimate_run
    from trackforce.stages.report import report_run
    from trackforce.vehicle import write_vehicle

    runs = tuple(
        RunSpec(r.run_id, r.speed_kmh, 5.0 if quick else r.length_km, r.seed, r.accel_mps2) for r in RUNS
    )
    out.mkdir(parents=True, exist_ok=True)
    camp = _ensure_runs(out, runs, echo)
    rows: list[dict[str, Any]] = []

    def measure(label: str, model: str, params: Path | None, **kw: Any) -> None:
        for r in runs:
            run_dir = camp / "runs" / r.run_id
            estimate_run(run_dir, params, model, **kw)
            m = report_run(run_dir, figures=False)
            rows.append(
                {
                    "mode": label,
                    "model": model,
                    "run": r.run_id,
                    **{
                        k: m.get(k)
                        for k in (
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
                    },
                }
            )

    for model in MODELS:
        measure("seed", model, None)
    cal: dict[str, Any] = {}
    for model in MODELS:
        res = calibrate_run(camp / "runs" / runs[0].run_id, model)
        path = write_vehicle(res, camp / "runs" / runs[0].run_id, out / f"VEHICLE-{model}.toml")
        cal[model] = {
            "file": str(path),
            **{k: v for k, v in res.to_dict().items() if k != "fitted"},
            "fitted": [f.to_dict() for f in res.fitted],
        }
        echo(
            f"calibrated {model}: R {res.r_start:.4f} -> {res.r_fit:.4f} in {res.elapsed_s:.1f} s, at bound: {res.at_bound}"
        )
        measure("calibrated", model, path)
    best = max(
        MODELS,
        key=lambda m: min(x["r"] for x in rows if x["mode"] == "calibrated" and x["model"] == m),
    )
    measure("calibrated, notches", best, out / f"VEHICLE-{best}.toml", notches=True)
    measure("calibrated, streaming", best, out / f"VEHICLE-{best}.toml", streaming=True)
    result = {
        "runs": [r.__dict__ for r in runs],
        "rows": rows,
        "calibration": cal,
        "best": best,
        "quick": quick,
    }
    atomic.write_text(out / "accuracy.json", json.dumps(result, indent=1, default=str))
    return result


def markdown(result: dict[str, Any]) -> str:
    runs = [r["run_id"] for r in result["runs"]]
    lines = [
        "| mode | model | run | R | R² | RMSE mm | mean abs res mm | lag m | masked |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for x in result["rows"]:
        lines.append(
            f"| {x['mode']} | {x['model']} | {x['run']} | {x['r']:.3f} | {x['r2']:.3f} | {x['rmse_mm']:.3f} | "
            f"{x['mean_abs_residual_mm']:.3f} | {x['lag_m']:+.2f} | {x['masked_share']:.1%} |"
        )
    lines += [
        "",
        "| run | paper Table 4 R | bar halfcoach3 | calibrated halfcoach3 | bar best | calibrated "
        + result["best"]
        + " |",
        "|---|---|---|---|---|---|",
    ]

    def get(mode, model, run):
        return next(
            x["r"] for x in result["rows"] if x["mode"] == mode and x["model"] == model and x["run"] == run
        )  # noqa: E731

    for i, run in enumerate(runs):
        lines.append(
            f"| {run} | {PAPER_R[i]:.3f} | {BAR['halfcoach3'][i]:.2f} | {get('calibrated', 'halfcoach3', run):.3f} | "
            f"{BAR['best'][i]:.2f} | {get('calibrated', result['best'], run):.3f} |"
        )
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description="regenerate docs/accuracy.md's tables")
    ap.add_argument("out", type=Path)
    ap.add_argument("--quick", action="store_true", help="5 km runs")
    a = ap.parse_args()
    t = time.perf_counter()
    result = run_campaign(a.out, a.quick)
    print(markdown(result))
    print(f"\n({time.perf_counter() - t:.0f} s; {a.out / 'accuracy.json'})")


if __name__ == "__main__":
    main()
