"""Shared fixtures: small synthetic runs made by the project's own simulator."""

from __future__ import annotations

from pathlib import Path

import pytest

from samples.simulate import SimConfig, simulate_run


@pytest.fixture(scope="session")
def sim_csv(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A 1.5 km, 160 km/h CSV run (recording.csv, channels.toml, reference.csv)."""
    out = tmp_path_factory.mktemp("sim_csv")
    simulate_run(out, SimConfig(speed_kmh=160.0, length_km=1.5, seed=7, format="csv"))
    return out
