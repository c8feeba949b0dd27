"""Property tests: whatever bytes arrive, the readers either read them or
raise the project's error (never another exception); random valid CSVs are
read back exactly."""

from __future__ import annotations

import tempfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, event, example, given, settings
from hypothesis import strategies as st

from ingest.channel_map import parse_channel_map
from ingest.readers import READERS
from ingest.run_folder import read_recording_source
from samples.simulate import Format, SimConfig, simulate_run
from schemas.errors import TrackforceError

MAGIC = [b"", b"TDSm", b"MDF     4.10    ", b"\x89MCAP0\r\n", b"Time,QFR\n"]
MAP = '[source]\ntime = { column = "Time", unit = "s" }\n[channels]\nQ_fR = { column = "QFR", unit = "kN" }\n'
SUFFIX = {"csv": ".csv", "tdms": ".tdms", "mdf4": ".mf4", "mcap": ".mcap"}
FUZZ = settings(
    max_examples=40,
    deadline=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)


def _try(path: Path, fmt: str | None) -> None:
    cmap = parse_channel_map(
        MAP if fmt is None else MAP.replace("[source]\n", f'[source]\nformat = "{fmt}"\n')
    )
    try:
        read_recording_source(path, cmap)
    except TrackforceError:
        pass


@FUZZ
@given(
    prefix=st.sampled_from(MAGIC),
    body=st.binary(max_size=2048),
    fmt=st.sampled_from([None, "csv", "tdms", "mdf4", "mcap"]),
)
@example(prefix=b"", body=b"\x01\n\x80", fmt=None)  # found by hypothesis: binary column in "CSV"
def test_random_bytes_read_or_raise_the_project_error(prefix: bytes, body: bytes, fmt: str | None) -> None:
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / f"x{SUFFIX.get(fmt or '', '.bin')}"
        path.write_bytes(prefix + body)
        _try(path, fmt)


@pytest.fixture(scope="module")
def small_files(tmp_path_factory: pytest.TempPathFactory) -> dict[str, bytes]:
    out: dict[str, bytes] = {}
    files: tuple[tuple[Format, str], ...] = (
        ("tdms", "recording.tdms"),
        ("mdf4", "recording.mf4"),
        ("mcap", "recording.mcap"),
    )
    for fmt, name in files:
        d = tmp_path_factory.mktemp(f"fz_{fmt}")
        simulate_run(d, SimConfig(length_km=0.05, seed=2, format=fmt, sample_rate_hz=200.0))
        out[fmt] = (d / name).read_bytes()
    return out


@FUZZ
@given(data=st.data(), fmt=st.sampled_from(["tdms", "mdf4", "mcap"]))
def test_damaged_real_files_read_or_raise_the_project_error(
    data: st.DataObject, fmt: str, small_files: dict[str, bytes]
) -> None:
    """Bit flips and cuts in files the simulator wrote (reaches deeper code than pure noise)."""
    raw = bytearray(small_files[fmt])
    n_flips = data.draw(st.integers(0, 8))
    for _ in range(n_flips):
        i = data.draw(st.integers(0, len(raw) - 1))
        raw[i] ^= 1 << data.draw(st.integers(0, 7))
    cut = data.draw(st.integers(1, len(raw)))
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / f"x{SUFFIX[fmt]}"
        path.write_bytes(bytes(raw[:cut]))
        cmap = parse_channel_map(
            f'[source]\nformat = "{fmt}"\n[channels]\nspeed = {{ column = "V", unit = "km/h" }}\n'
        )
        try:
            READERS[fmt].read(path, cmap)
        except TrackforceError:
            pass


finite = st.floats(allow_nan=False, allow_infinity=False, width=64)


