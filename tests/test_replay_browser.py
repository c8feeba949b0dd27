"""A real browser on `trackforce view --serve`: the command keeps serving (still
up after 10 s), and headless Chromium, untouched, draws lines in the profile
view of the web viewer it serves, where the same layout with no profile data
draws none; the "At the cursor" panel shows text on the first frame (it read
"(empty)" where the cursor opened before the first label), and the whole-run
plot draws the sections from its left edge (no cursor window) and dragging its
time cursor moves the cursor (the "At the cursor" label changes).  Skipped, with
the reason, where Chromium, node or playwright-core is missing (`make test`
installs them)."""

from __future__ import annotations

import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import pytest

CHROMIUM = Path("/usr/bin/chromium")
JS_DIR = Path(os.environ.get("TRACKFORCE_BROWSERJS_DIR", Path(sys.prefix) / "browserjs"))
CHECK = Path(__file__).with_name("replay_browser_check.mjs")
MEASURED, ESTIMATED = (40, 110, 220), (230, 90, 30)  # viz.replay.entities.SERIES
SPEED = (60, 160, 60)
# the profile view and the speed view in the blueprint's layout (fractions of the page), clear of
# the welcome screen's highlighted entry (top left) that a viewer shows before a recording arrives
PROFILE_REGION = [0.20, 0.12, 0.70, 0.45]
SPEED_REGION = [0.52, 0.70, 0.71, 0.79]
# the "At the cursor" panel's body (below its title): dark text where it has a label, a light
# grey "(empty)" where it has none
CURSOR_REGION = [0.735, 0.10, 0.99, 0.40]
TEXT = [[40, 40, 40], [0, 0, 0]]
# the left edge of the whole-run plot: the sections drawn there only when it shows the whole run
# (a cursor window, 150 m behind the cursor at the run's start, would be empty there)
WHOLE_RUN_LEFT = [0.02, 0.52, 0.20, 0.62]
# the whole-run plot's time cursor: found as the darkest pixel of a row of the plot near its left
# edge, grabbed by its handle at the plot's top and dragged to the middle of the run
DRAG = {"row": [0.01, 0.30, 0.57], "grab_y": 0.515, "to": [0.40, 0.56], "watch": CURSOR_REGION}

pytestmark = [
    pytest.mark.skipif(
        not CHROMIUM.exists(), reason="Debian chromium not installed (make test installs it as root)"
    ),
    pytest.mark.skipif(shutil.which("node") is None, reason="node not installed"),
    pytest.mark.skipif(
        not (JS_DIR / "node_modules" / "playwright-core").exists(),
        reason=f"npm playwright-core not installed in {JS_DIR} (make test installs it)",
    ),
]

EMPTY_SERVER = """
import signal, sys, time
from viz.replay import blueprint, send, sinks
live = sinks.serve(["empty"], blueprint.blueprint(), grpc_port=int(sys.argv[1]), web_port=int(sys.argv[2]))
import numpy as np
rec = live.streams["empty"]
send.send_document(rec, "# no profile")
x = 12000.0 + 0.25 * np.arange(8000)
send.style_line(rec, "speed_kmh")
send.send_scalars(rec, "speed_kmh", x, np.full(x.size, 160.0))  # a recording with the layout, no profile
live.flush()
print(live.web_url, flush=True)
signal.sigwait([signal.SIGTERM, signal.SIGINT])
"""


def _free_ports(n: int) -> list[int]:
    socks = [socket.socket() for _ in range(n)]
    for s in socks:
        s.bind(("127.0.0.1", 0))
    ports = [s.getsockname()[1] for s in socks]
    for s in socks:
        s.close()
    return ports


def _url_from(proc: subprocess.Popen[str], prefix: str, timeout_s: float = 60.0) -> str:
    t0 = time.monotonic()
    assert proc.stdout is not None
    while time.monotonic() - t0 < timeout_s:
        line = proc.stdout.readline()
        if not line:
            break
        for word in line.split():
            if word.startswith(prefix):
                return word
    raise AssertionError(f"no {prefix}... URL printed (exit code {proc.poll()})")


