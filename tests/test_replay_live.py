"""`trackforce view RUN --live --connect URL` against a real Rerun server
(`rerun --save`, a separate process), read back from what it received: the
estimate arrives chunk by chunk, each point logged when it became known, at
least the streaming estimator's known delay behind the vehicle; the "At the
cursor" panel says where the vehicle is and how far behind the estimate is."""

from __future__ import annotations

import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from viz.replay.sinks import rerun_cli


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def test_live_replay_reaches_a_real_server_with_the_estimate_behind_the_vehicle(
    campaign: Path, tmp_path: Path
) -> None:
    from rerun.chunk import RrdReader

    run = campaign / "runs" / "a160"
    port = _free_port()
    got = tmp_path / "received.rrd"
    server = subprocess.Popen(
        [rerun_cli(), "--port", str(port), "--bind", "127.0.0.1", "--save", str(got)],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    try:
        time.sleep(1.5)
        exe = str(Path(sys.executable).with_name("trackforce"))
        t0 = time.monotonic()
        res = subprocess.run(
            [
                exe,
                "view",
                str(run),
                "--live",
                "--speed",
                "10",
                "--lookahead",  # the causal stream: every chunk sends, its known delay is checked below
                "0",
                "--connect",
                f"rerun+http://127.0.0.1:{port}/proxy",
            ],
            capture_output=True,
            text=True,
            timeout=120,
        )
        took = time.monotonic() - t0
        assert res.returncode == 0, res.stderr[-2000:]
        assert "behind the vehicle" in res.stdout
    finally:
        server.send_signal(signal.SIGINT)
        server.wait(timeout=30)
    span_s = 22.5  # the 1 km run at 160 km/h
    assert took >= span_s / 10 * 0.9  # paced at 10x real time, not dumped at once
    est_x, est_t, force_x, force_t, chunks = [], [], [], [], 0
    labels: list[str] = []
    for c in RrdReader(got).stream():
        if c.is_static:
            continue
        b = c.to_record_batch()
        if c.entity_path == "/profile/estimated":
            chunks += 1
            est_x.append(b.column("chainage_mm").to_numpy())
            est_t.append(b.column("time").cast("int64").to_numpy())
        elif c.entity_path == "/position":  # the "At the cursor" panel follows the vehicle
            labels += [t[0] for t in b.column("TextDocument:text").to_pylist()]
        elif c.entity_path == "/force_sum":
            force_x.append(b.column("chainage_mm").to_numpy())
            force_t.append(b.column("time").cast("int64").to_numpy())
    assert chunks > 10  # chunk by chunk, not one piece
    assert len(labels) >= chunks and all(t.startswith("### km ") and "(the vehicle)" in t for t in labels)
    assert sum("m behind the vehicle" in t for t in labels) >= chunks - 1
    ex, et = np.concatenate(est_x) / 1000.0, np.concatenate(est_t)
    fx, ft = np.concatenate(force_x) / 1000.0, np.concatenate(force_t)
    order = np.argsort(ft)
    vehicle_at = np.interp(et, ft[order], fx[order])  # where the vehicle was when each point became known
    import pyarrow.parquet as pq

    rows = pq.read_metadata(run / "profile.parquet").num_rows
    assert abs(ex.size - rows) <= 0.02 * rows
    from estimator.profile import EstimateConfig, causal_delay_m

    delay = causal_delay_m(EstimateConfig())
    behind = vehicle_at - ex
    assert np.median(behind) >= delay
    assert np.percentile(behind, 1) >= -1.0  # never ahead of the vehicle (1 m: force decimation spacing)
