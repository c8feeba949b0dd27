"""Fuzz harness: seeded random cuts and bit flips of real files in every
format, through the whole ``trackforce ingest`` command.

Each damaged file must give either exit 0 with every row the file holds, or
exit 2 with one line; never exit 1, never a traceback, never a hang (a case
has ``CASE_TIMEOUT_S``).  "Every row": for CSV the data lines of the damaged
text; for MCAP the complete messages of the force topic that the ``mcap``
library's own stream reader finds; for TDMS and MDF4 an oracle of their own
from the undamaged file's byte layout (:func:`tdms_layout`, parsed here from
the bytes; :func:`mdf4_layout`, the data blocks' places and record counts):
a cut at byte k keeps at most the rows wholly before k (TDMS: the samples
every channel of the group has before k, exactly that many), and bit flips
that hit only sample bytes change no row count (exactly every row); both for
the force table and for the GNSS table.

The default run tries a few cases per format (a few seconds); the long mode
(``pytest -m slow tests/test_ingest_fuzz.py``, ``TRACKFORCE_FUZZ_CASES`` per
format, default 150) is for CI.
"""

from __future__ import annotations

import json
import os
import re
import signal
import struct
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import pytest

if TYPE_CHECKING:
    from samples.simulate import Format

FORMATS: list[Format] = ["csv", "tdms", "mdf4", "mcap"]
CASE_TIMEOUT_S = 60
QUICK_CASES = 4
SLOW_CASES = int(os.environ.get("TRACKFORCE_FUZZ_CASES", "150"))


@pytest.fixture(scope="module")
def originals(tmp_path_factory: pytest.TempPathFactory) -> dict[str, tuple]:
    """format -> (file bytes, channel map without its reference, rows of the force
    table, the force table's and the GNSS table's :class:`Layout` for TDMS and
    MDF4, else None)."""
    from conftest import RAW_NAME

    from samples.simulate import SimConfig, simulate_run

    out: dict[str, tuple] = {}
    for fmt in FORMATS:
        d = tmp_path_factory.mktemp(f"fuzz_{fmt}")
        res = simulate_run(d, SimConfig(length_km=0.05, seed=4, format=fmt, sample_rate_hz=200.0))
        text = "\n".join(
            ln for ln in (d / "channels.toml").read_text().splitlines() if not ln.startswith("file =")
        )
        raw = d / RAW_NAME[fmt]
        data = raw.read_bytes()
        layout = gnss = None
        if fmt == "tdms":
            layout, gnss = tdms_layout(data, "IWS"), tdms_layout(data, "GPS")
        elif fmt == "mdf4":
            layout, gnss = mdf4_layout(data, raw, "IWS"), mdf4_layout(data, raw, "GPS")
        assert layout is None or layout.rows == res.n_samples
        out[fmt] = (data, text, res.n_samples, layout, gnss)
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


def _csv_rows(text: bytes, best_effort: bool = False) -> int | None:
    """Data lines of a CSV text (None where quotes make line counting no oracle);
    ``best_effort``: without a last line cut short (no line end, fewer fields than
    the header), which best effort leaves out."""
    if b'"' in text:
        return None
    lines = [ln for ln in re.split(rb"\r\n|\r|\n", text) if ln.strip()]
    cut_short = (
        best_effort
        and len(lines) > 1
        and not text.endswith((b"\n", b"\r"))
        and lines[-1].count(b",") < lines[0].count(b",")
    )
    return max(0, len(lines) - 1 - cut_short)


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


# TDMS property / raw data types -> bytes (the NI TDMS file format, "tdsDataType")
_TDMS_SIZE = {
    1: 1,
    2: 2,
    3: 4,
    4: 8,
    5: 1,
    6: 2,
    7: 4,
    8: 8,
    9: 4,
    10: 8,
    0x19: 4,
    0x1A: 8,
    0x21: 1,
    0x44: 16,
}


