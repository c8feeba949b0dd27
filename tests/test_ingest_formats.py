"""Round trips through every raw format: the samples in recording.parquet and
in recording.mcap equal the source samples bit-exactly after unit scaling.

Sources are read back here with the format's own library (npTDMS, asammdf,
the mcap stream reader + json, Python's csv module), independently of the
readers under test.
"""

from __future__ import annotations

import csv
import json
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from ingest.readers import reader_for
from ingest.run_folder import ingest_run
from samples.simulate import SimConfig, simulate_run

FORCES = {"Q_fR": "QFR", "Q_fL": "QFL", "Q_rR": "QRR", "Q_rL": "QRL"}
KN, KMH = 1e3, 1 / 3.6


def same_bits(a: np.ndarray, b: np.ndarray) -> bool:
    """Equal shape and dtype, and every float equal bit for bit (NaN where NaN)."""
    a, b = np.asarray(a), np.asarray(b)
    if a.shape != b.shape:
        return False
    if a.dtype.kind == "f" or b.dtype.kind == "f":
        a64, b64 = a.astype(np.float64), b.astype(np.float64)
        nan = np.isnan(a64)
        if not np.array_equal(nan, np.isnan(b64)):
            return False
        return bool(np.array_equal(a64[~nan].view(np.int64), b64[~nan].view(np.int64)))
    return bool(np.array_equal(a, b))


