"""``view --live`` streams what ``estimate --streaming`` computes: by default
the held-back stream (the batch's zero-phase chain, 2 s late), with
``--lookahead 0`` the causal one; bin for bin the same estimate."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from trackforce.cli import app
from trackforce.stages.common import load_profile
from trackforce.stages.estimate import streaming_lookahead
from trackforce.stages.view import live_chunks, live_estimator, live_source


@pytest.mark.parametrize("lookahead", [None, 0.0], ids=["default-held-back", "causal"])
def test_live_replay_streams_the_estimate_that_estimate_streaming_writes(
    campaign: Path, tmp_path: Path, lookahead: float | None
) -> None:
    run = tmp_path / "camp" / "runs" / "a160"
    shutil.copytree(campaign / "runs" / "a160", run)
    src = live_source(run)
    est = live_estimator(src, streaming_lookahead(lookahead))
    chunks = list(live_chunks(src, est, 0.5))
    live_x = np.concatenate([c.estimate_chainage_m for c in chunks])
    live_v = np.concatenate([c.estimate_mm for c in chunks])
    live_ok = np.concatenate([c.valid for c in chunks])
    # the run was estimated (batch) with halfcoach3: the live replay streams that model
    args = ["estimate", str(run), "--model", "halfcoach3", "--streaming"]
    res = CliRunner().invoke(app, args + ([] if lookahead is None else ["--lookahead", f"{lookahead:g}"]))
    assert res.exit_code == 0, res.output
    p = load_profile(run)
    written = p.estimate_step["lookahead"]  # what estimate --streaming ran: held back 2 s, or causal
    assert written is None if lookahead == 0 else written["ahead_s"] == 2.0, written
    assert live_x.size == p.chainage_m.size and np.array_equal(live_x, p.chainage_m)
    assert np.array_equal(live_ok, p.valid) and live_ok.mean() > 0.5
    assert np.max(np.abs(live_v[live_ok] - p.estimate_mm[p.valid])) < 1e-9
    # the held-back stream sends whole blocks, the causal one every chunk
    sent = sum(c.estimate_mm.size > 0 for c in chunks)
    assert sent == len(chunks) if lookahead == 0 else 2 <= sent < len(chunks) / 2, (sent, len(chunks))


def test_view_lookahead_without_live_is_refused(campaign: Path, tmp_path: Path) -> None:
    from conftest import assert_cli_refuses

    run = campaign / "runs" / "a160"
    assert_cli_refuses(["view", str(run), "--save", str(tmp_path / "x.rrd"), "--lookahead", "2"], "--live")
