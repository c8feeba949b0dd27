"""The benchmarks time and measure ``estimate --streaming`` as the command runs
it by default (the held-back stream), and the causal one beside it."""

from __future__ import annotations

import shutil
from pathlib import Path

from trackforce.stages.common import load_profile
from trackforce.stages.estimate import STREAMING_LOOKAHEAD_S


def _stream_of(run: Path) -> tuple[bool, float | None]:
    """(streamed?, the look-ahead [s] it was held back by, None: causal) of RUN/profile.parquet."""
    step = load_profile(run).estimate_step
    la = step.get("lookahead")
    return bool(step.get("streaming")), None if la is None else float(la["ahead_s"])


def _run(campaign: Path, tmp_path: Path) -> Path:
    run = tmp_path / "camp" / "runs" / "a160"
    shutil.copytree(campaign / "runs" / "a160", run)
    return run


def test_bench_memory_measures_the_default_held_back_stream_and_the_causal_one(
    campaign: Path, tmp_path: Path
) -> None:
    from bench.bench_memory import ESTIMATE, child

    run = _run(campaign, tmp_path)
    for mode, expected in (
        ("streaming", (True, STREAMING_LOOKAHEAD_S)),
        ("causal", (True, None)),
        ("batch", (False, None)),
    ):
        res = child(ESTIMATE, str(run), mode)
        assert res["rss_mb"] > 0
        assert _stream_of(run) == expected, mode


def test_bench_estimator_times_the_default_held_back_stream_first(campaign: Path, tmp_path: Path) -> None:
    from bench.bench_estimator import STREAMS, time_stream

    run = _run(campaign, tmp_path)
    assert [s for _, s in STREAMS] == [None, 0.0]  # the command's default, then causal
    for (_, seconds), expected in zip(STREAMS, [STREAMING_LOOKAHEAD_S, None], strict=True):
        wall, cpu = time_stream(run, "halfcoach3", seconds)
        assert wall > 0 and cpu > 0
        assert _stream_of(run) == (True, expected)
