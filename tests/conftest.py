"""Shared fixtures: small synthetic runs made by the project's own simulator."""

from __future__ import annotations

import re
import subprocess
import sys
from collections.abc import Iterable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import cast

import pytest

from samples import writers
from samples.simulate import FORMATS, Format, SimConfig, simulate_run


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


def as_format(name: str) -> Format:
    """``name`` as one of the simulator's formats (a test's typo fails here, by name)."""
    assert name in FORMATS, f"{name!r} is not a simulator format ({', '.join(FORMATS)})"
    return cast(Format, name)


def simulate_formats(
    factory: pytest.TempPathFactory, formats: Iterable[str], seed: int, tag: str
) -> dict[str, Path]:
    """A 200 m run written in each of ``formats`` (same config otherwise): format -> folder."""
    out: dict[str, Path] = {}
    for fmt in formats:
        d = factory.mktemp(f"{tag}_{fmt}")
        simulate_run(d, SimConfig(length_km=0.2, seed=seed, format=as_format(fmt)))
        out[fmt] = d
    return out


_PROGRESS_LINE = re.compile(r"^\S.*: \d{1,3}%( \(.*\))?$")


def assert_cli_refuses(args: list[str], *words: str) -> None:
    """The CLI exits 2 with one line, no traceback, holding every one of ``words``."""
    from typer.testing import CliRunner

    from trackforce.cli import app

    res = CliRunner().invoke(app, args)
    assert res.exit_code == 2, res.output
    # a read that took over a second prints ingest's progress lines ("rec.csv: 100% (7566
    # samples)") before the refusal on a loaded machine: they are not the error's lines
    lines = [x for x in res.output.splitlines() if x.strip() and not _PROGRESS_LINE.match(x)]
    assert len(lines) == 1 and "Traceback" not in res.output, res.output
    for w in words:
        assert w in lines[0], lines[0]


@pytest.fixture(scope="session")
def campaign(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Two estimated 1 km runs (160 and 120 km/h) in one campaign, reported."""
    from typer.testing import CliRunner

    from trackforce.cli import app

    runs = []
    for rid, kmh, seed in (("a160", 160.0, 3), ("b120", 120.0, 4)):
        run = ingested_run(
            tmp_path_factory, SimConfig(speed_kmh=kmh, length_km=1.0, seed=seed, format="csv"), rid
        )
        for args in (["estimate", str(run), "--model", "halfcoach3"], ["report", str(run)]):
            res = CliRunner().invoke(app, args)
            assert res.exit_code == 0, res.output
        runs.append(run)
    camp = tmp_path_factory.mktemp("campaign") / "camp"
    (camp / "runs").mkdir(parents=True)
    for r in runs:
        r.rename(camp / "runs" / r.name)
    return camp


@contextmanager
def killed_when_ready(args: list[str], ready: str) -> Iterator[subprocess.Popen[str]]:
    """Run ``python ARGS`` from the repository; yield it once it printed the line ``ready``;
    kill -9 it on leaving the block, so that whatever it was doing is left as a killed
    process leaves it."""
    proc = subprocess.Popen(
        [sys.executable, *args], stdout=subprocess.PIPE, text=True, cwd=Path(__file__).parents[1]
    )
    try:
        assert proc.stdout is not None and proc.stdout.readline().strip() == ready
        yield proc
        proc.kill()
        proc.wait()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        if proc.stdout is not None:
            proc.stdout.close()


@contextmanager
def holder_killed_after(code: str) -> Iterator[subprocess.Popen[str]]:
    """Run ``code`` (Python that takes a lock, prints ``in`` and sleeps) in a child process;
    yield it once it printed ``in`` (it holds the lock); kill -9 it on leaving the block."""
    with killed_when_ready(["-c", code], "in") as proc:
        yield proc
