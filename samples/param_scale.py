"""A per-run oracle for one calibrated parameter (docs/accuracy.md "Speeds and
calibration speeds"): R of each run estimated with a calibration whose one
parameter is scaled by each factor, everything else (the other parameters,
the equalizer) as calibrated.

    .venv/bin/python -m samples.param_scale VEHICLE.toml c_p 0.8,1,1.25 RUN_DIR...

What it answers: could an equivalent-linearised (amplitude-dependent) element
help?  Such an element is, on a run at one speed, one linear value of it
(its damping at that run's response amplitudes); the best factor per run,
chosen knowing the reference, bounds what any law of it could gain on that
run with the rest of the calibration kept.  The estimate is the campaign's
(``estimate_run``, ``report_run``); the run folders' profile.parquet and
metrics.json are overwritten (run it on copies).
"""

from __future__ import annotations

import argparse
import re
import tempfile
from pathlib import Path

from schemas import atomic
from schemas.errors import ParameterError


def scaled_vehicle_text(text: str, name: str, factor: float) -> str:
    """VEHICLE.toml's text with ``[params]``' ``name`` multiplied by ``factor``
    (the rest, comments and the equalizer included, as it was).

    Examples
    --------
    >>> print(scaled_vehicle_text('model = "coach10"\\n[params]\\nc_p = 2.0  # N s/m\\n', "c_p", 1.5))
    model = "coach10"
    [params]
    c_p = 3.0  # N s/m
    <BLANKLINE>
    """
    head, sep, rest = text.partition("[params]\n")
    table, nxt, tail = rest.partition("\n[")
    m = re.search(rf"^{re.escape(name)} = ([0-9.eE+-]+)", table, re.M)
    if not sep or m is None:
        raise ParameterError(f"no parameter {name!r} in the [params] table")
    value = float(m.group(1)) * factor
    return head + sep + table[: m.start(1)] + repr(value) + table[m.end(1) :] + nxt + tail


def scan(
    vehicle: Path, name: str, factors: tuple[float, ...], run_dirs: list[Path], echo=print
) -> dict[float, dict[str, float]]:
    """R (band D1) of every run per factor: {factor: {run folder name: R}}."""
    from trackforce.stages.estimate import estimate_run
    from trackforce.stages.report import report_run

    text = vehicle.read_text()
    out: dict[float, dict[str, float]] = {}
    with tempfile.TemporaryDirectory() as tmp:
        for f in factors:
            path = Path(tmp) / f"VEHICLE-{name}-x{f:g}.toml"
            atomic.write_text(path, scaled_vehicle_text(text, name, f))
            out[f] = {}
            for run in run_dirs:
                estimate_run(run, path)
                out[f][run.name] = float(report_run(run, figures=False)["r"])
            echo(f"{name} x{f:g}: " + ", ".join(f"{k} {v:.4f}" for k, v in out[f].items()))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description="R per run with one calibrated parameter scaled")
    ap.add_argument("vehicle", type=Path, help="VEHICLE.toml (calibrate's)")
    ap.add_argument("name", help="the parameter, e.g. c_p")
    ap.add_argument("factors", help="comma-separated factors, e.g. 0.8,1,1.25")
    ap.add_argument("runs", nargs="+", type=Path, help="run folders (copies: their estimate is overwritten)")
    a = ap.parse_args()
    scan(a.vehicle, a.name, tuple(float(x) for x in a.factors.split(",") if x), a.runs)


if __name__ == "__main__":
    main()