@pytest.fixture(scope="module")
def sims(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    from samples.simulate import synthesise_run

    # a seed whose short run has force dropouts, so that NaN round trips are covered
    seed = next(
        s
        for s in range(1, 60)
        if np.isnan(synthesise_run(SimConfig(length_km=0.25, seed=s)).forces_kn["Q_fR"]).any()
    )
    out = {}
    for fmt in ("csv", "csv-eu", "tdms", "mdf4", "mcap"):
        d = tmp_path_factory.mktemp(fmt)
        simulate_run(d, SimConfig(length_km=0.25, seed=seed, format=fmt))
        out[fmt] = d
    return out


@pytest.fixture(scope="module")
def runs(sims: dict[str, Path], tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    camp = tmp_path_factory.mktemp("camp")
    out = {}
    for fmt, d in sims.items():
        raw = next(d.glob("recording.*"))
        out[fmt] = ingest_run(raw, d / "channels.toml", camp, run_id=fmt).run_dir
    return out


def _source(fmt: str, d: Path) -> dict[str, dict[str, np.ndarray]]:
    """{table: {column: raw values}} read with the format's own library."""
    if fmt in ("csv", "csv-eu"):
        sep, dec = (",", ".") if fmt == "csv" else (";", ",")
        with (d / "recording.csv").open(newline="") as f:
            rows = list(csv.reader(f, delimiter=sep))
        head, body = rows[0], rows[1:]

        def col(name: str, kind: type = float) -> np.ndarray:
            j = head.index(name)
            vals = [r[j].replace(dec, ".") for r in body]
            if kind is int:
                return np.array([int(v) for v in vals], dtype=np.int64)
            return np.array([float(v) if v else np.nan for v in vals])

        main = {c: col(c) for c in ("Time", *FORCES.values(), "V", "TEMP")} | {"PULSES": col("PULSES", int)}
        gt = col("GPS_Time")
        fix = ~np.isnan(gt)
        return {
            "recording": main,
            "gnss": {"GPS_Time": gt[fix], "LAT": col("LAT")[fix], "LON": col("LON")[fix]},
        }
    if fmt == "tdms":
        from nptdms import TdmsFile

        f = TdmsFile.read(d / "recording.tdms")
        return {
            "recording": {c.name: c[:] for c in f["IWS"].channels()},
            "gnss": {c.name: c[:] for c in f["GPS"].channels()},
        }
    if fmt == "mdf4":
        from asammdf import MDF

        with MDF(d / "recording.mf4") as m:
            main = {n: m.get(n, group=0).samples for n in ("QFR", "QFL", "QRR", "QRL", "V", "PULSES", "TEMP")}
            main["Time"] = m.get_master(0)
            gnss = {
                "LAT": m.get("LAT", group=1).samples,
                "LON": m.get("LON", group=1).samples,
                "GPS_Time": m.get_master(1),
            }
        return {"recording": main, "gnss": gnss}
    from mcap.reader import make_reader

    iws: dict[str, list] = {}
    gps: dict[str, list] = {"latitude": [], "longitude": [], "t": []}
    with (d / "recording.mcap").open("rb") as fb:
        for _, ch, msg in make_reader(fb).iter_messages():
            obj = json.loads(msg.data)
            if ch.topic == "/iws":
                iws.setdefault("t", []).append(msg.log_time)
                for k, v in obj.items():
                    iws.setdefault(k, []).append(np.nan if v is None else v)
            else:
                gps["t"].append(msg.log_time)
                gps["latitude"].append(obj["latitude"])
                gps["longitude"].append(obj["longitude"])
    main = {k: np.asarray(v, dtype=np.int64 if k in ("t", "PULSES") else np.float64) for k, v in iws.items()}
    return {
        "recording": main,
        "gnss": {k: np.asarray(v, dtype=np.int64 if k == "t" else np.float64) for k, v in gps.items()},
    }


@pytest.mark.parametrize("fmt", ["csv", "csv-eu", "tdms", "mdf4", "mcap"])
def test_parquet_holds_every_source_sample_bit_exactly(
    fmt: str, sims: dict[str, Path], runs: dict[str, Path]
) -> None:
    src = _source(fmt, sims[fmt])
    rec = pq.read_table(runs[fmt] / "recording.parquet")
    main = src["recording"]
    assert rec.num_rows == len(main["QFR"])
    for canon, col in FORCES.items():
        assert same_bits(rec.column(canon).to_numpy(), main[col].astype(np.float64) * KN), canon
        assert rec.schema.field(canon).metadata[b"unit"] == b"N"
    assert same_bits(rec.column("speed").to_numpy(), main["V"].astype(np.float64) * KMH)
    assert same_bits(rec.column("tacho").to_numpy(), main["PULSES"].astype(np.int64))
    assert same_bits(rec.column("TEMP").to_numpy(), main["TEMP"])  # unmapped: kept untouched
    if fmt == "mcap":
        expect_t = main["t"]
    else:
        expect_t = np.rint(main["Time"].astype(np.float64) * 1e9).astype(np.int64)
    assert same_bits(rec.column("time_ns").to_numpy(), expect_t)
    gnss = pq.read_table(runs[fmt] / "gnss.parquet")
    lat_col, lon_col = ("latitude", "longitude") if fmt == "mcap" else ("LAT", "LON")
    assert same_bits(gnss.column("lat").to_numpy(), src["gnss"][lat_col])
    assert same_bits(gnss.column("lon").to_numpy(), src["gnss"][lon_col])
    meta = json.loads((runs[fmt] / "run.json").read_text())
    nan_src = int(np.isnan(main["QFR"].astype(np.float64)).sum())
    assert meta["tables"]["recording"]["nan_counts"]["Q_fR"] == nan_src


def test_simulated_runs_have_dropouts(sims: dict[str, Path]) -> None:
    """The round trips above cover NaN dropouts only if the source has some."""
    assert np.isnan(_source("csv", sims["csv"])["recording"]["QFR"]).any()


@pytest.mark.parametrize("fmt", ["csv", "tdms", "mdf4", "mcap"])
def test_mcap_reads_back_equal_to_parquet(fmt: str, runs: dict[str, Path]) -> None:
    """Our MCAP reader (protobuf runtime decoding the hand-encoded blocks)
    gives every table back, bit-exactly, with its own time base."""
    from ingest.channel_map import parse_channel_map
    from ingest.readers import mcap_reader

    run = runs[fmt]
    cmap = parse_channel_map(
        '[source]\nformat = "mcap"\n[channels]\nspeed = { column = "speed", unit = "m/s", topic = "/trackforce/recording" }\n'
    )
    raw = mcap_reader.read(run / "recording.mcap", cmap)
    meta = json.loads((run / "run.json").read_text())
    for table in meta["tables"]:
        pqt = pq.read_table(run / f"{table}.parquet")
        group = raw.groups[f"/trackforce/{table}"]
        assert group.clock_ns is not None, table  # MCAP groups carry their log times
        assert same_bits(group.clock_ns, pqt.column("time_ns").to_numpy())
        for name in pqt.column_names[1:]:
            assert same_bits(group.columns[name], pqt.column(name).to_numpy()), (table, name)
            assert group.units[name] == pqt.schema.field(name).metadata[b"unit"].decode()
    assert "/gnss" in raw.groups  # foxglove.LocationFix, decoded generically
    assert same_bits(
        raw.groups["/gnss"].columns["latitude"],
        pq.read_table(run / "gnss.parquet").column("lat").to_numpy(),
    )
    assert meta["mcap"]["messages"]["/trackforce/recording"] < 0.02 * meta["tables"]["recording"]["rows"]


RERUN = shutil.which("rerun") or (str(Path(__import__("sys").executable).parent / "rerun"))


@pytest.mark.skipif(not Path(RERUN).exists(), reason="rerun CLI not installed")
def test_mcap_passes_a_second_implementation(runs: dict[str, Path], tmp_path: Path) -> None:
    """Rerun's Rust MCAP reader and protobuf decoder: `rerun mcap check`
    passes, and `rerun mcap convert` decodes the same samples."""
    mcap = runs["tdms"] / "recording.mcap"
    check = subprocess.run([RERUN, "mcap", "check", str(mcap)], capture_output=True, text=True, timeout=60)
    assert check.returncode == 0, check.stdout + check.stderr
    assert "/trackforce/recording" in check.stdout and "/gnss" in check.stdout
    rrd = tmp_path / "x.rrd"
    conv = subprocess.run(
        [
            RERUN,
            "mcap",
            "convert",
            "-d",
            "protobuf",
            "--disable-raw-fallback",
            str(mcap),
            "-o",
            str(rrd),
        ],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert conv.returncode == 0, conv.stderr
    from rerun.chunk import RrdReader

    got: dict[str, list] = {}
    for chunk in RrdReader(rrd).stream():
        if chunk.entity_path != "/trackforce/recording":
            continue
        batch = chunk.to_record_batch()
        col = next(
            c for n, c in zip(batch.schema.names, batch.columns, strict=True) if n.endswith(":message")
        )
        for cell in col.to_pylist():
            for block in cell:
                for k, v in block.items():
                    got.setdefault(k, []).extend(v)
    pqt = pq.read_table(runs["tdms"] / "recording.parquet")
    order = np.argsort(np.asarray(got["time_ns"]), kind="stable")
    assert same_bits(np.asarray(got["time_ns"])[order], pqt.column("time_ns").to_numpy())
    for name in ("Q_fR", "speed", "TEMP"):
        assert same_bits(np.asarray(got[name], dtype=np.float64)[order], pqt.column(name).to_numpy()), name


def test_detection_by_content_not_extension(sims: dict[str, Path], tmp_path: Path) -> None:
    for fmt, src, expect in (
        ("tdms", "recording.tdms", "tdms"),
        ("mdf4", "recording.mf4", "mdf4"),
        ("mcap", "recording.mcap", "mcap"),
    ):
        misnamed = tmp_path / f"{fmt}.csv"
        shutil.copy(sims[fmt] / src, misnamed)
        assert reader_for(misnamed, None).name == expect
    text = tmp_path / "rec.dat"
    shutil.copy(sims["csv"] / "recording.csv", text)
    assert reader_for(text, None).name == "csv"


def test_reingest_is_a_noop_and_force_redoes(sims: dict[str, Path], tmp_path: Path) -> None:
    d = sims["tdms"]
    first = ingest_run(d / "recording.tdms", d / "channels.toml", tmp_path)
    again = ingest_run(d / "recording.tdms", d / "channels.toml", tmp_path)
    assert again.skipped and "already ingested" in again.message
    forced = ingest_run(d / "recording.tdms", d / "channels.toml", tmp_path, force=True)
    assert not forced.skipped and forced.run_dir == first.run_dir
    assert sorted(p.name for p in (tmp_path / "runs").iterdir()) == ["recording"]


def test_documented_block_schema_matches_the_generator() -> None:
    """schemas/mcap/recording_block.proto is what the writer's descriptor says."""
    from schemas.mcap_schemas import (
        block_file_descriptor,
        block_proto_text,
        canonical_block_columns,
    )

    cols = canonical_block_columns()
    text = (Path(__file__).parent.parent / "schemas" / "mcap" / "recording_block.proto").read_text()
    assert block_proto_text("recording", cols) in text
    fd = block_file_descriptor("recording", cols)
    names = {"TYPE_DOUBLE": "double", "TYPE_SFIXED64": "sfixed64", "TYPE_STRING": "string"}
    from google.protobuf.descriptor_pb2 import FieldDescriptorProto

    for f in fd.message_type[0].field:
        kind = names[FieldDescriptorProto.Type.Name(f.type)]
        assert f"repeated {kind} {f.name} = {f.number};" in text


MCAPJS = Path(__import__("os").environ.get("TRACKFORCE_MCAPJS_DIR", "/tmp/mcapjs"))


@pytest.mark.skipif(
    shutil.which("node") is None or not (MCAPJS / "node_modules" / "@mcap" / "core").is_dir(),
    reason="node or @mcap/core not installed (see tests/ingest_mcap_check.mjs)",
)
def test_mcap_passes_the_typescript_reference_reader(runs: dict[str, Path], tmp_path: Path) -> None:
    """@mcap/core's indexed reader (a third implementation) sees every message,
    in log-time order, with our schema names."""
    script = MCAPJS / "trackforce_check.mjs"
    shutil.copy(Path(__file__).parent / "ingest_mcap_check.mjs", script)
    for fmt in ("csv", "mcap"):
        run = runs[fmt]
        out = subprocess.run(
            ["node", str(script), str(run / "recording.mcap")],
            capture_output=True,
            text=True,
            timeout=120,
        )
        assert out.returncode == 0, out.stderr
        got = json.loads(out.stdout)
        meta = json.loads((run / "run.json").read_text())
        assert got["counts"] == meta["mcap"]["messages"]
        assert got["ordered"] is True
        assert got["schemas"]["/trackforce/recording"] == "trackforce.mcap.RecordingBlock"
        assert got["schemas"]["/gnss"] == "foxglove.LocationFix"
