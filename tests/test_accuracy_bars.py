"""Issue #11's bars, on a short version of docs/accuracy.md's campaign: the
three simulator families (world C, held out, included: it is measured here,
never tuned on), the default model calibrated on each world's one 160 km/h
run, every other run estimated with those parameters, every bar held as the
issue states it (docs/accuracy.md gives the measured numbers; the closest, world
B at 200 km/h, is 0.9769 against 0.975).  Slow (~5 min on 2 cores):
`make test-slow`, run by CI."""

from __future__ import annotations

from pathlib import Path

import pytest

from estimator.models import DEFAULT_MODEL
from samples.accuracy import BAR, get_r, run_campaign

pytestmark = pytest.mark.slow

WORLDS = ("a", "b", "c")


def test_default_model_calibrated_on_one_run_holds_the_bars(tmp_path: Path) -> None:
    result = run_campaign(
        tmp_path, quick=True, echo=lambda s: None, worlds=WORLDS, models=(DEFAULT_MODEL,), extras=False
    )
    misses = []
    for world in WORLDS:
        assert get_r(result, world, "seed", DEFAULT_MODEL, "cal160") is not None
        for run, bar in BAR.items():
            r = get_r(result, world, "calibrated", DEFAULT_MODEL, run)
            assert r is not None
            if bar is not None and r < bar:
                misses.append(f"world {world} {run}: R {r:.4f} < the issue's bar {bar}")
    assert not misses, misses