@FUZZ
@given(
    rows=st.lists(
        st.tuples(st.integers(1, 10**6), st.one_of(st.none(), finite), finite),
        min_size=1,
        max_size=40,
    ),
    sep=st.sampled_from([",", ";", "\t", "|"]),
    comma=st.booleans(),
)
def test_random_valid_csv_is_read_exactly(
    rows: list[tuple[int, float | None, float]], sep: str, comma: bool
) -> None:
    if comma and sep == ",":
        sep = ";"
    dec = "," if comma else "."
    t_ms = np.cumsum([r[0] for r in rows])
    lines = [sep.join(["Time", "QFR", "X"])]
    for t, (_, q, x) in zip(t_ms, rows, strict=True):
        cells = [f"{t // 1000}.{t % 1000:03d}", "" if q is None else repr(q), repr(x)]
        lines.append(sep.join(c.replace(".", dec) for c in cells))
    text = "\n".join(lines) + "\n"
    map_text = MAP.replace(
        "[source]\n",
        f"[source]\ndelimiter = {sep!r}\ndecimal = {dec!r}\n".replace("'", '"').replace('"\t"', '"\\t"'),
    )
    q_kn = np.array([np.nan if r[1] is None else r[1] for r in rows])
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "r.csv"
        path.write_text(text)
        with np.errstate(over="ignore"):
            overflow = bool(np.isinf(q_kn * 1e3).any())
        if overflow:  # kN -> N leaves float64
            with pytest.raises(TrackforceError, match="overflows float64"):
                read_recording_source(path, parse_channel_map(map_text))
            return
        if np.isnan(q_kn).all():  # an entirely empty channel is refused, by name
            with pytest.raises(TrackforceError, match="Q_fR"):
                read_recording_source(path, parse_channel_map(map_text))
            return
        rec = read_recording_source(path, parse_channel_map(map_text))
    np.testing.assert_array_equal(rec.main.time_ns, t_ms.astype(np.int64) * 1_000_000)
    np.testing.assert_array_equal(rec.main.channels["Q_fR"].values, q_kn * 1e3)  # no overflow here
    np.testing.assert_array_equal(rec.main.channels["X"].values, [r[2] for r in rows])


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    rows=st.lists(
        st.tuples(
            st.integers(1, 5000),
            st.one_of(st.none(), finite),
            st.one_of(st.none(), st.integers(-5, 5), st.text("ab", min_size=1, max_size=3)),
        ),
        min_size=1,
        max_size=120,
    ),
    chunk_rows=st.integers(1, 60),
    block=st.sampled_from([64, 256, 4096]),
)
@example(
    rows=[(1, None, 0), (1, None, 0), (1, 1e13, None)], chunk_rows=1, block=64
)  # int column, then an empty cell
@example(
    rows=[(1, None, None), (1, None, None), (1, 1.797693134862316e305, None)], chunk_rows=1, block=64
)  # an overflow in the third chunk: the error names the source's sample, not the chunk's
def test_chunked_ingest_equals_one_piece(rows: list, chunk_rows: int, block: int) -> None:
    """Any chunking (and any CSV block size, which drives re-typing) gives the
    same Parquet as reading the file in one piece, or the same error."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    from ingest.readers import csv_reader
    from ingest.run_folder import ingest_run

    t_us = np.cumsum([r[0] for r in rows])
    lines = ["Time,QFR,note"]
    for t, (_, q, note) in zip(t_us, rows, strict=True):
        lines.append(
            f"{t // 10**6}.{t % 10**6:06d},{'' if q is None else repr(q)},{'' if note is None else note}"
        )
    with tempfile.TemporaryDirectory() as d:
        raw = Path(d) / "r.csv"
        raw.write_text("\n".join(lines) + "\n")
        cmap = Path(d) / "m.toml"
        cmap.write_text(MAP)
        outcomes = []
        for n, size in ((10**6, 1 << 24), (chunk_rows, block)):
            old = csv_reader.STREAM_BLOCK_BYTES
            csv_reader.STREAM_BLOCK_BYTES = size
            try:
                run = ingest_run(raw, cmap, Path(d) / f"c{n}", chunk_rows=n).run_dir
                outcomes.append(pq.read_table(run / "recording.parquet").replace_schema_metadata(None))
            except TrackforceError as exc:
                outcomes.append(exc.problem)
            finally:
                csv_reader.STREAM_BLOCK_BYTES = old
        a, b = outcomes
        event("refused" if isinstance(a, str) else "read")
        if isinstance(a, str) or isinstance(b, str):
            assert a == b
        else:
            assert a.column_names == b.column_names
            for name in a.column_names:
                ca, cb = a.column(name), b.column(name)
                if ca.type != cb.type:  # an all-empty column: null-typed in one piece, widened in chunks
                    assert (
                        ca.null_count == len(ca)
                        or cb.null_count == len(cb)
                        or {str(ca.type), str(cb.type)} <= {"int64", "double", "string"}
                    ), name
                    continue
                if pa.types.is_floating(ca.type):  # NaN == NaN here: a dropout is a dropout
                    va, vb = ca.to_numpy(), cb.to_numpy()
                    assert np.array_equal(va, vb, equal_nan=True), name
                else:
                    assert ca.equals(cb), name
