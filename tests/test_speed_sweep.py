"""samples.speed_sweep's plan: the sweep on one track, the calibration runs on
cal160's track, no seed shared with samples.accuracy's campaigns, and its table."""

from __future__ import annotations

import pytest

from samples.accuracy import SEED_BASE, WORLD_SEED, plan
from samples.speed_sweep import CAL_KMH, SWEEP_KMH, calibration_runs, markdown, sweep_runs


@pytest.mark.parametrize("world", ["a", "b"])
@pytest.mark.parametrize("seeds", ["dev", "dev2"])
def test_sweep_runs_one_track_and_calibration_runs_cal160s(world: str, seeds: str) -> None:
    sweep = sweep_runs(world, seeds, quick=True)
    assert [r.speed_kmh for r in sweep] == list(SWEEP_KMH)
    assert len({r.track_seed for r in sweep}) == 1 and len({r.seed for r in sweep}) == len(sweep)
    assert all(r.length_km == 5.0 and r.world == world for r in sweep)
    cals = calibration_runs(world, seeds, quick=True)
    cal160 = plan(world, seeds, quick=True)[0]
    assert set(cals) == set(CAL_KMH) and cals[160.0] == cal160
    for v, r in cals.items():  # the same track as cal160, each its own DAQ errors
        assert r.speed_kmh == v and (r.track_seed or r.seed) == cal160.seed
        assert r.length_km == cal160.length_km
    # no seed of any world's campaign (the held-out world C's included) is reused
    taken = {
        r.seed for w in WORLD_SEED for s in SEED_BASE for r in plan(w, s, quick=True, extra_kmh=(80.0, 90.0))
    }
    ours = {r.seed for r in sweep} | {r.seed for r in cals.values() if r != cal160}
    assert not ours & taken


def test_markdown_marks_in_sample_and_takes_the_worst_out_of_sample() -> None:
    def row(run: str, kmh: float, r: float, cal: float = 160.0) -> dict:
        return {
            "world": "a",
            "seeds": "dev",
            "cal_kmh": cal,
            "run": run,
            "run_kmh": kmh,
            "in_sample": run == f"cal{cal:g}",
            "r": r,
        }

    res = {
        "rows": [
            row("s60", 60, 0.95),
            row("s250", 250, 0.97),
            row("cal160", 160, 0.90),
            row("v100", 100, 0.96),
        ]
    }
    text = markdown([res])
    assert "| s60 | 60 | 0.9500 |" in text and "0.9000 (in)" in text
    assert "| worst, sweep | | 0.9500 (s60) |" in text
    assert "| worst, the five bar runs | | 0.9600 (v100) |" in text  # cal160 is in sample here
    assert text.index("| s60 |") < text.index("| s250 |") < text.index("| cal160 |") < text.index("| v100 |")