def test_served_web_viewer_draws_the_profile_untouched(campaign: Path, tmp_path: Path) -> None:
    run = campaign / "runs" / "a160"
    grpc, web, grpc0, web0 = _free_ports(4)
    exe = str(Path(sys.executable).with_name("trackforce"))
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    served = subprocess.Popen(
        [exe, "view", str(run), "--serve", "--grpc-port", str(grpc), "--web-port", str(web)],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        env=env,
    )
    empty = subprocess.Popen(
        [sys.executable, "-c", EMPTY_SERVER, str(grpc0), str(web0)],
        stdout=subprocess.PIPE,
        stderr=subprocess.DEVNULL,
        text=True,
        env=env,
    )
    t0 = time.monotonic()
    try:
        url = _url_from(served, "http://127.0.0.1:")
        url0 = _url_from(empty, "http://127.0.0.1:")
        time.sleep(max(0.0, 10.0 - (time.monotonic() - t0)))
        assert served.poll() is None, "trackforce view --serve stopped serving within 10 s"
        with urllib.request.urlopen(url, timeout=10) as page:
            assert page.status == 200
        shots = {"replay": tmp_path / "replay.png", "empty": tmp_path / "empty.png"}
        # ready: the speed view has its line (both recordings have one), i.e. the layout is drawn
        ready = {"region": SPEED_REGION, "colours": [list(SPEED)], "want": 150}
        cfg = {
            "pages": [
                {"name": "replay", "url": url, "out": str(shots["replay"]), "timeout_s": 120, "ready": ready},
                {"name": "empty", "url": url0, "out": str(shots["empty"]), "timeout_s": 120, "ready": ready},
            ],
            "region": PROFILE_REGION,
            "colours": [list(MEASURED), list(ESTIMATED)],
            "tolerance": 60,
            "width": 1100,
            "height": 700,
            "drag": DRAG,
            "checks": [
                {"name": "cursor_text", "region": CURSOR_REGION, "colours": TEXT, "tolerance": 60},
                {
                    "name": "whole_run_left",
                    "region": WHOLE_RUN_LEFT,
                    "colours": [list(MEASURED), list(ESTIMATED)],
                    "tolerance": 60,
                },
            ],
        }
        res = subprocess.run(
            ["node", str(CHECK), json.dumps(cfg)],
            capture_output=True,
            text=True,
            timeout=180,
            env=dict(env, TRACKFORCE_BROWSERJS_DIR=str(JS_DIR)),
        )
        assert res.returncode == 0, res.stderr[-2000:]
        got = {r["name"]: r for r in json.loads(res.stdout.strip().splitlines()[-1])}
        assert served.poll() is None, "stopped serving while the browser was reading"
    finally:
        for p in (served, empty):
            if p.poll() is None:
                p.send_signal(signal.SIGINT)
        out = served.communicate(timeout=30)[0]
        empty.communicate(timeout=30)
    keep = os.environ.get("TRACKFORCE_SCREENSHOT")
    if keep:
        shutil.copy(shots["replay"], keep)
    print(got)
    assert got["replay"]["ready"] and got["empty"]["ready"], got
    assert got["empty"]["pixels"] < 100, got
    assert got["replay"]["pixels"] >= 3000, got  # lines, not just axes
    assert got["replay"]["checks"]["cursor_text"] >= 1000, got  # a label, not "(empty)"
    assert got["empty"]["checks"]["cursor_text"] < 100, got
    assert got["replay"]["checks"]["whole_run_left"] >= 50, got
    # dragging the cursor along the whole-run plot moves it: the "At the cursor" label changes
    assert got["replay"]["drag"]["changed"] >= 500, got
    assert served.returncode == 0, out[-1000:]  # Ctrl-C stops it cleanly
    assert "stopped serving" in out
