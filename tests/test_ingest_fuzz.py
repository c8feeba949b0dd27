"""Fuzz harness: seeded random cuts and bit flips of real files in every
format, through the whole ``trackforce ingest`` command.

Each damaged file must give either exit 0 with every row the file holds, or
exit 2 with one line; never exit 1, never a traceback, never a hang (a case
has ``CASE_TIMEOUT_S``).  "Every row": for CSV the data lines of the damaged
text; for MCAP the complete messages of the force topic that the ``mcap``
library's own stream reader finds; for TDMS and MDF4 no more rows than the
undamaged file and, when nothing was damaged, exactly as many.

The default run tries a few cases per format (a few seconds); the long mode
(``pytest -m slow tests/test_ingest_fuzz.py``, ``TRACKFORCE_FUZZ_CASES`` per
format, default 150) is for CI.
"""

from __future__ import annotations

import json
import os
import re
import signal
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import pytest

FORMATS = ["csv", "tdms", "mdf4", "mcap"]
CASE_TIMEOUT_S = 60
QUICK_CASES = 4
SLOW_CASES = int(os.environ.get("TRACKFORCE_FUZZ_CASES", "150"))


@pytest.fixture(scope="module")
def originals(tmp_path_factory: pytest.TempPathFactory) -> dict[str, tuple[bytes, str, int]]:
    """format -> (file bytes, channel map without its reference, rows of the force table)."""
    from conftest import RAW_NAME

    from samples.simulate import SimConfig, simulate_run

    out = {}
    for fmt in FORMATS:
        d = tmp_path_factory.mktemp(f"fuzz_{fmt}")
        res = simulate_run(d, SimConfig(length_km=0.05, seed=4, format=fmt, sample_rate_hz=200.0))
        text = "\n".join(
            ln for ln in (d / "channels.toml").read_text().splitlines() if not ln.startswith("file =")
        )
        out[fmt] = ((d / RAW_NAME[fmt]).read_bytes(), text, res.n_samples)
    return out


@contextmanager
def _deadline(seconds: int, what: str) -> Iterator[None]:
    def fire(_sig: int, _frame: object) -> None:
        raise TimeoutError(f"{what}: no answer within {seconds} s (a hang)")

    old = signal.signal(signal.SIGALRM, fire)
    signal.alarm(seconds)
    try:
        yield
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, old)


def damage(data: bytes, rng: np.random.Generator) -> tuple[bytes, str]:
    """A cut, some bit flips, or both, drawn from ``rng``; and what was done."""
    raw = bytearray(data)
    what = []
    kind = rng.integers(3)
    if kind in (1, 2):
        for _ in range(int(rng.integers(1, 9))):
            i = int(rng.integers(len(raw)))
            bit = int(rng.integers(8))
            raw[i] ^= 1 << bit
            what.append(f"flip {i}:{bit}")
    if kind in (0, 2):
        cut = int(rng.integers(1, len(raw)))
        raw = raw[:cut]
        what.append(f"cut {cut}")
    return bytes(raw), ", ".join(what)


def _csv_rows(text: bytes) -> int | None:
    """Data lines of a CSV text (None where quotes make line counting no oracle)."""
    if b'"' in text:
        return None
    lines = [ln for ln in re.split(rb"\r\n|\r|\n", text) if ln.strip()]
    return max(0, len(lines) - 1)


def _mcap_messages(path: Path, topic: str) -> int:
    from mcap.reader import make_reader

    n = 0
    try:
        with path.open("rb") as f:
            for _schema, channel, _msg in make_reader(f).iter_messages():
                n += channel.topic == topic
    except Exception:  # noqa: BLE001 - the oracle counts what it could read before the damage
        pass
    return n


def run_case(fmt: str, original: tuple[bytes, str, int], seed: int, tmp: Path) -> None:
    from conftest import RAW_NAME
    from typer.testing import CliRunner

    from trackforce.cli import app

    data, map_text, n_rows = original
    rng = np.random.default_rng([seed, FORMATS.index(fmt)])
    damaged, what = damage(data, rng)
    case = tmp / f"case{seed}"
    case.mkdir()
    raw = case / RAW_NAME[fmt]
    raw.write_bytes(damaged)
    (case / "map.toml").write_text(map_text)
    args = ["ingest", str(raw), "--map", str(case / "map.toml"), "--out", str(case / "camp"), "--quiet"]
    label = f"{fmt} seed {seed} ({what})"
    with _deadline(CASE_TIMEOUT_S, label):
        res = CliRunner().invoke(app, args)
    out = res.output
    assert "Traceback" not in out and res.exit_code in (0, 2), f"{label}: exit {res.exit_code}\n{out}"
    if res.exit_code == 2:
        lines = [x for x in out.splitlines() if x.strip()]
        assert len(lines) == 1, f"{label}: {len(lines)} lines\n{out}"
        return
    meta = json.loads((case / "camp" / "runs" / raw.stem / "run.json").read_text())
    rows = meta["tables"]["recording"]["rows"]
    if fmt == "csv":
        expected = _csv_rows(damaged)
        assert expected is None or rows == expected, f"{label}: {rows} rows, the file holds {expected}"
    elif fmt == "mcap":
        expected = _mcap_messages(raw, "/iws")
        assert rows >= expected, f"{label}: {rows} rows, the file holds {expected} complete messages"
    else:
        assert rows <= n_rows, f"{label}: {rows} rows from a file of {n_rows}"
    if damaged == data:
        assert rows == n_rows


@pytest.mark.parametrize("fmt", FORMATS)
def test_damaged_files_exit_0_with_every_row_or_2_with_one_line(
    fmt: str, originals: dict[str, tuple[bytes, str, int]], tmp_path: Path
) -> None:
    for seed in range(QUICK_CASES):
        run_case(fmt, originals[fmt], seed, tmp_path)


@pytest.mark.slow
@pytest.mark.parametrize("fmt", FORMATS)
def test_damaged_files_long_run(
    fmt: str, originals: dict[str, tuple[bytes, str, int]], tmp_path: Path
) -> None:
    for seed in range(QUICK_CASES, QUICK_CASES + SLOW_CASES):
        run_case(fmt, originals[fmt], seed, tmp_path)


def test_the_undamaged_files_ingest_whole(
    originals: dict[str, tuple[bytes, str, int]], tmp_path: Path
) -> None:
    """The harness's own check: with nothing damaged every format gives every row."""
    from conftest import RAW_NAME
    from typer.testing import CliRunner

    from trackforce.cli import app

    for fmt, (data, map_text, n_rows) in originals.items():
        d = tmp_path / fmt
        d.mkdir()
        (d / RAW_NAME[fmt]).write_bytes(data)
        (d / "map.toml").write_text(map_text)
        res = CliRunner().invoke(
            app,
            [
                "ingest",
                str(d / RAW_NAME[fmt]),
                "--map",
                str(d / "map.toml"),
                "--out",
                str(d / "c"),
                "--quiet",
            ],
        )
        assert res.exit_code == 0, res.output
        stem = Path(RAW_NAME[fmt]).stem
        assert (
            json.loads((d / "c" / "runs" / stem / "run.json").read_text())["tables"]["recording"]["rows"]
            == n_rows
        )
