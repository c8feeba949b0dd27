"""``view --live`` before the held-back stream's first estimate (its line detector
fills on the first 30 s): every chunk already carries the vehicle's speed, its
chainage and the forces, and a status that says when the estimate starts; the
estimate arrives when the status said, and the status goes."""

from __future__ import annotations

import dataclasses
import re
from pathlib import Path

import numpy as np
import pytest
from conftest import ingested_run

from samples.simulate import SimConfig
from trackforce.stages.estimate import streaming_lookahead
from trackforce.stages.view import live_chunks, live_estimator, live_source
from viz.replay.live import live_position_text

KMH = 160.0


@pytest.fixture(scope="module")
def long_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A 1.6 km run at 160 km/h (36 s): longer than the line detector's 30 s."""
    return ingested_run(tmp_path_factory, SimConfig(speed_kmh=KMH, length_km=1.6, seed=5, format="csv"), "l")


def test_live_replay_shows_speed_chainage_and_when_the_estimate_starts_before_it_does(long_run: Path) -> None:
    src = live_source(long_run)
    est = live_estimator(src, streaming_lookahead(None))
    chunks = list(live_chunks(src, est, 0.5))
    first = next(i for i, c in enumerate(chunks) if c.estimate_mm.size)
    lines_s = est.lookahead.lines_s  # type: ignore[union-attr]
    # the estimate arrives when the status says: once the first 30 s are in (within a block)
    at_s = chunks[first].available_ns / 1e9
    assert lines_s - 0.01 <= at_s <= lines_s + est.lookahead.block_s + 0.5, at_s  # type: ignore[union-attr]
    before, after = chunks[:first], chunks[first:]
    assert len(before) >= 55
    to_go = []
    for c in before:
        assert c.status.startswith("the estimate starts after 30 s: the ~8 Hz line detector is filling ("), (
            c.status
        )
        to_go.append(float(c.status.split("(")[1].split(" s to go")[0]))
        ok = np.isfinite(c.speed_kmh)
        assert ok.sum() >= 40 and np.all(np.abs(c.speed_kmh[ok] - KMH) < 0.05 * KMH), c.speed_kmh
        assert np.all(np.diff(c.speed_chainage_m) > 0) and c.forces.sum_n.size >= 40
        text = live_position_text(c)
        shown = float(re.search(r"· (\d+) km/h", text).group(1))  # type: ignore[union-attr]
        assert "(the vehicle)" in text and "no estimate yet: the estimate starts" in text, text
        assert abs(shown - KMH) < 0.05 * KMH, text
    assert to_go == sorted(to_go, reverse=True) and to_go[0] > 29 and to_go[-1] < 1.0
    # the vehicle's chainage moves with it from the first chunk: 160 km/h for 0.5 s = 22.2 m a chunk
    moved = np.diff([c.vehicle_chainage_m for c in before])
    assert np.all(np.abs(moved - KMH / 3.6 * 0.5) < 1.0), moved
    assert all(c.status == "" and "estimate up to" in live_position_text(c) for c in after)


def test_live_speed_without_a_speed_channel_is_the_travelled_distance_over_time(long_run: Path) -> None:
    src = live_source(long_run)
    src = dataclasses.replace(src, inputs=dataclasses.replace(src.inputs, speed_mps=None))
    est = live_estimator(src, streaming_lookahead(0.0))  # causal: the estimate from the first chunk
    chunks = list(live_chunks(src, est, 0.5))[:20]
    assert all(c.speed_kmh.size == 1 and abs(float(c.speed_kmh[0]) - KMH) < 0.05 * KMH for c in chunks[1:])
    assert all(c.status == "" for c in chunks if c.estimate_mm.size)
