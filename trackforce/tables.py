"""Plain-text tables for the terminal: run metrics, a calibration fit."""

from __future__ import annotations

from typing import Any

import numpy as np

from estimator.calibration import CalibrationResult

COLUMNS = [
    ("run", "{}"),
    ("model", "{}"),
    ("params_source", "{}"),
    ("band", "{}"),
    ("speed_kmh_mean", "{:.0f}"),
    ("length_m", "{:.0f}"),
    ("r", "{:.3f}"),
    ("r2", "{:.3f}"),
    ("rmse_mm", "{:.3f}"),
    ("mean_abs_residual_mm", "{:.3f}"),
    ("lag_m", "{:+.2f}"),
    ("masked_share", "{:.1%}"),
    ("delay_m", "{:.2f}"),
]
HEADERS = {
    "speed_kmh_mean": "km/h",
    "length_m": "length m",
    "rmse_mm": "RMSE mm",
    "mean_abs_residual_mm": "|res| mm",
    "lag_m": "lag m",
    "masked_share": "masked",
    "r": "R",
    "r2": "R2",
    "delay_m": "delay m",
    "params_source": "params",
}


def metrics_table(rows: list[tuple[str, dict[str, Any]]]) -> str:
    cells = [[HEADERS.get(k, k) for k, _ in COLUMNS]]
    for run_id, m in rows:
        line = []
        for key, fmt in COLUMNS:
            v = run_id if key == "run" else m.get(key)
            line.append("-" if v is None else fmt.format(v))
        cells.append(line)
    widths = [max(len(r[i]) for r in cells) for i in range(len(COLUMNS))]
    out = [
        "  ".join(c.rjust(w) if i else c.ljust(w) for i, (c, w) in enumerate(zip(r, widths, strict=True)))
        for r in cells
    ]
    out.insert(1, "  ".join("-" * w for w in widths))
    return "\n".join(out)


def calibration_table(result: CalibrationResult) -> str:
    """A terminal table of a calibration fit."""
    rows = [
        f"model {result.model}: R {result.r_start:.4f} -> {result.r_fit:.4f} "
        f"(gain {result.r_fit - result.r_start:+.4f}), RMSE {result.rmse_start_mm:.3f} -> {result.rmse_fit_mm:.3f} mm, "
        f"{result.evaluations} evaluations in {result.elapsed_s:.1f} s"
    ]
    rows.append(f"{'parameter':10} {'start':>11} {'fitted':>11} {'+/- 1 sd':>10}  unit")
    for f in result.fitted:
        flag = (
            "  AT BOUND (poorly identified)"
            if f.at_bound
            else "  poorly identified (sd > value)"
            if f.sd > f.value
            else ""
        )
        rows.append(f"{f.name:10} {f.start:11.4g} {f.value:11.4g} {f.sd:10.2g}  {f.unit}{flag}")
    if not np.isfinite(result.r_fit) or not result.success:
        rows.append(f"warning: the optimiser says: {result.message}")
    return "\n".join(rows)
