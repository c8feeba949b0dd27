"""Isolated-defect detection accuracy on the reference simulator (docs/accuracy.md).

    .venv/bin/python -m samples.defect_accuracy OUT_DIR [--quick]

1. Calibrates the default model on a 160 km/h run of its own track (seed 900,
   10 km, the simulator's usual ~1 defect per km), as a user would.
2. For each speed (100, 160, 200 km/h) and each of four seeds, simulates a
   5 km run on its own track (``track_seed`` = seed) with 25 defects drawn by
   the simulator (3-12 mm, 2-15 m, one or both rails), ingests it and
   estimates it with the calibrated parameters (CLI commands, as a user).
3. Runs :func:`estimator.defects.detect_defects` with the shipped detection
   settings (``schemas/config/track_limits.toml``; not tuned here) on the
   estimate, on the optical reference, and on the *true* mean level (the
   noise-free rails from ``samples.simulate.rail_profile``, mapped to the
   odometer chainage the recording uses and band-passed to D1 like the
   reference).
4. For every simulated defect whose depth in the mean level (the rail's depth
   when on both rails, half of it when on one) is >= 4 mm: *found* when the
   estimate has a dip (peak < 0) within +/-3 m of the defect's
   ``chainage_odometer_m``; its amplitude error is against the true level's
   mean-to-peak amplitude at that dip.  A *false alarm* is a detection of the
   estimate with no exceedance of the true level within +/-3 m.

5. Scores the estimate's rows by status (:mod:`estimator.defects`):
   *confirmed*, *flagged* (unconfirmed: running into a masked stretch;
   masked: peak inside one, found in the estimator's unvalidated level
   there) and *total*: the recall of each (a defect counts for a group when
   a dip of that group lies within +/-3 m) and its false alarms per 10 km of
   run (per 10 km of *valid* estimate in the first table, as before).

Prints two markdown tables (per speed; by status) and writes
``OUT_DIR/defect_accuracy.json``.
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow.parquet as pq

from estimator.bands import Band, bandpass
from estimator.defects import STATUSES, Defects, Status, detect_defects
from estimator.unassessed import unassessed_stretches
from schemas.limits import TrackLimits, load_limits

SPEEDS_KMH = (100.0, 160.0, 200.0)
SEEDS = (11, 12, 13, 14)
LENGTH_KM = 5.0
N_DEFECTS = 25
CAL_SEED, CAL_LENGTH_KM = 900, 10.0
MATCH_M = 3.0
MIN_DEPTH_MM = 4.0
STEP_M = 0.25


def _cli(args: list[str]) -> str:
    from typer.testing import CliRunner

    from trackforce.cli import app

    res = CliRunner().invoke(app, args)
    if res.exit_code != 0:
        raise RuntimeError(f"trackforce {' '.join(args)} failed:\n{res.output}")
    return res.output


def _simulate_and_ingest(out: Path, run_id: str, config: Any) -> Path:
    from samples.simulate import simulate_run

    run_dir = out / "campaign" / "runs" / run_id
    if (run_dir / "recording.parquet").exists():
        return run_dir
    raw = out / "raw" / run_id
    simulate_run(raw, config)
    _cli(
        ["ingest", str(raw / "recording.csv"), "--map", str(raw / "channels.toml")]
        + ["--out", str(out / "campaign"), "--run-id", run_id, "--quiet", "--force"]
    )
    return run_dir


def true_d1_level(truth: dict[str, Any], grid_m: np.ndarray) -> np.ndarray:
    """The noise-free mean level [mm] on ``grid_m`` (odometer chainage), band-passed to D1."""
    from samples.simulate import SimConfig, rail_profile

    cfg = dict(truth["config"])
    for key in ("grow_defects", "add_defects"):
        if key in cfg:
            cfg[key] = tuple(tuple(v) for v in cfg[key])
    rail = rail_profile(SimConfig(**cfg), truth["profile"]["x_lo_m"], truth["profile"]["x_hi_m"])
    odo = truth["odometry"]
    scale = odo["wheel_diameter_nominal_m"] / odo["wheel_diameter_true_m"]
    sign = 1.0 if cfg["direction"] == "increasing" else -1.0
    chain = cfg["start_chainage_m"] + sign * rail.x_m * scale
    mean_mm = 0.5 * (rail.left_m + rail.right_m) * 1e3
    order = np.argsort(chain)
    # average the 0.05 m grid into 0.25 m bins (as the reference is sampled), then band-pass
    lo, hi = grid_m[0] - 200.0, grid_m[-1] + 200.0
    fine = np.arange(lo, hi, STEP_M)
    level = np.interp(fine, chain[order], mean_mm[order])
    d1 = bandpass(Band.D1, STEP_M).apply(level)
    return np.interp(grid_m, fine, d1)


#: the groups of the estimate's rows scored (estimator.defects statuses): each alone,
#: the list as it was before masked stretches were searched, and every row
GROUPS: dict[str, tuple[Status, ...]] = {
    "confirmed": ("confirmed",),
    "unconfirmed": ("unconfirmed",),
    "masked": ("masked",),
    "flagged": ("unconfirmed", "masked"),
    "valid_only": ("confirmed", "unconfirmed"),
    "total": STATUSES,
}
FALSE_ALARM_MM = (0.0, 2.0, 3.0)


@dataclass(frozen=True)
class RunScore:
    run_id: str
    speed_kmh: float
    seed: int
    valid_km: float
    km: float  # the profile's whole length
    masked_searched_km: float  # masked stretches where the estimator's level was kept
    defects: list[dict[str, Any]]  # one per simulated defect >= MIN_DEPTH_MM (mean level)
    false_alarms: dict[str, list[int]]  # by status: [all, >= 2 mm, >= 3 mm]
    detections: dict[str, int]  # by status
    ref_false_alarms: int


def _nearest(d: Defects, at_m: float, dips_only: bool, rows: np.ndarray | None = None) -> int | None:
    ok = np.abs(d.chainage_m - at_m) <= MATCH_M
    if dips_only:
        ok &= d.peak_mm < 0
    if rows is not None:
        ok &= np.isin(np.arange(len(d)), rows)
    if not ok.any():
        return None
    idx = np.flatnonzero(ok)
    return int(idx[np.argmin(np.abs(d.chainage_m[idx] - at_m))])


def _false_alarms(d: Defects, truth_d: Defects, min_amp: float = 0.0, rows: np.ndarray | None = None) -> int:
    n = 0
    for i in range(len(d)) if rows is None else rows:
        c, a = d.chainage_m[i], d.amplitude_mm[i]
        if a >= min_amp and not np.any(np.abs(truth_d.chainage_m - c) <= MATCH_M):
            n += 1
    return n


def _estimate_parameters(t: Any) -> dict[str, Any]:
    prov = json.loads((t.schema.metadata or {}).get(b"trackforce.provenance", b"[]"))
    step: dict[str, Any] = next((s for s in reversed(prov) if s.get("step") == "estimate"), {})
    return dict(step.get("parameters", {}))


def score_run(run_dir: Path, truth: dict[str, Any], limits: TrackLimits) -> RunScore:
    t = pq.read_table(run_dir / "profile.parquet")
    col = lambda n: t.column(n).to_numpy(zero_copy_only=False)  # noqa: E731
    x, valid = col("chainage_m"), col("valid").astype(bool)
    est, ref, speed = np.where(valid, col("estimate_mm"), np.nan), col("reference_mm"), col("speed_mps")
    masked = col("masked_estimate_mm") if "masked_estimate_mm" in t.column_names else None
    true = true_d1_level(truth, x)
    min_speed = float(_estimate_parameters(t).get("min_speed_mps", 12.5))
    gaps = unassessed_stretches(
        x, valid, speed, min_speed_mps=min_speed, level_mm=est, masked_level_mm=masked
    )
    d_est = detect_defects(x, est, valid, speed, limits, masked_level_mm=masked, unassessed=gaps)
    d_ref = detect_defects(x, ref, np.isfinite(ref), speed, limits)
    d_true = detect_defects(x, true, np.ones(x.size, bool), speed, limits)
    by_status = {name: d_est.only(*st) for name, st in GROUPS.items()}
    rows = []
    for td in truth["defects"]:
        mean_depth = td["depth_mm"] * (1.0 if td["rail"] == "both" else 0.5)
        if mean_depth < MIN_DEPTH_MM:
            continue
        at = td["chainage_odometer_m"]
        near = np.abs(x - at) <= 5.0
        covered = bool(near.any() and valid[near].all())
        found = {name: _nearest(d_est, at, True, idx) for name, idx in by_status.items()}
        i = found["valid_only"]  # the amplitudes: of what the valid estimate alone finds, as before
        m = found["masked"]
        j = _nearest(d_true, at, dips_only=True)
        k = _nearest(d_ref, at, dips_only=True)
        true_amp = float(d_true.amplitude_mm[j]) if j is not None else float("nan")
        row = {
            "chainage_odometer_m": at,
            "depth_mm": td["depth_mm"],
            "mean_depth_mm": mean_depth,
            "length_m": td["length_m"],
            "rail": td["rail"],
            "covered": covered,
            "found": i is not None,
            **{f"found_{name}": f is not None for name, f in found.items()},
            "mask_reason": d_est.mask_reason[found["total"]]
            if found["total"] is not None
            else gaps.reason_near(at, at),
            "true_amplitude_mm": true_amp,
            "position_error_m": float(d_est.chainage_m[i] - at) if i is not None else None,
            "amplitude_mm": float(d_est.amplitude_mm[i]) if i is not None else None,
            "amplitude_error": (float(d_est.amplitude_mm[i]) - true_amp) / true_amp
            if i is not None
            else None,
            "masked_position_error_m": float(d_est.chainage_m[m] - at) if m is not None else None,
            "masked_amplitude_error": (float(d_est.amplitude_mm[m]) - true_amp) / true_amp
            if m is not None
            else None,
            "ref_found": k is not None,
            "ref_amplitude_error": (float(d_ref.amplitude_mm[k]) - true_amp) / true_amp
            if k is not None
            else None,
        }
        rows.append(row)
    searched = gaps.length_m * gaps.searched_pct / 100 if len(gaps) else np.zeros(0)
    return RunScore(
        run_dir.name,
        float(truth["config"]["speed_kmh"]),
        int(truth["config"]["seed"]),
        float(valid.sum() * STEP_M / 1000),
        float(x.size * STEP_M / 1000),
        float(np.sum(searched) / 1000),
        rows,
        {
            name: [_false_alarms(d_est, d_true, mm, idx) for mm in FALSE_ALARM_MM]
            for name, idx in by_status.items()
        },
        {name: int(idx.size) for name, idx in by_status.items()},
        _false_alarms(d_ref, d_true),
    )


def summarise(scores: list[RunScore]) -> dict[str, Any]:
    rows = [r for s in scores for r in s.defects]
    cov = [r for r in rows if r["covered"]]
    found = [r for r in rows if r["found"]]
    pos = np.abs([r["position_error_m"] for r in found]) if found else np.array([np.nan])
    amp = np.abs([r["amplitude_error"] for r in found if np.isfinite(r["amplitude_error"])])
    amp = amp if amp.size else np.array([np.nan])
    mamp = np.abs([r["masked_amplitude_error"] for r in rows if r["masked_amplitude_error"] is not None])
    mamp = mamp[np.isfinite(mamp)]
    ref_amp = np.abs([r["ref_amplitude_error"] for r in rows if r["ref_found"]])
    km = sum(s.valid_km for s in scores)
    run_km = sum(s.km for s in scores)
    share = lambda key: sum(r[key] for r in rows) / len(rows) if rows else float("nan")  # noqa: E731
    out: dict[str, Any] = {
        "defects": len(rows),
        "covered": len(cov),
        "found": len(found),
        "found_share": len(found) / len(rows) if rows else float("nan"),
        "found_share_covered": sum(r["found"] for r in cov) / len(cov) if cov else float("nan"),
        "position_error_median_m": float(np.median(pos)),
        "position_error_p95_m": float(np.percentile(pos, 95)),
        "amplitude_error_mean": float(np.mean(amp)),
        "amplitude_error_median": float(np.median(amp)),
        "amplitude_error_p90": float(np.percentile(amp, 90)),
        "amplitude_within_25pct": float(np.mean(amp <= 0.25)),
        "amplitude_bias": float(np.nanmean([r["amplitude_error"] for r in found])) if found else float("nan"),
        "no_true_amplitude": sum(1 for r in found if not np.isfinite(r["amplitude_error"])),
        "masked_amplitude_error_mean": float(np.mean(mamp)) if mamp.size else float("nan"),
        "valid_km": km,
        "run_km": run_km,
        "masked_searched_km": sum(s.masked_searched_km for s in scores),
        "false_alarms_per_10km": 10 * sum(s.false_alarms["valid_only"][0] for s in scores) / km,
        "false_alarms_2mm_per_10km": 10 * sum(s.false_alarms["valid_only"][1] for s in scores) / km,
        "false_alarms_3mm_per_10km": 10 * sum(s.false_alarms["valid_only"][2] for s in scores) / km,
        "detections_per_10km": 10 * sum(s.detections["valid_only"] for s in scores) / km,
        "reference_found_share": sum(r["ref_found"] for r in rows) / len(rows) if rows else float("nan"),
        "reference_amplitude_error_mean": float(np.mean(ref_amp)) if ref_amp.size else float("nan"),
        "reference_false_alarms_per_10km": 10 * sum(s.ref_false_alarms for s in scores) / km,
    }
    for name in GROUPS:  # recall and false alarms per 10 km of run, by status
        out[f"recall_{name}"] = share(f"found_{name}")
        for j, mm in enumerate(FALSE_ALARM_MM):
            tag = "" if mm == 0 else f"_{mm:.0f}mm"
            out[f"false_alarms{tag}_per_10km_run_{name}"] = (
                10 * sum(s.false_alarms[name][j] for s in scores) / run_km
            )
        out[f"detections_per_10km_run_{name}"] = 10 * sum(s.detections[name] for s in scores) / run_km
    missed = [r for r in rows if not r["found_total"]]
    out["missed_by_reason"] = {
        str(k): sum(1 for r in missed if r["mask_reason"] == k) for k in {r["mask_reason"] for r in missed}
    }
    return out


def run(out: Path, quick: bool = False, seeds: tuple[int, ...] = SEEDS, echo=print) -> dict[str, Any]:
    from samples.simulate import SimConfig

    out.mkdir(parents=True, exist_ok=True)
    limits = load_limits()
    seeds = seeds[:2] if quick else seeds
    length = 2.0 if quick else LENGTH_KM
    vehicle = out / "VEHICLE.toml"
    if not vehicle.exists():
        t = time.perf_counter()
        cal = _simulate_and_ingest(
            out, "cal160", SimConfig(speed_kmh=160.0, length_km=CAL_LENGTH_KM, seed=CAL_SEED)
        )
        _cli(["calibrate", str(cal), "--out", str(vehicle)])
        echo(f"calibrated on cal160 in {time.perf_counter() - t:.0f} s")
    scores: list[RunScore] = []
    for speed in SPEEDS_KMH:
        for seed in seeds:
            run_id = f"v{speed:.0f}s{seed}"
            t = time.perf_counter()
            cfg = SimConfig(
                speed_kmh=speed, length_km=length, seed=seed, n_defects=N_DEFECTS if not quick else 10
            )
            run_dir = _simulate_and_ingest(out, run_id, cfg)
            _cli(["estimate", str(run_dir), "--params", str(vehicle)])
            truth = json.loads((out / "raw" / run_id / "truth.json").read_text())
            scores.append(score_run(run_dir, truth, limits))
            echo(f"{run_id}: {time.perf_counter() - t:.0f} s")
    by_speed = {f"{s:.0f}": summarise([x for x in scores if x.speed_kmh == s]) for s in SPEEDS_KMH}
    result = {
        "speeds": by_speed,
        "all": summarise(scores),
        "runs": [s.__dict__ for s in scores],
        "settings": {
            "detection": vars(limits.detection),
            "match_m": MATCH_M,
            "min_mean_depth_mm": MIN_DEPTH_MM,
            "seeds": list(seeds),
            "length_km": length,
            "n_defects_per_run": N_DEFECTS if not quick else 10,
            "calibration": f"default model, cal160: 160 km/h, {CAL_LENGTH_KM} km, seed {CAL_SEED}",
        },
    }
    (out / "defect_accuracy.json").write_text(json.dumps(result, indent=1))
    return result


def markdown(result: dict[str, Any]) -> str:
    cols = [
        ("defects", "defects >= 4 mm", "{:d}"),
        ("found_share", "found (+/-3 m)", "{:.1%}"),
        ("found_share_covered", "found, where not masked", "{:.1%}"),
        ("position_error_p95_m", "p95 |position error| m", "{:.2f}"),
        ("amplitude_error_mean", "mean |amplitude error|", "{:.1%}"),
        ("amplitude_error_p90", "p90 |amplitude error|", "{:.1%}"),
        ("amplitude_within_25pct", "share within 25 %", "{:.1%}"),
        ("amplitude_bias", "mean amplitude error (signed)", "{:+.1%}"),
        ("false_alarms_per_10km", "false alarms / 10 km", "{:.1f}"),
        ("false_alarms_2mm_per_10km", "false alarms >= 2 mm / 10 km", "{:.1f}"),
        ("false_alarms_3mm_per_10km", "false alarms >= 3 mm / 10 km", "{:.2f}"),
        ("detections_per_10km", "detections / 10 km", "{:.0f}"),
        ("reference_found_share", "optical reference: found", "{:.1%}"),
        ("reference_amplitude_error_mean", "optical reference: mean |amp. error|", "{:.1%}"),
    ]
    keys = list(result["speeds"])
    lines = ["| | " + " | ".join(f"{k} km/h" for k in keys) + " | all |", "|---|" + "---|" * (len(keys) + 1)]
    for key, label, fmt in cols:
        vals = [result["speeds"][k][key] for k in keys] + [result["all"][key]]
        lines.append(f"| {label} | " + " | ".join(fmt.format(v) for v in vals) + " |")
    return "\n".join(lines)


def markdown_status(result: dict[str, Any]) -> str:
    """Recall and false alarms by status (estimator.defects): confirmed, flagged, every row."""
    groups = [
        ("confirmed", "confirmed"),
        ("flagged", "flagged (unconfirmed + masked)"),
        ("unconfirmed", "  of which unconfirmed"),
        ("masked", "  of which masked"),
        ("total", "total (every row)"),
    ]
    keys = list(result["speeds"]) + ["all"]
    pick = lambda k: result["all"] if k == "all" else result["speeds"][k]  # noqa: E731
    lines = [
        "| rows | recall, "
        + ", ".join(f"{k} km/h" if k != "all" else "all" for k in keys)
        + " | false alarms / 10 km (all) | >= 2 mm | >= 3 mm | rows / 10 km |",
        "|---|---|---|---|---|---|",
    ]
    for g, label in groups:
        a = pick("all")
        lines.append(
            f"| {label} | "
            + " / ".join(f"{pick(k)[f'recall_{g}']:.1%}" for k in keys)
            + f" | {a[f'false_alarms_per_10km_run_{g}']:.1f} | {a[f'false_alarms_2mm_per_10km_run_{g}']:.1f}"
            + f" | {a[f'false_alarms_3mm_per_10km_run_{g}']:.2f} | {a[f'detections_per_10km_run_{g}']:.0f} |"
        )
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description="isolated-defect detection accuracy on the simulator")
    ap.add_argument("out", type=Path)
    ap.add_argument("--quick", action="store_true", help="2 seeds, 2 km runs")
    ap.add_argument(
        "--seeds",
        type=int,
        nargs="+",
        default=list(SEEDS),
        help=f"one run per seed and speed (default {SEEDS})",
    )
    a = ap.parse_args()
    t = time.perf_counter()
    result = run(a.out, a.quick, tuple(a.seeds))
    print(markdown(result))
    print()
    print(markdown_status(result))
    print(f"\n({time.perf_counter() - t:.0f} s; {a.out / 'defect_accuracy.json'})")


if __name__ == "__main__":
    main()
