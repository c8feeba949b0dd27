"""Plain-text tables for the terminal: run metrics, a calibration fit."""

from __future__ import annotations

from typing import Any

import numpy as np

from estimator.calibration import MODE_LEVELS, WEIGHT_SD, CalibrationResult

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
            v = (
                (f"{run_id} (calibration)" if m.get("calibration_run") else run_id)
                if key == "run"
                else m.get(key)
            )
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
    """A terminal table of a calibration fit, with its warnings."""
    band = result.fit_band_m
    rows = [
        f"model {result.model}: R {result.r_start:.4f} -> {result.r_fit:.4f} "
        f"(gain {result.r_fit - result.r_start:+.4f}), RMSE {result.rmse_start_mm:.3f} -> {result.rmse_fit_mm:.3f} mm, "
        f"{result.evaluations} evaluations in {result.elapsed_s:.1f} s",
        f"fitted in {band[0]:.2f}-{band[1]:.1f} m ({'MAP, physical prior and bounds' if result.bounded else 'unbounded least squares'})"
        + (
            f"; R on the parts of the run the fit did not use: {result.r_holdout:.4f}"
            if np.isfinite(result.r_holdout)
            else ""
        ),
    ]
    rows.append(
        f"{'parameter':10} {'start':>11} {'fitted':>11} {'68 % interval*':>23} {'95 % interval*':>23} "
        f"{'sd/prior':>8}  unit"
    )
    for f in result.fitted:
        flag = "  AT BOUND" if f.at_bound else ""
        if not f.identified and np.isfinite(f.prior_ratio):
            flag += "  not identified (its prior decides it)"
        ratio = f"{f.prior_ratio:8.2f}" if np.isfinite(f.prior_ratio) else f"{'-':>8}"
        i68, i95 = (f"{lo:10.4g} - {hi:<10.4g}" for lo, hi in (f.interval(68), f.interval(95)))
        rows.append(
            f"{f.name:10} {f.start:11.4g} {f.value:11.4g} {i68:>23} {i95:>23} {ratio}  {f.unit}{flag}"
        )
    k68, k95 = result.interval_factors[68], result.interval_factors[95]
    if result.intervals == "profile":
        rows.append(
            "* profile-likelihood intervals: where the fit's cost, minimised over the other parameters, "
            "rises by the likelihood-ratio level of one parameter (0.5 | 1.92, scaled by the sandwich's "
            "over the curvature's variance: correlated residuals), per parameter, no factor "
            f"({result.profile_evaluations} evaluations in {result.profile_s:.1f} s; their coverage on "
            "simulated vehicles: docs/accuracy-log.md); each interval also holds the competing modes within "
            "its level (below)"
        )
    else:
        rows.append(
            f"* calibrated intervals: value * exp(-/+ {k68:g} | {k95:g} x the local sd of its log), the local sd "
            "from the fit's curvature (sandwich, correlated residuals); the factors were measured so that they "
            'cover the truth 68 / 95 % of the time on simulated vehicles drawn from the prior (docs/accuracy-log.md "Uncertainties"); '
            "each interval also holds the competing modes within its likelihood-ratio level (below)"
        )
    if result.starts:
        best = result.starts[0]
        rows.append(
            f"multi-start: {len(result.starts)} starts ("
            + ", ".join(
                f"{x.name} {x.cost - best.cost:+.2f}" + (f" ({x.stopped})" if x.stopped else "")
                for x in result.starts
            )
            + " in cost over the best"
            + ("; stopped early where it says why" if any(x.stopped for x in result.starts) else "")
            + f"), the best from {best.name}; "
            + (f"{len(result.modes)} competing mode(s)" if result.modes else "no competing mode")
            + f" within {MODE_LEVELS[95]:g} of its cost"
        )
    if result.weight_kg is not None:
        measured, model = result.weight_kg
        rows.append(
            f"static weight on the instrumented bogie: measured {measured:.0f} kg, the fitted masses "
            f"{model:.0f} kg ({model / measured - 1:+.1%}; fitted with a {WEIGHT_SD:.0%} sd)"
        )
    rows += [f"weakly informed combination: {w}" for w in result.weak_directions]
    if result.transfer_kmh is not None:
        lo, hi = result.transfer_kmh
        rows.append(
            f"fitted for D1 at {lo:.0f}-{hi:.0f} km/h (and the runs' own speeds): the frequencies D1 "
            "has at those speeds; below the slowest, calibrate on a run at that speed too"
        )
    for t in result.transfer:  # what the posterior does at the speeds the parameters are for
        top = sorted(t.by_parameter.items(), key=lambda kv: -kv[1])[:3]
        rows.append(
            f"at {t.speed_kmh:5.0f} km/h the parameters' uncertainty moves the estimate by "
            f"{t.relative_sd:.1%} rms (alone: " + ", ".join(f"{n} {v:.1%}" for n, v in top) + ")"
        )
    rows += [f"warning: {w}" for w in result.warnings()]
    if not np.isfinite(result.r_fit) or not result.success:
        rows.append(f"warning: the optimiser says: {result.message}")
    return "\n".join(rows)
