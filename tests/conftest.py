"""Shared fixtures: small synthetic runs made by the project's own simulator."""

from __future__ import annotations

from pathlib import Path

import pytest

from samples import writers
from samples.simulate import SimConfig, simulate_run


@pytest.fixture(scope="session")
def sim_csv(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A 1.5 km, 160 km/h CSV run (recording.csv, channels.toml, reference.csv)."""
    out = tmp_path_factory.mktemp("sim_csv")
    simulate_run(out, SimConfig(speed_kmh=160.0, length_km=1.5, seed=7, format="csv"))
    return out


def ingested_run(factory: pytest.TempPathFactory, config: SimConfig, run_id: str) -> Path:
    """Simulate ``config`` (CSV) and ingest it through the CLI: CAMPAIGN/runs/<run_id>."""
    from typer.testing import CliRunner

    from trackforce.cli import app

    raw = factory.mktemp("raw")
    simulate_run(raw, config)
    camp = factory.mktemp("camp")
    args = [
        "ingest",
        str(raw / "recording.csv"),
        "--map",
        str(raw / "channels.toml"),
        "--out",
        str(camp),
        "--run-id",
        run_id,
        "--quiet",
    ]
    res = CliRunner().invoke(app, args)
    assert res.exit_code == 0, res.output
    return camp / "runs" / run_id


RAW_NAME = writers.RAW_NAME  # the simulator's file name per format


def simulate_formats(
    factory: pytest.TempPathFactory, formats: list[str], seed: int, tag: str
) -> dict[str, Path]:
    """A 200 m run written in each of ``formats`` (same config otherwise): format -> folder."""
    out = {}
    for fmt in formats:
        d = factory.mktemp(f"{tag}_{fmt}")
        simulate_run(d, SimConfig(length_km=0.2, seed=seed, format=fmt))
        out[fmt] = d
    return out


def assert_cli_refuses(args: list[str], *words: str) -> None:
    """The CLI exits 2 with one line, no traceback, holding every one of ``words``."""
    from typer.testing import CliRunner

    from trackforce.cli import app

    res = CliRunner().invoke(app, args)
    assert res.exit_code == 2, res.output
    lines = [x for x in res.output.splitlines() if x.strip()]
    assert len(lines) == 1 and "Traceback" not in res.output, res.output
    for w in words:
        assert w in lines[0], lines[0]
