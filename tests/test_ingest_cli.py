"""The `trackforce ingest` command: output on a terminal and off it, --quiet, warnings."""

from __future__ import annotations

import io
import json
from pathlib import Path

from typer.testing import CliRunner

from ingest.progress import ProgressReporter
from samples.simulate import Format, SimConfig, simulate_run
from trackforce.cli import app

runner = CliRunner()


def test_progress_bar_on_a_terminal_and_plain_lines_off_it() -> None:
    tty = io.StringIO()
    p = ProgressReporter("rec.tdms", stream=tty, tty=True, delay_s=0)
    for f in (0.1, 0.5, 1.0):
        p(f, "n samples")
    p.close()
    assert tty.getvalue().count("\r") == 3 and "100%" in tty.getvalue() and tty.getvalue().endswith("\n")
    plain = io.StringIO()
    p = ProgressReporter("rec.tdms", stream=plain, tty=False, delay_s=0)
    for i in range(101):
        p(i / 100)
    lines = plain.getvalue().splitlines()
    assert len(lines) == 11 and "\r" not in plain.getvalue() and lines[-1] == "rec.tdms: 100%"
    quiet_fast = io.StringIO()
    p = ProgressReporter("x", stream=quiet_fast, tty=False, delay_s=60)
    p(0.5)
    p(1.0)
    assert quiet_fast.getvalue() == ""  # a quick file shows nothing


def test_ingest_cli_quiet_multiple_files_and_warnings(tmp_path: Path) -> None:
    sims = []
    formats: tuple[Format, ...] = ("mcap", "tdms")
    for k, fmt in enumerate(formats):
        d = tmp_path / fmt
        simulate_run(d, SimConfig(length_km=0.1, seed=3 + k, format=fmt))
        sims.append(d)
    # the MCAP loses its summary: kept with --best-effort, with a warning on stderr
    mcap = sims[0] / "recording.mcap"
    mcap.write_bytes(mcap.read_bytes()[:-40])
    res = runner.invoke(
        app,
        [
            "ingest",
            str(mcap),
            "--map",
            str(sims[0] / "channels.toml"),
            "--out",
            str(tmp_path / "camp"),
            "--best-effort",
        ],
    )
    assert res.exit_code == 0, res.output
    assert "warning: recording.mcap: best effort: file truncated" in res.output
    assert "ingested recording.mcap" in res.output
    quiet = runner.invoke(
        app,
        [
            "ingest",
            str(sims[1] / "recording.tdms"),
            "--map",
            str(sims[1] / "channels.toml"),
            "--out",
            str(tmp_path / "camp"),
            "--quiet",
            "--run-id",
            "t1",
        ],
    )
    assert quiet.exit_code == 0 and quiet.output == ""
    meta = json.loads((tmp_path / "camp" / "runs" / "t1" / "run.json").read_text())
    assert meta["mcap"]["messages"]["/trackforce/recording"] > 0
    assert (tmp_path / "camp" / "runs" / "t1" / "recording.mcap").stat().st_size > 1000
