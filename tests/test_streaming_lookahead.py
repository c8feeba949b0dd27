"""The held-back (look-ahead) stream (issue #11, "Streaming"): it equals the
batch estimate it runs on its windows within a stated tolerance, its output
does not depend on the chunking, no bin leaves before its look-ahead is in
and none is sent twice, across dropouts and a stop; the CLI option."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
from conftest import ingested_run  # noqa: E402
from typer.testing import CliRunner

from estimator.batch import estimate_profile
from estimator.lookahead import Lookahead, LookaheadEstimator
from estimator.metrics import compare
from estimator.models.coach10 import Coach10Params
from estimator.profile import EstimateConfig, Geometry
from estimator.streaming import ProfileChunk, cat_chunks
from samples.simulate import SimConfig
from schemas.errors import ConfigError
from schemas.tables import META_PROVENANCE, read_json_meta
from trackforce.cli import app
from trackforce.stages.common import PROFILE_FILE, RunInputs, load_inputs
from trackforce.stages.estimate import STREAMING_LOOKAHEAD_S, streaming_lookahead

LA = replace(Lookahead(), ahead_s=2.0)


@pytest.fixture(scope="module")
def world_b_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """World B (its ~8 Hz DAQ line, dropouts), 160 km/h, 2.5 km with a 20 s stop."""
    cfg = SimConfig(world="b", speed_kmh=160.0, length_km=2.5, seed=31, stop=True)
    return Path(ingested_run(tmp_path_factory, cfg, "b-la"))


@pytest.fixture(scope="module")
def world_b_run(world_b_dir: Path) -> RunInputs:
    return load_inputs(world_b_dir)[1]


def _held(x: RunInputs, cuts: np.ndarray, config: EstimateConfig, la: Lookahead = LA, geometry=None):
    """The held-back stream fed in chunks cut at ``cuts`` (sample indices):
    (estimator, chunks as returned, rearmost wheelset's distance when each was returned)."""
    geo = geometry or x.geometry
    st = LookaheadEstimator(Coach10Params(), geo, config, 1000.0, la)
    bounds = np.r_[0, cuts, x.time_ns.size]
    out: list[ProfileChunk] = []
    seen: list[float] = []
    rear = st.rear_offset_m
    for a, b in zip(bounds[:-1], bounds[1:], strict=True):
        v = None if x.speed_mps is None else x.speed_mps[a:b]
        out.append(st.push(x.time_ns[a:b], x.forces_n[:, a:b], x.distance_m[a:b], v))
        seen.append(float(np.nanmax(x.distance_m[:b])) + rear)
    out.append(st.finish())
    seen.append(np.inf)
    return st, out, seen


@pytest.fixture(scope="module")
def held_whole(world_b_run: RunInputs):
    """:func:`_held` of the whole record in one push, default config (shared: the chunking does
    not change the output, test_held_back_output_does_not_depend_on_the_chunking)."""
    return _held(world_b_run, np.zeros(0, np.int64), EstimateConfig())


def test_held_back_stream_equals_the_batch_estimate_within_its_tolerance(
    world_b_run: RunInputs, held_whole: tuple
) -> None:
    """Against the zero-phase batch estimate of the whole run: the same grid,
    the same masks on >= 99 % of the bins, no shift (lag 0), and the
    difference below 8 % of the batch's rms (R >= 0.995): what is left is the
    window's model start and its own look at the lines (docs/estimator.md)."""
    x = world_b_run
    cfg = EstimateConfig()
    batch = estimate_profile(
        x.time_ns, x.forces_n, x.distance_m, x.speed_mps, Coach10Params(), x.geometry, cfg
    )
    st, chunks, _ = held_whole
    held = st.assemble(chunks)
    np.testing.assert_allclose(held.chainage_m, batch.chainage_m, atol=1e-9)
    assert np.mean(held.valid == batch.valid) >= 0.99
    both = held.valid & batch.valid
    e, b = held.estimate_mm[both], batch.estimate_mm[both]
    rms_b = float(np.sqrt(np.mean(b**2)))
    assert float(np.sqrt(np.mean((e - b) ** 2))) < 0.08 * rms_b
    c = compare(np.where(batch.valid, batch.estimate_mm, np.nan), held.estimate_mm, cfg.step_m, max_lag_m=5.0)
    assert c.lag_m == 0.0 and c.r >= 0.995
    assert held.delay_m == 0.0
    assert any("filters restarted" in n for n in batch.notes)  # the run has its stop


def test_held_back_stream_without_lines_is_the_batch_within_2_percent(world_b_run: RunInputs) -> None:
    """Lines off (both), the rest of the chain the same: the difference is the
    window's start alone, below 2 % of the batch's rms."""
    x = world_b_run
    cfg = EstimateConfig(lines=False)
    batch = estimate_profile(
        x.time_ns, x.forces_n, x.distance_m, x.speed_mps, Coach10Params(), x.geometry, cfg
    )
    st, chunks, _ = _held(x, np.arange(1000, x.time_ns.size, 1000), cfg)
    held = st.assemble(chunks)
    both = held.valid & batch.valid
    assert np.mean(held.valid == batch.valid) >= 0.99
    e, b = held.estimate_mm[both], batch.estimate_mm[both]
    assert float(np.sqrt(np.mean((e - b) ** 2))) < 0.02 * float(np.sqrt(np.mean(b**2)))


def test_held_back_output_does_not_depend_on_the_chunking(
    world_b_dir: Path, world_b_run: RunInputs, held_whole: tuple
) -> None:
    """0.25 s chunks, random cuts (inside dropouts and the stop too) and the whole record at once:
    bin for bin the same estimate, masks, times and speeds."""
    x = world_b_run
    cfg = EstimateConfig()
    n = x.time_ns.size
    rng = np.random.default_rng(4)
    st, chunks, _ = held_whole  # the whole record at once
    ref, whole = cat_chunks(chunks), st.assemble(chunks)
    for cuts in (np.arange(250, n, 250), np.unique(rng.integers(1, n, 40))):
        st, chunks, _ = _held(x, cuts, cfg)
        got = cat_chunks(chunks)
        for name in ProfileChunk.__dataclass_fields__:
            np.testing.assert_array_equal(getattr(got, name), getattr(ref, name), err_msg=name)
    # the CLI's --streaming --lookahead (1 s chunks) writes the same estimate, and says how it waited
    res = CliRunner().invoke(
        app, ["estimate", str(world_b_dir), "--streaming", "--lookahead", str(LA.ahead_s)]
    )
    assert res.exit_code == 0, res.output
    table = pq.read_table(world_b_dir / PROFILE_FILE)
    np.testing.assert_array_equal(table.column("estimate_mm").to_numpy(), whole.estimate_mm)
    prov = read_json_meta(table.schema, META_PROVENANCE)[-1]["parameters"]
    assert prov["streaming"] and prov["lookahead"]["ahead_s"] == LA.ahead_s and prov["delay_m"] == 0.0
    assert any("measured look-ahead" in n for n in prov["notes"])


def test_no_bin_leaves_before_its_lookahead_and_none_twice(world_b_run: RunInputs) -> None:
    """Every bin a push returns lies at least ``ahead_m`` behind the rearmost
    wheelset at that moment (or was held through the stop), bins come in
    travel order, once each, without holes, and :attr:`waited` measures it."""
    x = world_b_run
    st, chunks, seen = _held(x, np.arange(100, x.time_ns.size, 100), EstimateConfig())
    slow = EstimateConfig().min_speed_mps  # below it a bin may be held through the stop
    for c, d_in in zip(chunks[:-1], seen[:-1], strict=True):
        if c.distance_m.size:
            late = c.distance_m > d_in - LA.ahead_m
            assert not (late & (c.speed_mps >= slow)).any()
    d = cat_chunks(chunks).distance_m
    np.testing.assert_allclose(np.diff(d), 0.25, atol=1e-9)
    min_m, mean_m, max_s, mean_s = st.waited
    assert mean_m >= LA.ahead_m
    assert max_s >= LA.lines_s - 1.0  # the start waits for the lines' first look
    assert mean_s >= LA.ahead_s


def test_held_back_decreasing_chainage_is_the_same_track(world_b_run: RunInputs, held_whole: tuple) -> None:
    """Run down the chainage: the same bins in the opposite chainage order (up: the run's own
    increasing geometry, whole record; down: another start, in 2000-sample chunks)."""
    x = world_b_run
    cfg = EstimateConfig()
    assert x.geometry.direction == "increasing"
    up = held_whole
    down = _held(x, np.arange(2000, x.time_ns.size, 2000), cfg, geometry=Geometry(5000.0, "decreasing"))
    pu, pd = up[0].assemble(up[1]), down[0].assemble(down[1])
    np.testing.assert_allclose(pd.estimate_mm[::-1], pu.estimate_mm, rtol=0, atol=1e-9)
    assert np.all(np.diff(pd.chainage_m) > 0)


def test_cli_lookahead_option() -> None:
    """``--lookahead 0`` is the causal stream, a number holds back that long,
    the default is STREAMING_LOOKAHEAD_S, a negative one is refused."""
    assert streaming_lookahead(0.0) is None
    got = streaming_lookahead(4.0)
    assert got is not None and got.ahead_s == 4.0 and got == replace(Lookahead(), ahead_s=4.0)
    default = streaming_lookahead(None)
    assert (default is None) == (STREAMING_LOOKAHEAD_S == 0)
    with pytest.raises(ConfigError):
        streaming_lookahead(-1.0)


def test_held_back_stream_not_waiting_for_the_lines_sends_early_and_the_same_after(
    world_b_run: RunInputs, held_whole: tuple
) -> None:
    """``wait_lines=False``: the first bins go out within ahead + block + 1 s of
    stream time (not after the lines' first 30 s), and every bin from the
    first block whose window ends after those 30 s on is the default's, bit for bit."""
    x = world_b_run
    la = replace(LA, wait_lines=False)
    cuts = np.arange(1000, x.time_ns.size, 1000)
    st, chunks, _ = _held(x, cuts, EstimateConfig(), la)
    first = next(i for i, c in enumerate(chunks) if c.distance_m.size)
    assert first + 1 <= la.ahead_s + la.block_s + 1  # chunk i holds the bins sent after (i + 1) s
    early, default = st.assemble(chunks), held_whole[0].assemble(held_whole[1])
    assert early.chainage_m[0] == default.chainage_m[0]  # no bin lost at the start
    n_lines = int(la.lines_s * 1000)
    j = -(-n_lines // int(la.block_s * 1000))  # the first block whose window ends after lines_s
    cut_d = float(np.nanmax(x.distance_m[: j * int(la.block_s * 1000) + 1])) + st.rear_offset_m
    d_e = x.geometry.sign * (early.chainage_m - x.geometry.start_chainage_m)
    d_d = x.geometry.sign * (default.chainage_m - x.geometry.start_chainage_m)
    ie, idf = d_e >= cut_d + 1.0, d_d >= cut_d + 1.0
    assert ie.sum() == idf.sum() > 0
    np.testing.assert_array_equal(early.valid[ie], default.valid[idf])
    np.testing.assert_array_equal(early.estimate_mm[ie], default.estimate_mm[idf])
