"""The demo, end to end, as a user runs it: the bundled sample campaign through
every stage, a metrics table printed, replays that Rerun's own verifier accepts."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

from typer.testing import CliRunner

from trackforce.cli import app


def test_demo_end_to_end(tmp_path: Path) -> None:
    out = tmp_path / "demo"
    result = CliRunner().invoke(app, ["demo", "--out", str(out)])
    assert result.exit_code == 0, result.output
    runs = sorted(p for p in (out / "runs").iterdir() if p.is_dir())
    assert len(runs) >= 3
    table = result.output.splitlines()
    header = next(line for line in table if line.startswith("run "))
    assert "R" in header.split() and "RMSE" in header
    # two tables: the paper's model in seed mode, then the calibrated default model
    assert "seed mode" in result.output and "calibrated on" in result.output
    assert (out / "VEHICLE.toml").is_file()
    for run in runs:
        metrics = json.loads((run / "metrics.json").read_text())
        assert run.name in result.output
        assert metrics["params_source"] == "VEHICLE.toml"
        # self-calibration on one run must carry over to the runs at other speeds
        assert 0.9 < metrics["r"] <= 1.0, (run.name, metrics["r"])
        rrd = run / "replay.rrd"
        assert rrd.stat().st_size > 0
        assert (run / "report.html").is_file()
    assert (out / "report.html").is_file()
    assert sorted(p.name for p in (out / "dataset").iterdir()) == [
        "dataset.json",
        "defects",
        "profiles",
        "runs",
        "sections",
        "unassessed",
    ]
    rerun = shutil.which("rerun") or str(Path(sys.executable).with_name("rerun"))
    verify = subprocess.run(
        [rerun, "rrd", "verify", *[str(r / "replay.rrd") for r in runs]], capture_output=True, text=True
    )
    assert verify.returncode == 0, verify.stderr + verify.stdout