@dataclass(frozen=True)
class Layout:
    """Where the force table's rows are in a file: ``blocks`` of
    ``(start, end, rows)`` (TDMS: one per channel of the force group, the
    rows whole in ``start..end`` being ``(k - start) // itemsize``; MDF4: one
    per data block, whole or not at all), and the byte ranges that hold only
    sample values (a flip there changes values, not row counts)."""

    rows: int
    itemsizes: tuple[int, ...]  # per block; 0: the block's rows are whole or absent (compressed)
    blocks: tuple[tuple[int, int, int], ...]
    samples: tuple[tuple[int, int], ...]

    def rows_before(self, k: int) -> int:
        """The most rows of the force table a file cut at byte ``k`` can hold."""
        if not self.itemsizes[0]:  # MDF4: whole data blocks before k, summed
            return sum(rows for start, end, rows in self.blocks if end <= k)
        # TDMS, one segment, channels one after another: the rows every channel that has
        # any holds (the ones the cut left empty are lost, said so)
        held = [
            max(0, min(rows, (k - start) // size))
            for (start, _e, rows), size in zip(self.blocks, self.itemsizes, strict=True)
        ]
        return min((n for n in held if n > 0), default=0)

    def only_samples(self, offsets: list[int]) -> bool:
        return all(any(a <= i < b for a, b in self.samples) for i in offsets)


def tdms_layout(data: bytes, group: str) -> Layout:
    """The force group's channels in a one-segment, non-interleaved TDMS file,
    parsed from its bytes (lead-in, then the metadata's objects in order)."""
    assert data[:4] == b"TDSm"
    toc, _version, next_off, raw_off = struct.unpack_from("<IIQQ", data, 4)
    assert not toc & (1 << 5) and 28 + next_off == len(data), "one non-interleaved segment"
    pos = 28
    (n_objects,) = struct.unpack_from("<I", data, pos)
    pos += 4

    def string() -> str:
        nonlocal pos
        (n,) = struct.unpack_from("<I", data, pos)
        pos += 4 + n
        return data[pos - n : pos].decode()

    at = 28 + raw_off
    blocks, sizes = [], []
    for _ in range(n_objects):
        path = string()
        (index,) = struct.unpack_from("<I", data, pos)
        pos += 4
        if index not in (0, 0xFFFFFFFF):
            dtype, _dim, count = struct.unpack_from("<IIQ", data, pos)
            pos += 16
            size = _TDMS_SIZE[dtype]
            if path.startswith(f"/'{group}'/"):
                blocks.append((at, at + count * size, count))
                sizes.append(size)
            at += count * size
        (n_props,) = struct.unpack_from("<I", data, pos)
        pos += 4
        for _ in range(n_props):
            string()
            (ptype,) = struct.unpack_from("<I", data, pos)
            pos += 4
            if ptype == 0x20:
                string()
            else:
                pos += _TDMS_SIZE[ptype]
    assert at == len(data)
    ranges = tuple((a, b) for a, b, _ in blocks)
    return Layout(min(r for *_, r in blocks), tuple(sizes), tuple(blocks), ranges)


def mdf4_layout(data: bytes, path: Path, group: str) -> Layout:
    """The force group's data blocks in an MDF4 file: their places from
    asammdf on the undamaged file, their lengths from the block headers in
    the bytes, their rows from the original (inflated) size / record size."""
    from asammdf import MDF
    from asammdf.blocks.v4_blocks import ChannelGroup as ChannelGroup4

    m = MDF(path)
    try:
        (g,) = [g for g in m.groups if getattr(g.channel_group, "acq_name", None) == group]
        cg, dg = g.channel_group, g.data_group
        assert isinstance(cg, ChannelGroup4), type(cg)  # the simulator writes MDF 4
        record = dg.record_id_len + cg.samples_byte_nr + cg.invalidation_bytes_nr
        infos = list(g.get_data_blocks()) if hasattr(g, "get_data_blocks") else list(g.data_blocks)
        total = int(cg.cycles_nr)
    finally:
        m.close()
    blocks, samples = [], []
    for b in infos:  # asammdf gives the payload's address: the block header is before it
        assert b.original_size is not None, b  # known for every MDF 4 data block
        head = b.address - 48 if data[b.address - 48 : b.address - 44] == b"##DZ" else b.address - 24
        assert data[head : head + 4] in (b"##DZ", b"##DT"), data[head : head + 4]
        length = struct.unpack_from("<Q", data, head + 8)[0]
        stored = b.compressed_size if data[head + 2 : head + 4] == b"DZ" else b.original_size
        assert stored is not None and b.address + stored == head + length, b
        blocks.append((head, head + length, b.original_size // record))
        samples.append((b.address, head + length))
    assert sum(r for *_, r in blocks) == total
    return Layout(total, (0,), tuple(blocks), tuple(samples))


def run_case(fmt: Format, original: tuple, seed: int, tmp: Path) -> None:
    from conftest import RAW_NAME
    from typer.testing import CliRunner

    from trackforce.cli import app

    data, map_text, n_rows = original[:3]
    if seed % 2:  # odd seeds: a map without the GNSS, so that a file cut in it still ingests
        map_text = "\n".join(ln for ln in map_text.splitlines() if not ln.startswith(("lat =", "lon =")))
    rng = np.random.default_rng([seed, FORMATS.index(fmt)])
    damaged, what = damage(data, rng)
    layout, gnss = original[3], original[4]
    case = tmp / f"case{seed}"
    case.mkdir()
    raw = case / RAW_NAME[fmt]
    raw.write_bytes(damaged)
    (case / "map.toml").write_text(map_text)
    args = ["ingest", str(raw), "--map", str(case / "map.toml"), "--out", str(case / "camp"), "--quiet"]
    best_effort = (seed // 2) % 2 == 1  # seeds 2, 3, 6, 7, ...: what can be read, with warnings
    args += ["--best-effort"] if best_effort else []
    label = f"{fmt} seed {seed} ({what}){' --best-effort' if best_effort else ''}"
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
        expected = _csv_rows(damaged, best_effort)
        assert expected is None or rows == expected, f"{label}: {rows} rows, the file holds {expected}"
    elif fmt == "mcap":
        expected = _mcap_messages(raw, "/iws")
        assert rows >= expected, f"{label}: {rows} rows, the file holds {expected} complete messages"
    else:  # TDMS, MDF4: the force table and the GNSS table, each against its layout
        assert layout is not None and gnss is not None
        flips = [int(x.split()[1].split(":")[0]) for x in what.split(", ") if x.startswith("flip")]
        cut = min(len(damaged), len(data))
        values_only = all(layout.only_samples([i]) or gnss.only_samples([i]) for i in flips if i < cut)
        tables = meta["tables"]
        for table, lay in (("recording", layout), ("gnss" if "gnss" in tables else "gps", gnss)):
            got = tables[table]["rows"] if table in tables else 0  # unmapped and cut away: no table
            most = lay.rows_before(cut)
            assert got <= most, (
                f"{label}: table {table}: {got} rows, a file cut at byte {cut} holds at most {most}"
            )
            if values_only:  # only values damaged: every row is there
                assert got == most, f"{label}: table {table}: {got} rows, the file holds {most}"
    if damaged == data:
        assert rows == n_rows


@pytest.mark.parametrize("fmt", FORMATS)
def test_damaged_files_exit_0_with_every_row_or_2_with_one_line(
    fmt: Format, originals: dict[str, tuple], tmp_path: Path
) -> None:
    for seed in range(QUICK_CASES):
        run_case(fmt, originals[fmt], seed, tmp_path)


@pytest.mark.slow
@pytest.mark.parametrize("fmt", FORMATS)
def test_damaged_files_long_run(fmt: Format, originals: dict[str, tuple], tmp_path: Path) -> None:
    for seed in range(QUICK_CASES, QUICK_CASES + SLOW_CASES):
        run_case(fmt, originals[fmt], seed, tmp_path)


def test_the_undamaged_files_ingest_whole(originals: dict[str, tuple], tmp_path: Path) -> None:
    """The harness's own check: with nothing damaged every format gives every row."""
    from conftest import RAW_NAME
    from typer.testing import CliRunner

    from trackforce.cli import app

    for fmt, (data, map_text, n_rows, *_layouts) in originals.items():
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


@pytest.mark.parametrize("fmt", ["tdms", "mdf4"])
def test_the_layout_oracle_knows_where_the_rows_are(
    fmt: str, originals: dict[str, tuple], tmp_path: Path
) -> None:
    """The oracle's own check: its blocks hold the force group's samples where
    the format's library (on the undamaged file) says they are, and a file
    cut halfway through the force group's last channel / data holds what the
    oracle says: TDMS keeps exactly those rows with ``--best-effort`` (refused
    without), MDF4 none."""
    from conftest import RAW_NAME

    data, map_text, n_rows, layout, gnss = originals[fmt]
    assert layout.rows_before(len(data)) == n_rows and layout.rows_before(0) == 0
    raw = tmp_path / RAW_NAME[fmt]
    raw.write_bytes(data)
    if fmt == "tdms":
        from nptdms import TdmsFile

        tdms = TdmsFile.read(raw)
        for lay, group in ((layout, "IWS"), (gnss, "GPS")):
            chans = tdms[group].channels()
            for (start, end, rows), size, ch in zip(lay.blocks, lay.itemsizes, chans, strict=True):
                assert rows == len(ch) and end - start == rows * size
                assert data[start:end] == np.asarray(ch[:]).tobytes()
        start, end, rows = layout.blocks[-1]
        cut = start + (rows // 2) * layout.itemsizes[-1] + 1  # mid-sample of the last channel
        assert layout.rows_before(cut) == rows // 2
    else:
        start, end, rows = layout.blocks[0]
        cut = (start + end) // 2
        assert layout.rows_before(cut) == 0 and layout.rows_before(end) == rows
    from typer.testing import CliRunner

    from trackforce.cli import app

    raw.write_bytes(data[:cut])
    # the GNSS group comes after the force group: a map that asks for it refuses the cut file
    (tmp_path / "map.toml").write_text(
        "\n".join(ln for ln in map_text.splitlines() if not ln.startswith(("lat =", "lon =")))
    )
    args = ["ingest", str(raw), "--map", str(tmp_path / "map.toml"), "--out", str(tmp_path / "c"), "--quiet"]
    res = CliRunner().invoke(app, args)
    if fmt == "tdms":
        assert res.exit_code == 2 and "truncated" in res.output, res.output  # damaged: refused
        res = CliRunner().invoke(app, [*args, "--best-effort"])
        assert res.exit_code == 0, res.output
        meta = json.loads((tmp_path / "c" / "runs" / raw.stem / "run.json").read_text())
        assert meta["tables"]["recording"]["rows"] == layout.rows_before(cut)
    else:
        assert res.exit_code == 2 and len(res.output.strip().splitlines()) == 1, res.output
