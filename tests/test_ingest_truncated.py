"""Files a DAQ left cut short: ``ingest`` refuses them (exit 2, naming the file and
what was lost), ``ingest --best-effort`` keeps the complete records before the cut
and says how much was lost (group, channels, records, seconds) with exit 0.

MDF4: a logger (``samples.mdf4_logger``, the description first and the records
appended) killed with kill -9 mid-write, the same file finalised and then cut,
and asammdf's own layout (data first, description last) cut, which holds nothing
readable.  TDMS: one segment (channels one after the other), cut inside it."""

from __future__ import annotations

import json
import shutil
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
from test_ingest_fuzz import tdms_layout
from typer.testing import CliRunner

from samples.mdf4_logger import _records
from samples.simulate import SimConfig, synthesise_run
from trackforce.cli import app

ROOT = Path(__file__).parents[1]
LOGGER = SimConfig(speed_kmh=160.0, length_km=1.0, seed=3, format="mdf4")


def _ingest(raw: Path, out: Path, *extra: str) -> tuple[int, str, Path | None]:
    res = CliRunner().invoke(
        app,
        ["ingest", str(raw), "--map", str(raw.parent / "channels.toml"), "--out", str(out)]
        + ["--run-id", "cut", "--quiet", "--allow-no-overlap", *extra],
    )
    run = out / "runs" / "cut"
    return res.exit_code, res.output, run if run.exists() else None


def _refused_then_recovered(raw: Path, tmp: Path, *words: str) -> tuple[Path, list[str]]:
    code, output, run = _ingest(raw, tmp / "strict")
    lines = [x for x in output.splitlines() if x.strip()]
    assert code == 2 and run is None and len(lines) == 1, output
    assert raw.name in lines[0] and "--best-effort" in lines[0], lines[0]
    code, output, run = _ingest(raw, tmp / "camp", "--best-effort")
    assert code == 0 and run is not None, output
    warnings = json.loads((run / "run.json").read_text())["warnings"]
    for w in words:
        assert any(w in x for x in warnings) and w in output, (w, warnings)
    return run, warnings


@pytest.fixture(scope="module")
def logged(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A whole logger file, closed (finalised)."""
    out = tmp_path_factory.mktemp("logger") / "whole"
    subprocess.run([sys.executable, "-m", "samples.mdf4_logger", str(out)], check=True, cwd=ROOT)
    return out


def test_a_logger_killed_mid_write_keeps_every_record_before_the_kill(tmp_path: Path) -> None:
    folder = tmp_path / "killed"
    proc = subprocess.Popen(
        [sys.executable, "-m", "samples.mdf4_logger", str(folder), "--pause-after-s", "8"],
        stdout=subprocess.PIPE,
        text=True,
        cwd=ROOT,
    )
    try:
        assert proc.stdout is not None and proc.stdout.readline().strip() == "paused at 8 s"
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        if proc.stdout is not None:
            proc.stdout.close()
    raw = folder / "recording.mf4"
    assert raw.read_bytes()[:8] == b"UnFinMF "
    run, _w = _refused_then_recovered(
        raw, tmp_path, "unfinalised file", "channel group 'IWS' 8000 records read (to 7.999 s)"
    )
    data = synthesise_run(LOGGER)
    got = pq.read_table(run / "recording.parquet").column("Q_fR").to_numpy()
    assert got.size == 8000  # every IWS record before t = 8 s; the half record after it dropped
    np.testing.assert_array_equal(
        got, data.forces_kn["Q_fR"][:8000].astype(np.float32).astype(np.float64) * 1e3
    )


def test_a_closed_logger_file_cut_short_keeps_the_whole_records_before_the_cut(
    logged: Path, tmp_path: Path
) -> None:
    folder = tmp_path / "cut"
    shutil.copytree(logged, folder)
    raw = folder / "recording.mf4"
    whole = raw.read_bytes()
    cut = len(whole) // 2
    raw.write_bytes(whole[:cut])
    # the oracle: the logger's own records, in file order, after its description and DT header
    records = _records(synthesise_run(LOGGER))
    start = len(whole) - sum(len(r) for _t, r in records)
    ends = start + np.cumsum([len(r) for _t, r in records])
    iws = sum(1 for (_t, r), e in zip(records, ends, strict=True) if e <= cut and r[0] == 1)
    run, _w = _refused_then_recovered(
        raw, tmp_path, f"channel group 'IWS' {iws} records read", f"{21862 - iws} of its 21862 lost"
    )
    assert pq.read_table(run / "recording.parquet").num_rows == iws


def test_an_asammdf_file_cut_short_has_nothing_readable_and_says_why(tmp_path: Path) -> None:
    res = CliRunner().invoke(
        app, ["simulate", str(tmp_path / "sim"), "--format", "mdf4", "--length-km", "0.5", "--seed", "5"]
    )
    assert res.exit_code == 0, res.output
    raw = tmp_path / "sim" / "recording.mf4"
    raw.write_bytes(raw.read_bytes()[: raw.stat().st_size * 6 // 10])
    code, output, run = _ingest(raw, tmp_path / "camp", "--best-effort")
    assert code == 2 and run is None, output
    assert "channel descriptions" in output and "nothing in it can be read" in output, output


def test_a_single_segment_tdms_cut_short_keeps_what_every_remaining_channel_has(tmp_path: Path) -> None:
    res = CliRunner().invoke(
        app, ["simulate", str(tmp_path / "sim"), "--format", "tdms", "--length-km", "1", "--seed", "3"]
    )
    assert res.exit_code == 0, res.output
    raw = tmp_path / "sim" / "recording.tdms"
    whole = raw.read_bytes()
    layout = tdms_layout(whole, "IWS")  # Time, QFR, QFL, QRR, QRL, V, PULSES, TEMP
    v_start, v_end, n = layout.blocks[5]
    cut = (v_start + v_end) // 2 + 1  # inside V: PULSES, TEMP and the GPS group after it lost
    raw.write_bytes(whole[:cut])
    kept = layout.rows_before(cut)
    assert 0 < kept < n
    run, _w = _refused_then_recovered(
        raw,
        tmp_path,
        f"group 'IWS' kept {kept} samples per channel ({kept / 1000:.3f} s) of the {n}",
        "lost entirely: PULSES, TEMP",
        "group 'GPS' has no sample before the cut",
        "channel 'tacho' (column 'PULSES') left out",
    )
    table = pq.read_table(run / "recording.parquet")
    assert table.num_rows == kept and "tacho" not in table.column_names and "speed" in table.column_names
    assert not (run / "gnss.parquet").exists()
    # the run is usable: odometry from the speed
    res = CliRunner().invoke(app, ["estimate", str(run), "--model", "halfcoach3"])
    assert res.exit_code == 0, res.output


def test_a_cut_that_takes_a_wheel_force_is_refused_even_with_best_effort(tmp_path: Path) -> None:
    res = CliRunner().invoke(
        app, ["simulate", str(tmp_path / "sim"), "--format", "tdms", "--length-km", "0.5", "--seed", "4"]
    )
    assert res.exit_code == 0, res.output
    raw = tmp_path / "sim" / "recording.tdms"
    whole = raw.read_bytes()
    qfr_start, qfr_end, _n = tdms_layout(whole, "IWS").blocks[1]
    raw.write_bytes(whole[: (qfr_start + qfr_end) // 2])
    code, output, run = _ingest(raw, tmp_path / "camp", "--best-effort")
    assert code == 2 and run is None, output
    assert "'Q_fL'" in output and "no sample before the cut" in output, output
