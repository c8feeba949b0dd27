"""Chunked (bounded-memory) ingest gives exactly what one-piece ingest gives,
and whole-file checks still hold across chunk boundaries."""

from __future__ import annotations

import json
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
from conftest import RAW_NAME, simulate_formats

from ingest.readers import csv_reader
from ingest.run_folder import ingest_run
from schemas.errors import InputFileError

RAW = {k: v for k, v in RAW_NAME.items() if k != "csv-eu"}


@pytest.fixture(scope="module")
def sims(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    return simulate_formats(tmp_path_factory, list(RAW), seed=6, tag="ch")


@pytest.mark.parametrize("fmt", list(RAW))
def test_chunked_equals_whole(
    fmt: str, sims: dict[str, Path], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(csv_reader, "STREAM_BLOCK_BYTES", 4096)
    d = sims[fmt]
    seen: list[float] = []
    whole = ingest_run(d / RAW[fmt], d / "channels.toml", tmp_path / "a").run_dir
    parts = ingest_run(
        d / RAW[fmt],
        d / "channels.toml",
        tmp_path / "b",
        chunk_rows=700,
        progress=lambda f, _w: seen.append(f),
    ).run_dir
    assert len(seen) > 3 and seen[-1] == 1.0 and seen == sorted(seen)
    for name in ("recording", "gnss"):
        a, b = pq.read_table(whole / f"{name}.parquet"), pq.read_table(parts / f"{name}.parquet")
        assert a.schema.equals(b.schema, check_metadata=False)
        assert a.equals(b), name
    ma, mb = (
        json.loads((whole / "run.json").read_text()),
        json.loads((parts / "run.json").read_text()),
    )
    assert ma["tables"] == mb["tables"]
    from ingest.channel_map import parse_channel_map
    from ingest.readers import mcap_reader

    cmap = parse_channel_map(
        '[source]\n[channels]\nspeed = { column = "speed", unit = "m/s", topic = "/trackforce/recording" }\n'
    )
    ra, rb = (
        mcap_reader.read(whole / "recording.mcap", cmap),
        mcap_reader.read(parts / "recording.mcap", cmap),
    )
    for g in ra.groups:
        for c, v in ra.groups[g].columns.items():
            assert np.array_equal(v, rb.groups[g].columns[c], equal_nan=v.dtype.kind == "f"), (g, c)


def test_non_monotonic_across_a_chunk_boundary_names_the_global_sample(
    sims: dict[str, Path], tmp_path: Path
) -> None:
    d = sims["csv"]
    lines = (d / "recording.csv").read_text().splitlines(keepends=True)
    lines[1001] = lines[1001].replace(
        lines[1001].split(",")[0], lines[999].split(",")[0], 1
    )  # data row 1000 goes back
    raw = tmp_path / "r.csv"
    raw.write_text("".join(lines))
    for chunk_rows in (1000, 10**6):
        with pytest.raises(InputFileError, match="non-monotonic timestamp at sample 1000"):
            ingest_run(raw, d / "channels.toml", tmp_path / "c", chunk_rows=chunk_rows)
    assert not (tmp_path / "c").exists()


def test_all_nan_channel_is_found_across_chunks(sims: dict[str, Path], tmp_path: Path) -> None:
    d = sims["csv"]
    lines = (d / "recording.csv").read_text().splitlines(keepends=True)
    out = [lines[0]] + [
        ",".join([p if j != 3 else "" for j, p in enumerate(line.split(","))]) for line in lines[1:]
    ]
    raw = tmp_path / "r.csv"
    raw.write_text("".join(out))
    with pytest.raises(InputFileError, match="Q_rR.*all .* samples are NaN"):
        ingest_run(raw, d / "channels.toml", tmp_path / "c", chunk_rows=500)


@pytest.fixture(params=["arrow's threads", "one arrow thread"])
def arrow_threads(request: pytest.FixtureRequest) -> Iterator[None]:
    """Arrow on its own pool, and on one thread as under the trackforce command
    (OMP_NUM_THREADS=1, trackforce/threads.py), where its conversion errors name the row."""
    import pyarrow as pa

    before = pa.cpu_count()
    if request.param == "one arrow thread":
        pa.set_cpu_count(1)
    try:
        yield
    finally:
        pa.set_cpu_count(before)


def test_csv_column_whose_type_changes_after_the_first_block(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, arrow_threads: None
) -> None:
    """An unmapped column empty at first, then numbers, then text: read again
    with a wider type, nothing lost."""
    monkeypatch.setattr(csv_reader, "STREAM_BLOCK_BYTES", 1024)
    rows = ["t,F,note"]
    for i in range(3000):
        note = "" if i < 1000 else (str(i) if i < 2000 else f"x{i}")
        rows.append(f"{i / 1000:.3f},{i % 7},{note}")
    raw = tmp_path / "r.csv"
    raw.write_text("\n".join(rows) + "\n")
    cmap = tmp_path / "m.toml"
    cmap.write_text(
        '[source]\ntime = { column = "t", unit = "s" }\n[channels]\nQ_fR = { column = "F", unit = "kN" }\n'
    )
    run = ingest_run(raw, cmap, tmp_path / "c", chunk_rows=400).run_dir
    t = pq.read_table(run / "recording.parquet")
    notes = t.column("note").to_pylist()
    assert notes[0] is None and notes[1500] == "1500" and notes[2500] == "x2500"
    assert t.num_rows == 3000


def _json_mcap(path: Path, n: int, fields) -> None:
    from mcap.writer import Writer

    with path.open("wb") as f:
        w = Writer(f)
        w.start("", "other-tool")
        cid = w.register_channel("/iws", "json", w.register_schema("X", "jsonschema", b"{}"))
        for i in range(n):
            body = {"F": float(i), **fields(i)}
            w.add_message(cid, i * 1_000_000, json.dumps(body).encode(), i * 1_000_000)
        w.finish()


def test_mcap_field_missing_from_a_later_chunk_is_a_dropout(tmp_path: Path) -> None:
    raw = tmp_path / "x.mcap"
    _json_mcap(raw, 1000, lambda i: {"extra": i * 0.5} if i < 300 else {})
    cmap = tmp_path / "m.toml"
    cmap.write_text('[source]\ntopic = "/iws"\n[channels]\nQ_fR = { column = "F", unit = "kN" }\n')
    run = ingest_run(raw, cmap, tmp_path / "c", chunk_rows=200).run_dir
    extra = pq.read_table(run / "recording.parquet").column("extra").to_numpy()
    assert extra.size == 1000 and extra[299] == 149.5 and np.isnan(extra[300:]).all()
    meta = json.loads((run / "run.json").read_text())
    assert meta["tables"]["recording"]["nan_counts"]["extra"] == 700


def test_mcap_field_appearing_late_is_refused_with_its_position(tmp_path: Path) -> None:
    raw = tmp_path / "x.mcap"
    _json_mcap(raw, 1000, lambda i: {"late": 1.0} if i >= 600 else {})
    cmap = tmp_path / "m.toml"
    cmap.write_text('[source]\ntopic = "/iws"\n[channels]\nQ_fR = { column = "F", unit = "kN" }\n')
    with pytest.raises(InputFileError, match=r"gains channel\(s\) \['late'\] at sample 600"):
        ingest_run(raw, cmap, tmp_path / "c", chunk_rows=200)
    assert not (tmp_path / "c").exists()
    # read in one piece, the same file is fine (the field is NaN before it appears)
    run = ingest_run(raw, cmap, tmp_path / "d").run_dir
    assert np.isnan(pq.read_table(run / "recording.parquet").column("late").to_numpy()[:600]).all()


def test_mcap_integer_field_with_a_later_dropout_becomes_float_everywhere(tmp_path: Path) -> None:
    raw = tmp_path / "x.mcap"
    _json_mcap(raw, 1000, lambda i: {"count": None if i == 700 else i})
    cmap = tmp_path / "m.toml"
    cmap.write_text('[source]\ntopic = "/iws"\n[channels]\nQ_fR = { column = "F", unit = "kN" }\n')
    parts = ingest_run(raw, cmap, tmp_path / "c", chunk_rows=200).run_dir
    whole = ingest_run(raw, cmap, tmp_path / "d").run_dir
    a = pq.read_table(parts / "recording.parquet").column("count")
    b = pq.read_table(whole / "recording.parquet").column("count")
    assert str(a.type) == str(b.type) == "double"
    assert np.array_equal(a.to_numpy(), b.to_numpy(), equal_nan=True) and np.isnan(a.to_numpy()[700])
