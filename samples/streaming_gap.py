"""The streaming estimates against the batch one, run by run: R against the
reference (each filtered as its estimate is: zero-phase for the batch and the
held-back stream, causal for the causal stream), R of each stream against the
batch estimate itself, masked shares, the measured look-ahead, wall times.

    python -m samples.streaming_gap VEHICLE.toml RUN_DIR... [--ahead-s 2 --ahead-m 40 ...]

Reads the runs (estimated or not) and writes nothing.
"""

from __future__ import annotations

import argparse
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from estimator.lookahead import Lookahead
from estimator.metrics import compare
from estimator.profile import EstimateConfig, Profile
from estimator.reference import filter_reference, reference_level
from trackforce.stages.estimate import compute_profile
from trackforce.vehicle import load_equalizer, load_vehicle


def _r(ref: np.ndarray, est: np.ndarray, step: float) -> float:
    return compare(ref, est, step, max_lag_m=10.0).r


def measure(
    vehicle: Path,
    run_dir: Path,
    lookaheads: list[Lookahead],
    chunk_s: float = 1.0,
    causal: bool = True,
    **config_kw: object,
) -> list[dict[str, object]]:
    """One row per mode (batch, causal, each held-back setting) of ``run_dir``;
    ``config_kw``: :class:`EstimateConfig` fields for all of them."""
    model, params = load_vehicle(vehicle, None)
    config = EstimateConfig(model=model, equalizer=load_equalizer(vehicle), **config_kw)  # type: ignore[arg-type]
    rows: list[dict[str, object]] = []
    out: dict[str, Profile] = {}
    modes: list[tuple[str, float | None, Lookahead | None]] = [("batch", None, None)]
    modes += [("causal", chunk_s, None)] if causal else []
    modes += [
        (
            f"held {la.ahead_s:g}s/{la.ahead_m:g}m/b{la.block_s:g}/h{la.history_s:g}/l{la.lines_s:g}",
            chunk_s,
            la,
        )
        for la in lookaheads
    ]
    for label, ch, la in modes:
        t = time.perf_counter()
        run, prof, _ = compute_profile(run_dir, params, config, chunk_s=ch, lookahead=la)
        wall = time.perf_counter() - t
        out[label] = prof
        assert run.reference is not None
        ref = filter_reference(
            run.reference.chainage_m,
            reference_level(run.reference.left_mm, run.reference.right_mm),
            prof.chainage_m,
            config.band,
            config.step_m,
            zero_phase=label != "causal",
            direction=run.channel_map.run.direction,
        )
        row: dict[str, object] = {
            "run": run_dir.name,
            "mode": label,
            "r": _r(ref, prof.estimate_mm, config.step_m),
            "masked": prof.masked_share,
            "wall_s": wall,
            "delay_m": prof.delay_m,
        }
        if label != "batch":
            b = out["batch"]
            lo, hi = max(b.chainage_m[0], prof.chainage_m[0]), min(b.chainage_m[-1], prof.chainage_m[-1])
            ib = (b.chainage_m >= lo - 1e-6) & (b.chainage_m <= hi + 1e-6)
            ip = (prof.chainage_m >= lo - 1e-6) & (prof.chainage_m <= hi + 1e-6)
            if ib.sum() == ip.sum():
                e, bb = prof.estimate_mm[ip], b.estimate_mm[ib]
                both = np.isfinite(e) & np.isfinite(bb)
                row["r_vs_batch"] = compare(bb, e, config.step_m, max_lag_m=25.0).r
                row["rms_diff_mm"] = float(np.sqrt(np.mean((e[both] - bb[both]) ** 2)))
                row["rms_batch_mm"] = float(np.sqrt(np.mean(bb[both] ** 2)))
                row["valid_agree"] = float(np.mean(np.isfinite(e) == np.isfinite(bb)))
                if label != "causal":  # both on the bins valid in both (the masks' share apart)
                    refc = ref[ip]
                    row["r_common"] = _r(refc, np.where(both, e, np.nan), config.step_m)
                    row["r_batch_common"] = _r(refc, np.where(both, bb, np.nan), config.step_m)
        row["notes"] = [n for n in prof.notes if "look-ahead" in n or "held-back" in n]
        rows.append(row)
    return rows


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("vehicle", type=Path)
    ap.add_argument("runs", type=Path, nargs="+")
    ap.add_argument("--ahead-s", type=float, nargs="+", default=[Lookahead().ahead_s])
    ap.add_argument("--ahead-m", type=float, default=Lookahead().ahead_m)
    ap.add_argument("--block-s", type=float, nargs="+", default=[Lookahead().block_s])
    ap.add_argument("--history-s", type=float, nargs="+", default=[Lookahead().history_s])
    ap.add_argument("--lines-s", type=float, nargs="+", default=[Lookahead().lines_s])
    ap.add_argument("--chunk-s", type=float, default=1.0)
    ap.add_argument("--lines-off", action="store_true", help="no time-domain line removal (diagnosis)")
    ap.add_argument("--no-causal", action="store_true", help="leave out the causal stream")
    a = ap.parse_args(argv)
    las = [
        replace(Lookahead(), ahead_s=s, ahead_m=a.ahead_m, block_s=b, history_s=h, lines_s=ls)
        for ls in a.lines_s
        for s in a.ahead_s
        for b in a.block_s
        for h in a.history_s
    ]
    for run_dir in a.runs:
        kw = {"lines": False} if a.lines_off else {}
        for row in measure(a.vehicle, run_dir, las, a.chunk_s, causal=not a.no_causal, **kw):
            extra = ""
            if "r_vs_batch" in row:
                extra = (
                    f" vs batch R {row['r_vs_batch']:.5f} rms diff {row['rms_diff_mm']:.4f}/"
                    f"{row['rms_batch_mm']:.3f} mm, masks agree {row['valid_agree']:.4f}"
                )
            if "r_common" in row:
                extra += f"; on common bins R {row['r_common']:.4f} (batch {row['r_batch_common']:.4f})"
            print(
                f"{row['run']:12s} {row['mode']:24s} R {row['r']:.4f} masked {row['masked']:.1%} "
                f"delay {row['delay_m']:+.2f} m {row['wall_s']:.1f} s{extra}",
                flush=True,
            )
            for n in row["notes"]:  # type: ignore[attr-defined]
                print("      ", n, flush=True)


if __name__ == "__main__":
    main()
