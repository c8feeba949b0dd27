"""Which of world B's features makes the estimate under-read at low speed: world B
with its features switched off one at a time (docs/accuracy-log.md "Low speed on world
B, by ablation").

    .venv/bin/python -m samples.ablation OUT_DIR --seeds dev --variants=none,-dampers,-hertz
    .venv/bin/python -m samples.ablation OUT_DIR --tables OUT_DIR/ablation.json OTHER/ablation.json

A variant is ``none`` (world B as it is), ``-NAME`` (that feature of
:data:`samples.world_b.ABLATIONS` off alone, or a part of the DAQ of
:data:`samples.world_b.DAQ_PARTS`), ``all`` (every feature of ABLATIONS off) or
``all+NAME`` (every one off but that one).  Per variant it simulates and
ingests, with the variant's features off, world B's calibration run (cal160) and
the 100 and 200 km/h runs of ``samples.accuracy`` and the 60 km/h run of
``samples.speed_sweep`` (the same seeds and tracks, so that the switches are the
only thing that changes between variants), calibrates the default model on that
variant's cal160 alone (the campaign's ``calibrate_run``), estimates the runs and
reports R and the **gain** the estimate misses: |S_re / S_ee| (cross-spectrum of
reference and estimate over the estimate's power; > 1: the estimate under-reads)
in bands of time frequency at the run's median speed, at 2.5-80 m (D1 and its
band-pass's skirts, which R counts too).
``OUT_DIR/<variant>/campaign`` holds the runs; runs already there are not
simulated again.  ``OUT_DIR/ablation.json`` holds every row.
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from samples.accuracy import RunSpec, _ensure_runs, plan
from samples.speed_sweep import sweep_runs
from samples.world_b import ABLATIONS, DAQ_PARTS, SWITCHES
from schemas import atomic

#: the runs of each variant (samples.accuracy's and samples.speed_sweep's names)
RUNS = ("cal160", "v100", "v200", "s60")
#: time-frequency bands [Hz] of the gain table
GAIN_BANDS_HZ = ((0.2, 0.5), (0.5, 1.3), (1.3, 3.4), (3.4, 7.0), (7.0, 10.0), (10.0, 15.0))
#: the wavelengths the gain is read in [m]: D1 (3-25 m) and its band-pass's skirts, where
#: the band-passed reference still has power R counts
WAVELENGTHS_M = (2.5, 80.0)
#: Welch segment along the track [m] (the docs' tf2 diagnosis: 200 m)
SEGMENT_M = 200.0


def variant_ablate(variant: str) -> tuple[str, ...]:
    """The features a variant switches off, sorted.

    Examples
    --------
    >>> variant_ablate("-dampers")
    ('dampers',)
    >>> variant_ablate("none")
    ()
    >>> "hertz" in variant_ablate("all+hertz"), len(variant_ablate("all+hertz")) == len(ABLATIONS) - 1
    (False, True)
    """
    if variant == "none":
        return ()
    if variant.startswith("-") and variant[1:] in SWITCHES:
        return (variant[1:],)
    if variant == "all":
        return tuple(sorted(ABLATIONS))
    if variant.startswith("all+") and variant[4:] in ABLATIONS:
        return tuple(sorted(set(ABLATIONS) - {variant[4:]}))
    raise SystemExit(
        f"variant {variant!r}: give none, -NAME (NAME one of {', '.join(SWITCHES)}), all or all+NAME "
        f"(NAME one of {', '.join(ABLATIONS)})"
    )


def variant_runs(
    variant: str, seeds: str, quick: bool = True, runs: tuple[str, ...] = RUNS
) -> tuple[RunSpec, ...]:
    """``runs`` (of RUNS; cal160 first, whatever is asked) of world B for one variant: the
    campaign's and the sweep's seeds, its features off."""
    ablate = variant_ablate(variant)
    by_name = {r.run_id.split("-", 1)[1]: r for r in plan("b", seeds, quick)}
    by_name |= {r.run_id.split("-", 1)[1]: r for r in sweep_runs("b", seeds, quick, (60.0,))}
    unknown = sorted(set(runs) - set(RUNS))
    if unknown:
        raise SystemExit(f"runs {unknown}: choose from {', '.join(RUNS)}")
    names = ("cal160",) + tuple(n for n in RUNS if n in runs and n != "cal160")
    return tuple(replace(by_name[n], ablate=ablate) for n in names)


def gain_by_band(
    chainage_m: np.ndarray,
    estimate_mm: np.ndarray,
    reference_mm: np.ndarray,
    speed_mps: np.ndarray,
    valid: np.ndarray,
    bands_hz: tuple[tuple[float, float], ...] = GAIN_BANDS_HZ,
) -> list[float | None]:
    """|sum S_re| / sum S_ee over the bins of each time-frequency band (at the
    median valid speed) at WAVELENGTHS_M; None where the band has no such bin.  Arrays (n,), masked
    samples (``valid`` False) count as zero.

    Examples
    --------
    >>> x = np.arange(0, 4000, 0.25); r = np.sin(2 * np.pi * x / 10.0) + np.sin(2 * np.pi * x / 4.0)
    >>> g = gain_by_band(x, 0.5 * r, r, np.full(x.size, 20.0), np.ones(x.size, bool), ((1.5, 2.5), (4.5, 5.5)))
    >>> [round(v, 3) for v in g]
    [2.0, 2.0]
    """
    import scipy.signal

    ok = valid & np.isfinite(estimate_mm) & np.isfinite(reference_mm)
    e = np.where(ok, estimate_mm, 0.0)
    r = np.where(ok, reference_mm, 0.0)
    dx = float(np.median(np.diff(chainage_m)))
    v = float(np.median(speed_mps[ok]))
    n = int(SEGMENT_M / dx)
    f, see = scipy.signal.welch(e, fs=1 / dx, nperseg=n)
    _, ser = scipy.signal.csd(e, r, fs=1 / dx, nperseg=n)
    with np.errstate(divide="ignore"):
        lam = np.where(f > 0, 1 / np.maximum(f, 1e-12), np.inf)
    d1 = (lam > WAVELENGTHS_M[0]) & (lam <= WAVELENGTHS_M[1])
    out: list[float | None] = []
    for lo, hi in bands_hz:
        pick = d1 & (v * f >= lo) & (v * f < hi)
        out.append(
            float(abs(ser[pick].sum()) / see[pick].sum()) if pick.any() and see[pick].sum() > 0 else None
        )
    return out


def _profile_gain(run_dir: Path) -> list[float | None]:
    import pyarrow.parquet as pq

    t = pq.read_table(run_dir / "profile.parquet").to_pydict()
    return gain_by_band(
        np.asarray(t["chainage_m"], float),
        np.asarray(t["estimate_mm"], float),
        np.asarray(t["reference_mm"], float),
        np.asarray(t["speed_mps"], float),
        np.asarray(t["valid"], bool),
    )


def run_variant(
    out: Path, variant: str, seeds: str, quick: bool = True, runs: tuple[str, ...] = RUNS, echo=print
) -> list[dict[str, Any]]:
    """Simulate what is missing, calibrate the default model on the variant's cal160,
    estimate its runs; the rows (R, masked share, gain per band) of one variant."""
    from estimator.models import DEFAULT_MODEL
    from trackforce.stages.calibrate import calibrate_run
    from trackforce.stages.estimate import estimate_run
    from trackforce.stages.report import report_run
    from trackforce.vehicle import write_vehicle

    specs = variant_runs(variant, seeds, quick, runs)
    camp = _ensure_runs(out / variant, specs, echo)
    t = time.perf_counter()
    cal_dir = camp / "runs" / specs[0].run_id
    res = calibrate_run(cal_dir, DEFAULT_MODEL)
    path = write_vehicle(res, cal_dir, out / variant / f"VEHICLE-b-{DEFAULT_MODEL}.toml")
    echo(
        f"{variant} {seeds}: calibrated {DEFAULT_MODEL}: R {res.r_fit:.4f} in {time.perf_counter() - t:.0f} s"
    )
    rows = []
    for r in specs:
        run_dir = camp / "runs" / r.run_id
        estimate_run(run_dir, path, DEFAULT_MODEL)
        m = report_run(run_dir, figures=False)
        gain = _profile_gain(run_dir)
        rows.append(
            {
                "variant": variant,
                "ablate": list(r.ablate),
                "seeds": seeds,
                "run": r.run_id.split("-", 1)[1],
                "r": m["r"],
                "masked_share": m["masked_share"],
                "speed_kmh_mean": m["speed_kmh_mean"],
                "gain": gain,
            }
        )
        echo(
            f"  {r.run_id}: R {m['r']:.4f}, gain "
            + " / ".join("-" if g is None else f"{g:.2f}" for g in gain)
        )
    return rows


def markdown(rows: list[dict[str, Any]]) -> str:
    """One row per (variant, seeds): R of each run, then the gain per band of each run."""
    keys = list(dict.fromkeys((x["variant"], x["seeds"]) for x in rows))
    cell = {(x["variant"], x["seeds"], x["run"]): x for x in rows}
    bands = " / ".join(f"{lo:g}-{hi:g}" for lo, hi in GAIN_BANDS_HZ)
    head = "| variant | seeds | " + " | ".join(f"R {n}" for n in RUNS)
    head += " | " + " | ".join(f"gain {n} ({bands} Hz)" for n in RUNS) + " |"
    lines = [head, "|---|---|" + "---|" * (2 * len(RUNS))]
    for v, s in keys:
        xs = [cell.get((v, s, n)) for n in RUNS]
        rs = ["-" if x is None else f"{x['r']:.4f}" for x in xs]
        gs = [
            "-" if x is None else " / ".join("-" if g is None else f"{g:.2f}" for g in x["gain"]) for x in xs
        ]
        lines.append(f"| {v} | {s} | " + " | ".join(rs) + " | " + " | ".join(gs) + " |")
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description="world B with its features switched off one at a time")
    ap.add_argument("out", type=Path)
    ap.add_argument("--seeds", default="dev", help="samples.accuracy's seed set (dev, dev2)")
    ap.add_argument(
        "--variants",
        default="none," + ",".join(f"-{k}" for k in ABLATIONS),
        help="comma-separated (write --variants=-NAME,...: a value may start with '-'): none, "
        "-NAME (NAME off alone), all, all+NAME (all off but NAME); "
        f"NAME one of {', '.join(ABLATIONS)} (or, for -NAME, a part of the DAQ: {', '.join(DAQ_PARTS)})",
    )
    ap.add_argument(
        "--runs", default=",".join(RUNS), help=f"comma-separated, of {', '.join(RUNS)} (cal160 always)"
    )
    ap.add_argument("--full", action="store_true", help="the campaign's full lengths (default: 5 km runs)")
    ap.add_argument("--tables", nargs="+", type=Path, metavar="ABLATION_JSON", help="only print these tables")
    a = ap.parse_args()
    if a.tables:
        print(markdown([x for p in a.tables for x in json.loads(p.read_text())["rows"]]))
        return
    variants = [v for v in a.variants.split(",") if v]
    for v in variants:
        variant_ablate(v)  # every name checked before the first simulation
    t = time.perf_counter()
    path = a.out / "ablation.json"
    rows: list[dict[str, Any]] = json.loads(path.read_text())["rows"] if path.exists() else []
    for v in variants:
        rows = [x for x in rows if not (x["variant"] == v and x["seeds"] == a.seeds)]
        rows += run_variant(a.out, v, a.seeds, not a.full, tuple(x for x in a.runs.split(",") if x))
        atomic.write_text(path, json.dumps({"rows": rows}, indent=1))
    print(markdown(rows))
    print(f"\n({time.perf_counter() - t:.0f} s; {path})")


if __name__ == "__main__":
    main()
