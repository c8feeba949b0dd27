"""Hand-made files from "other tools": the shapes real DAQs write that the
simulator does not (waveform clocks, several MDF groups, protobuf MCAP,
quoted CSV headers, absolute decimal time stamps)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from ingest.channel_map import parse_channel_map
from ingest.run_folder import read_recording_source


def _map(text: str, tmp: Path) -> Path:
    p = tmp / "map.toml"
    p.write_text(text)
    return p


def _recording(raw: Path, map_text: str):
    return read_recording_source(raw, parse_channel_map(map_text, "map.toml"))


# --- TDMS -------------------------------------------------------------------


def test_tdms_waveform_clock_and_a_group_at_another_rate(tmp_path: Path) -> None:
    from nptdms import ChannelObject, GroupObject, RootObject, TdmsWriter

    n, inc = 500, 0.0005  # 2 kHz, no time channel: the waveform properties are the clock
    start = np.datetime64("2026-05-12T08:00:00.000000000")
    wf = {"wf_start_time": start, "wf_increment": inc, "wf_start_offset": 0.25, "unit_string": "kN"}
    rng = np.random.default_rng(0)
    q = rng.normal(50, 2, (4, n))
    raw = tmp_path / "daq.tdms"
    with TdmsWriter(str(raw)) as w:
        w.write_segment(
            [RootObject({"operator": "x"}), GroupObject("Forces"), GroupObject("Nav")]
            + [ChannelObject("Forces", f"Q{i}", q[i], properties=wf) for i in range(4)]
            + [ChannelObject("Forces", "Vkmh", np.full(n, 100.0), properties={**wf, "unit_string": "km/h"})]
            + [
                ChannelObject("Nav", "t", np.arange(3) * 0.1),
                ChannelObject("Nav", "la", [43.0, 43.1, 43.2]),
                ChannelObject("Nav", "lo", [11.0, 11.1, 11.2]),
            ]
        )
    rec = _recording(
        raw,
        '[source]\nformat = "tdms"\ngroup = "Forces"\n[channels]\n'
        + "".join(
            f'{k} = {{ column = "Q{i}", unit = "kN" }}\n'
            for i, k in enumerate(("Q_fR", "Q_fL", "Q_rR", "Q_rL"))
        )
        + 'speed = { column = "Vkmh", unit = "km/h" }\n'
        + 'lat = { column = "la", unit = "deg", group = "Nav", time = "t" }\nlon = { column = "lo", unit = "deg", group = "Nav", time = "t" }\n',
    )
    t0 = int(start.astype(np.int64)) + 250_000_000
    np.testing.assert_array_equal(rec.main.time_ns, t0 + np.arange(n, dtype=np.int64) * 500_000)
    assert (
        rec.main.time_source
        == "tdms clock: wf_start_time + wf_start_offset + i * wf_increment (channel 'Q0')"
    )
    np.testing.assert_array_equal(rec.main.channels["Q_fL"].values, q[1] * 1e3)
    np.testing.assert_array_equal(rec.tables["gnss"].time_ns, [0, 100_000_000, 200_000_000])
    assert rec.source_attributes["tdms_properties"]["operator"] == "x"


def test_tdms_group_mixing_rates_is_split_not_cut(tmp_path: Path) -> None:
    from nptdms import ChannelObject, TdmsWriter

    raw = tmp_path / "mixed.tdms"
    with TdmsWriter(str(raw)) as w:
        w.write_segment(
            [
                ChannelObject("G", "Time", np.arange(100) * 0.001),
                ChannelObject("G", "F", np.arange(100.0)),
                ChannelObject("G", "Slow", np.arange(10.0), properties={"wf_increment": 0.01}),
            ]
        )
    rec = _recording(
        raw,
        '[source]\ngroup = "G"\ntime = { column = "Time", unit = "s" }\n[channels]\nQ_fR = { column = "F", unit = "N" }\n',
    )
    assert len(rec.main) == 100
    slow = rec.tables["g_n_10"]
    assert len(slow) == 10 and slow.time_source.startswith("tdms clock: wf_start_offset")
    np.testing.assert_array_equal(slow.channels["Slow"].values, np.arange(10.0))


def test_tdms_timestamp_channel_as_time_is_exact(tmp_path: Path) -> None:
    from nptdms import ChannelObject, TdmsWriter

    # npTDMS's writer stores microseconds; the reader keeps the file's 2^-64 s ticks to the ns
    t0 = np.datetime64("2026-05-12T08:00:00.000001", "ns")
    stamps = t0 + np.arange(5) * np.timedelta64(1_000_001_000, "ns")
    raw = tmp_path / "ts.tdms"
    with TdmsWriter(str(raw)) as w:
        w.write_segment([ChannelObject("G", "Stamp", stamps), ChannelObject("G", "F", np.arange(5.0))])
    rec = _recording(
        raw,
        '[source]\ntime = { column = "Stamp", unit = "s" }\n[channels]\nQ_fR = { column = "F", unit = "kN" }\n',
    )
    np.testing.assert_array_equal(rec.main.time_ns, stamps.astype(np.int64))


# --- MDF4 -------------------------------------------------------------------


def test_mdf4_several_channel_groups_and_invalidation_bits(tmp_path: Path) -> None:
    from asammdf import MDF, Signal

    t1 = np.arange(1000) * 0.001
    t2 = np.arange(50) * 0.02
    t3 = np.arange(5) * 0.2
    f = np.linspace(40, 60, 1000)
    inval = np.zeros(1000, dtype=bool)
    inval[100:110] = True
    mdf = MDF(version="4.10")
    mdf.append(
        [
            Signal(f.astype(np.float32), t1, name="FZ_L", unit="kN", invalidation_bits=inval),
            Signal(np.full(1000, 80.0), t1, name="v", unit="km/h"),
        ],
        acq_name="Wheel",
    )
    mdf.append([Signal(np.arange(50, dtype=np.uint32), t2, name="ticks", unit="")], acq_name="Odo")
    mdf.append(
        [Signal(np.full(5, 43.5), t3, name="Lat"), Signal(np.full(5, 11.2), t3, name="Lon")],
        acq_name="GNSS",
    )
    raw = tmp_path / "multi.mf4"
    mdf.save(raw, overwrite=True)
    mdf.close()
    rec = _recording(
        raw,
        '[source]\n[channels]\nQ_fL = { column = "FZ_L", unit = "kN", group = "Wheel" }\n'
        'speed = { column = "v", unit = "km/h", group = "Wheel" }\n'
        'lat = { column = "Lat", unit = "deg", group = "GNSS" }\nlon = { column = "Lon", unit = "deg", group = "GNSS" }\n',
    )
    q = rec.main.channels["Q_fL"].values
    assert np.isnan(q[100:110]).all() and not np.isnan(q[:100]).any()
    np.testing.assert_array_equal(q[:100], f[:100].astype(np.float32).astype(np.float64) * 1e3)
    np.testing.assert_array_equal(rec.main.time_ns, np.arange(1000, dtype=np.int64) * 1_000_000)
    assert len(rec.tables["gnss"]) == 5
    odo = rec.tables["odo"]  # an unmapped group keeps its own clock
    np.testing.assert_array_equal(odo.time_ns, np.arange(50) * 20_000_000)
    np.testing.assert_array_equal(odo.channels["ticks"].values, np.arange(50))


# --- MCAP -------------------------------------------------------------------


def _proto_class():
    from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

    fd = descriptor_pb2.FileDescriptorProto(name="daq/iws.proto", package="daq", syntax="proto3")
    hdr = fd.message_type.add(name="Header")
    hdr.field.add(name="seq", number=1, type=descriptor_pb2.FieldDescriptorProto.TYPE_UINT32)
    m = fd.message_type.add(name="Iws")
    T = descriptor_pb2.FieldDescriptorProto
    m.field.add(name="header", number=1, type=T.TYPE_MESSAGE, type_name=".daq.Header")
    m.field.add(name="qfr_kn", number=2, type=T.TYPE_DOUBLE)
    m.field.add(name="v_kmh", number=3, type=T.TYPE_FLOAT)
    m.field.add(name="pulses", number=4, type=T.TYPE_INT64)
    pool = descriptor_pool.DescriptorPool()
    pool.Add(fd)
    cls = message_factory.GetMessageClass(pool.FindMessageTypeByName("daq.Iws"))
    return cls, descriptor_pb2.FileDescriptorSet(file=[fd]).SerializeToString()


def test_mcap_from_another_tool_protobuf_and_json(tmp_path: Path) -> None:
    from mcap.writer import Writer

    cls, fds = _proto_class()
    raw = tmp_path / "other.mcap"
    n = 200
    q = 50 + np.sin(np.arange(n) / 7.0)
    with raw.open("wb") as f:
        w = Writer(f)
        w.start("", "other-tool")
        sid = w.register_schema("daq.Iws", "protobuf", fds)
        cid = w.register_channel("/daq/iws", "protobuf", sid)
        jsid = w.register_schema(
            "Temp", "jsonschema", b'{"type":"object","properties":{"c":{"type":["number","null"]}}}'
        )
        jcid = w.register_channel("/axle/temp", "json", jsid)
        rcid = w.register_channel("/ros", "cdr", w.register_schema("x/Y", "ros2msg", b"int32 a"))
        for i in range(n):
            t = 1_000_000_000 + i * 1_000_000
            msg = cls(qfr_kn=q[i], v_kmh=120.0, pulses=3 * i)
            msg.header.seq = i
            w.add_message(cid, t, msg.SerializeToString(), t)
            if i % 20 == 0:
                body = {"c": None if i == 40 else 20 + i / 100, "nested": {"k": i}}
                w.add_message(jcid, t, json.dumps(body).encode(), t)
        w.add_message(rcid, 0, b"\x00\x01\x00\x00\x05\x00\x00\x00", 0)
        w.finish()
    rec = _recording(
        raw,
        '[source]\ntopic = "/daq/iws"\n[channels]\nQ_fR = { column = "qfr_kn", unit = "kN" }\n'
        'speed = { column = "v_kmh", unit = "km/h" }\n',
    )
    m = rec.main
    np.testing.assert_array_equal(m.time_ns, 1_000_000_000 + np.arange(n, dtype=np.int64) * 1_000_000)
    np.testing.assert_array_equal(m.channels["Q_fR"].values, q * 1e3)
    np.testing.assert_array_equal(m.channels["pulses"].values, 3 * np.arange(n))
    np.testing.assert_array_equal(m.channels["header.seq"].values[1:], np.arange(1, n))
    temp = rec.tables["axle_temp"]
    c = temp.channels["c"].values
    assert len(temp) == 10 and np.isnan(c[2]) and c[1] == 20.2  # JSON null = dropout
    np.testing.assert_array_equal(temp.channels["nested.k"].values, np.arange(0, n, 20))
    assert any("/ros" in w and "cdr" in w and "kept undecoded" in w for w in rec.warnings)
    assert rec.tables["ros"].channels["data"].values[0] == "0001000005000000"  # nothing dropped


# --- CSV --------------------------------------------------------------------


def test_csv_quoted_headers_with_units_tabs_and_absolute_decimal_time(tmp_path: Path) -> None:
    raw = tmp_path / "export.txt"
    rows = ['"Zeit [s]"\t"QAD [kN]"\t"V [km/h]"\t"Status"']
    t0 = 1_715_500_000
    for i in range(50):
        rows.append(f"{t0}.{i:03d}456789\t{50 + i / 1000:.3f}\t{120 + i:.1f}\t{'ok' if i % 2 else 'warn'}")
    raw.write_text("\n".join(rows) + "\n")
    rec = _recording(
        raw,
        '[source]\ndelimiter = "\\t"\ntime = { column = "Zeit [s]", unit = "s" }\n[channels]\n'
        'Q_fR = { column = "QAD [kN]", unit = "kN" }\nspeed = { column = "V [km/h]", unit = "km/h" }\n',
    )
    # exact to the nanosecond although the values need 19 significant digits
    np.testing.assert_array_equal(
        rec.main.time_ns, t0 * 10**9 + np.arange(50, dtype=np.int64) * 10**6 + 456_789
    )
    np.testing.assert_array_equal(
        rec.main.channels["Q_fR"].values[:3], np.array([50.0, 50.001, 50.002]) * 1e3
    )
    status = rec.main.channels["Status"]
    assert status.values[0] == "warn" and status.values[1] == "ok"


def test_csv_in_latin_1_with_the_encoding_in_the_map(tmp_path: Path) -> None:
    raw = tmp_path / "latin.csv"
    raw.write_bytes("Zeit;Kraft_ä [kN]\n0,000;1,5\n0,001;2,5\n".encode("latin-1"))
    text = '[source]\nencoding = "latin-1"\ndelimiter = ";"\ndecimal = ","\ntime = { column = "Zeit", unit = "s" }\n[channels]\nQ_fR = { column = "Kraft_ä [kN]", unit = "kN" }\n'
    rec = _recording(raw, text)
    np.testing.assert_array_equal(rec.main.channels["Q_fR"].values, [1500.0, 2500.0])
    from schemas.errors import ChannelMapError

    with pytest.raises(ChannelMapError, match="encoding 'klingon'"):
        parse_channel_map(text.replace("latin-1", "klingon"))


def test_csv_iso_timestamps(tmp_path: Path) -> None:
    raw = tmp_path / "iso.csv"
    raw.write_text("when,F\n2026-05-12T08:00:00.000000001,1\n2026-05-12T08:00:00.001000001,2\n")
    rec = _recording(
        raw,
        '[source]\ntime = { column = "when", unit = "s" }\n[channels]\nQ_fR = { column = "F", unit = "kN" }\n',
    )
    base = int(np.datetime64("2026-05-12T08:00:00", "ns").astype(np.int64))
    np.testing.assert_array_equal(rec.main.time_ns, [base + 1, base + 1_000_001])


@pytest.mark.parametrize(
    "unit,text,expect",
    [
        ("ms", "1.5", 1_500_000),
        ("us", "-2,0005", -2_001),
        ("ns", "17", 17),
        ("s", "3", 3_000_000_000),
    ],
)
def test_decimal_time_units(unit: str, text: str, expect: int) -> None:
    import pyarrow as pa

    from ingest.readers.csv_reader import decimal_to_ns

    got = decimal_to_ns(pa.array([text]), unit, "," if "," in text else ".")
    assert got is not None and int(got[0]) == expect
