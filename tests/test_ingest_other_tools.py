"""Files shaped as LabVIEW / NI tools and Vector-style MDF4 writers make them
(#14): relative-time waveforms, units the file declares, value-to-text
channels.  Each file is built here with the format's own library, the way
those tools lay it out, and ingested through the CLI."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
from conftest import assert_cli_refuses
from typer.testing import CliRunner

from trackforce.cli import app

FORCES = ("Q_fR", "Q_fL", "Q_rR", "Q_rL")
EXP_START = np.datetime64("2026-05-12T08:00:00.250000", "us")


def _ingest(raw: Path, map_text: str, out: Path, *extra: str) -> tuple[dict, str]:
    """Ingest ``raw`` with ``map_text`` through the CLI: (run.json, stderr)."""
    m = raw.parent / f"{raw.stem}.toml"
    m.write_text(map_text)
    res = CliRunner().invoke(app, ["ingest", str(raw), "--map", str(m), "--out", str(out), "--quiet", *extra])
    assert res.exit_code == 0, res.output
    return json.loads((out / "runs" / raw.stem / "run.json").read_text()), res.stderr


def _refuse(raw: Path, map_text: str, out: Path, *words: str, extra: tuple[str, ...] = ()) -> None:
    m = raw.parent / f"{raw.stem}.toml"
    m.write_text(map_text)
    assert_cli_refuses(["ingest", str(raw), "--map", str(m), "--out", str(out), "--quiet", *extra], *words)
    assert not (out / "runs" / raw.stem).exists()


# --- LabVIEW relative-time waveforms ----------------------------------------


def _labview_waveforms(path: Path, n: int = 2000, *, start_stamp: bool = True, offset_s: float = 0.0):
    """A group as LabVIEW's "Write to Measurement File" stores relative-time
    waveforms: t0 = 1904-01-01 (LabVIEW's epoch, i.e. relative 0), flagged
    relative, the absolute start in NI_ExpStartTimeStamp."""
    from nptdms import ChannelObject, GroupObject, RootObject, TdmsWriter
    from nptdms.timestamp import TdmsTimestamp

    wf = {
        "wf_start_time": TdmsTimestamp(0, 0),
        "wf_start_offset": offset_s,
        "wf_increment": 0.001,
        "wf_samples": n,
        "wf_time_pref": "relative",
        "NI_ExpIsRelativeTime": True,
        "NI_ExpXDimension": "t",
        "NI_ChannelName": "",
        "unit_string": "kN",
    }
    if start_stamp:
        wf |= {"NI_ExpStartTimeStamp": EXP_START, "NI_ExpTimeStamp": EXP_START}
    rng = np.random.default_rng(3)
    q = rng.normal(50, 2, (4, n))
    chans = [ChannelObject("Untitled", f"Q{i}", q[i], properties=wf) for i in range(4)]
    chans.append(ChannelObject("Untitled", "V", np.full(n, 100.0), properties={**wf, "unit_string": "km/h"}))
    with TdmsWriter(str(path)) as w:
        w.write_segment([RootObject({"name": "lv"}), GroupObject("Untitled"), *chans])
    return q


LV_MAP = (
    '[source]\nformat = "tdms"\ngroup = "Untitled"\n[channels]\n'
    + "".join(f'{k} = {{ column = "Q{i}", unit = "kN" }}\n' for i, k in enumerate(FORCES))
    + 'speed = { column = "V", unit = "km/h" }\n'
)


def test_labview_relative_waveform_starts_at_NI_ExpStartTimeStamp_and_says_so(tmp_path: Path) -> None:
    raw = tmp_path / "lv_rel.tdms"
    q = _labview_waveforms(raw)
    meta, _ = _ingest(raw, LV_MAP, tmp_path / "camp")
    table = meta["tables"]["recording"]
    t0 = int(EXP_START.astype("datetime64[ns]").astype(np.int64))
    assert table["start_ns"] == t0 and table["end_ns"] == t0 + 1999 * 1_000_000
    assert "relative waveform" in table["time_source"]
    assert "NI_ExpStartTimeStamp 2026-05-12T08:00:00.25" in table["time_source"]
    run = tmp_path / "camp" / "runs" / "lv_rel"
    t = pq.read_table(run / "recording.parquet")
    np.testing.assert_array_equal(t["time_ns"].to_numpy(), t0 + np.arange(2000, dtype=np.int64) * 1_000_000)
    np.testing.assert_array_equal(t["Q_fL"].to_numpy(), q[1] * 1e3)
    from mcap.reader import make_reader

    with (run / "recording.mcap").open("rb") as f:
        times = [m.log_time for _s, _c, m in make_reader(f).iter_messages()]
    assert min(times) == t0


def test_labview_relative_waveform_without_a_start_stamp_counts_from_zero(tmp_path: Path) -> None:
    raw = tmp_path / "lv_nostart.tdms"
    _labview_waveforms(raw, start_stamp=False, offset_s=0.5)
    meta, _ = _ingest(raw, LV_MAP, tmp_path / "camp")
    table = meta["tables"]["recording"]
    assert table["start_ns"] == 500_000_000
    assert "no NI_ExpStartTimeStamp: time from 0" in table["time_source"]


def test_relative_waveform_starting_before_zero_is_refused_naming_the_channel(tmp_path: Path) -> None:
    raw = tmp_path / "lv_pretrigger.tdms"
    _labview_waveforms(raw, start_stamp=False, offset_s=-0.2)  # 200 ms of pre-trigger samples
    _refuse(raw, LV_MAP, tmp_path / "camp", "lv_pretrigger.tdms", "Q0", "before 1970-01-01")


def test_csv_time_before_1970_is_refused_naming_the_column(tmp_path: Path) -> None:
    raw = tmp_path / "neg.csv"
    raw.write_text("t,F\n-0.002,1\n-0.001,2\n0.000,3\n")
    _refuse(
        raw,
        '[source]\ntime = { column = "t", unit = "s" }\n[channels]\nQ_fR = { column = "F", unit = "kN" }\n',
        tmp_path / "camp",
        "neg.csv",
        "channel 't'",
        "before 1970-01-01",
    )


def test_tdms_timestamp_after_2262_is_refused_naming_the_channel(tmp_path: Path) -> None:
    from nptdms import ChannelObject, TdmsWriter

    raw = tmp_path / "far.tdms"
    stamps = np.array(["2026-01-01T00:00:00", "2300-01-01T00:00:00"], dtype="datetime64[us]")
    with TdmsWriter(str(raw)) as w:
        w.write_segment([ChannelObject("G", "Stamp", stamps), ChannelObject("G", "F", np.arange(2.0))])
    _refuse(
        raw,
        '[source]\ntime = { column = "Stamp", unit = "s" }\n[channels]\nQ_fR = { column = "F", unit = "kN" }\n',
        tmp_path / "camp",
        "far.tdms",
        "channel 'Stamp'",
        "sample 1",
        "2262",
    )


def test_waveform_clock_beyond_2262_is_refused_naming_the_channel(tmp_path: Path) -> None:
    from nptdms import ChannelObject, TdmsWriter

    raw = tmp_path / "slowclock.tdms"
    wf = {
        "wf_start_time": np.datetime64("2026-01-01T00:00:00", "us"),
        "wf_increment": 1e9,
    }  # 32 years a sample
    with TdmsWriter(str(raw)) as w:
        w.write_segment([ChannelObject("G", "F", np.arange(10.0), properties=wf)])
    _refuse(
        raw,
        '[source]\n[channels]\nQ_fR = { column = "F", unit = "kN" }\n',
        tmp_path / "camp",
        "slowclock.tdms",
        "channel 'F'",
        "2262",
    )


# --- units the file declares ------------------------------------------------


def _mdf_with_units(path: Path, force_unit: str, speed_unit: str = "km/h") -> np.ndarray:
    from asammdf import MDF, Signal

    t = np.arange(500) * 0.001
    f = np.linspace(40, 60, 500)
    mdf = MDF(version="4.10")
    mdf.append(
        [
            Signal(f, t, name="FZ", unit=force_unit),
            Signal(np.full(500, 120.0), t, name="v", unit=speed_unit),
        ],
        acq_name="IWS",
    )
    mdf.save(path, overwrite=True)
    mdf.close()
    return f


MDF_MAP = '[source]\nformat = "mdf4"\n[channels]\nQ_fR = {{ column = "FZ"{unit} }}\nspeed = {{ column = "v", unit = "km/h" }}\n'


def test_map_unit_contradicting_the_mdf4_unit_warns_in_run_json_and_on_the_terminal(tmp_path: Path) -> None:
    raw = tmp_path / "units.mf4"
    f = _mdf_with_units(raw, "N")
    meta, stderr = _ingest(raw, MDF_MAP.format(unit=', unit = "kN"'), tmp_path / "camp")
    (w,) = [w for w in meta["warnings"] if "Q_fR" in w]
    for word in ("'kN'", "'N'", "column 'FZ'", "1000x apart", "--strict-units"):
        assert word in w, w
    assert w in stderr
    # the map's word is kept (the user may know better), and run.json says so
    values = pq.read_table(tmp_path / "camp" / "runs" / "units" / "recording.parquet")["Q_fR"].to_numpy()
    np.testing.assert_array_equal(values, f * 1e3)


def test_a_unit_the_table_does_not_know_contradicts_too(tmp_path: Path) -> None:
    raw = tmp_path / "furlongs.mf4"
    _mdf_with_units(raw, "furlongs")
    meta, _ = _ingest(raw, MDF_MAP.format(unit=', unit = "N"'), tmp_path / "camp")
    assert any("'furlongs'" in w and "does not know" in w for w in meta["warnings"]), meta["warnings"]


@pytest.mark.parametrize("how", ["option", "map key"])
def test_strict_units_makes_a_contradiction_an_error(tmp_path: Path, how: str) -> None:
    raw = tmp_path / "strict.mf4"
    _mdf_with_units(raw, "N")
    text = MDF_MAP.format(unit=', unit = "kN"')
    extra: tuple[str, ...] = ("--strict-units",)
    if how == "map key":
        text, extra = text.replace("[source]\n", "[source]\nstrict_units = true\n"), ()
    _refuse(raw, text, tmp_path / "camp", "strict.mf4", "channel 'Q_fR'", "'kN'", "'N'", extra=extra)


def test_spellings_of_the_same_unit_do_not_contradict(tmp_path: Path) -> None:
    raw = tmp_path / "spell.mf4"
    _mdf_with_units(raw, "KN", speed_unit="km/hr")
    meta, stderr = _ingest(raw, MDF_MAP.format(unit=', unit = "kN"'), tmp_path / "camp", "--strict-units")
    assert meta["warnings"] == [] and "warning" not in stderr


def test_a_map_without_unit_takes_the_files(tmp_path: Path) -> None:
    raw = tmp_path / "nounit.mf4"
    f = _mdf_with_units(raw, "kN")
    meta, _ = _ingest(raw, MDF_MAP.format(unit=""), tmp_path / "camp")
    ch = meta["tables"]["recording"]["channels"]["Q_fR"]
    assert ch["source_unit"] == "kN" and ch["unit"] == "N"
    values = pq.read_table(tmp_path / "camp" / "runs" / "nounit" / "recording.parquet")["Q_fR"].to_numpy()
    np.testing.assert_array_equal(values, f * 1e3)


def test_a_map_without_unit_and_a_file_without_one_is_refused(tmp_path: Path) -> None:
    raw = tmp_path / "none.mf4"
    _mdf_with_units(raw, "")
    _refuse(raw, MDF_MAP.format(unit=""), tmp_path / "camp", "channel 'Q_fR'", "missing 'unit'")


def test_a_map_without_unit_and_a_file_unit_of_the_wrong_kind_is_refused(tmp_path: Path) -> None:
    raw = tmp_path / "wrongkind.mf4"
    _mdf_with_units(raw, "km/h")
    _refuse(raw, MDF_MAP.format(unit=""), tmp_path / "camp", "channel 'Q_fR'", "is a speed")


def test_tdms_unit_string_contradicting_the_map_warns(tmp_path: Path) -> None:
    raw = tmp_path / "lv_units.tdms"
    _labview_waveforms(raw)  # unit_string = "kN" on the forces
    meta, _ = _ingest(
        raw, LV_MAP.replace('column = "Q2", unit = "kN"', 'column = "Q2", unit = "N"'), tmp_path / "c"
    )
    assert [w for w in meta["warnings"] if "unit" in w] == [
        "channel 'Q_rR': the map says unit 'N', the file declares 'kN' for column 'Q2' (1000x apart); "
        "the map's unit was used (--strict-units makes this an error)"
    ]


def test_csv_header_unit_contradicting_the_map_warns(tmp_path: Path) -> None:
    raw = tmp_path / "hdr.csv"
    raw.write_text("t [ms],QAD [N]\n0,1\n1,2\n")
    meta, _ = _ingest(
        raw,
        '[source]\ntime = { column = "t [ms]", unit = "s" }\n[channels]\nQ_fR = { column = "QAD [N]", unit = "kN" }\n',
        tmp_path / "camp",
    )
    assert any("channel 'Q_fR'" in w and "1000x" in w for w in meta["warnings"])
    assert any("channel 't [ms]'" in w and "time unit 's'" in w for w in meta["warnings"])


# --- MDF4 value-to-text channels --------------------------------------------


def test_mdf4_text_table_channels_keep_their_raw_values(tmp_path: Path) -> None:
    from asammdf import MDF, Signal

    t = np.arange(10) * 0.01
    status = np.array([0, 1, 2, 1, 0, 200, 1, 2, 0, 1], dtype=np.uint8)  # 200: not in the table
    v2t = {
        "val_0": 0,
        "text_0": b"OFF",
        "val_1": 1,
        "text_1": b"ON",
        "val_2": 2,
        "text_2": b"FAULT",
        "default": b"",
    }
    level = np.array([0.2, 1.0, 7.5, 1.2, 0.1, 0.3, 1.4, 9.0, 0.0, 0.7])
    r2t = {
        "lower_0": 0,
        "upper_0": 0.5,
        "text_0": b"low",
        "lower_1": 0.5,
        "upper_1": 1.5,
        "text_1": b"mid",
        "default": b"",
    }
    raw = tmp_path / "status.mf4"
    mdf = MDF(version="4.10")
    mdf.append(
        [
            Signal(np.linspace(40, 60, 10), t, name="FZ", unit="kN"),
            Signal(status, t, name="Status", conversion=v2t),
            Signal(level, t, name="Level", conversion=r2t),
        ],
        acq_name="IWS",
    )
    mdf.save(raw, overwrite=True)
    mdf.close()
    meta, _ = _ingest(raw, '[source]\n[channels]\nQ_fR = { column = "FZ", unit = "kN" }\n', tmp_path / "camp")
    t_ = pq.read_table(tmp_path / "camp" / "runs" / "status" / "recording.parquet")
    assert t_["Status"].to_pylist()[4:6] == ["OFF", ""]
    np.testing.assert_array_equal(t_["Status.raw"].to_numpy(), status)
    assert t_["Level"].to_pylist()[:3] == ["low", "mid", ""]
    np.testing.assert_array_equal(t_["Level.raw"].to_numpy(), level)
    tables = meta["source_attributes"]["mdf_text_tables"]
    assert tables["IWS/Status"] == {
        "columns": ["Status"],
        "raw_columns": ["Status.raw"],
        "conversion": "value to text",
        "table": [[0.0, "OFF"], [1.0, "ON"], [2.0, "FAULT"]],
        "default": "",
    }
    assert tables["IWS/Level"]["conversion"] == "value range to text"
    assert tables["IWS/Level"]["table"] == [[0.0, 0.5, "low"], [0.5, 1.5, "mid"]]


def test_mcap_log_time_after_2262_is_refused_naming_the_topic(tmp_path: Path) -> None:
    from mcap.writer import Writer

    raw = tmp_path / "far.mcap"
    with raw.open("wb") as f:
        w = Writer(f)
        w.start("", "other-tool")
        cid = w.register_channel("/iws", "json", w.register_schema("T", "jsonschema", b'{"type":"object"}'))
        for i, t in enumerate([1_000, 2_000, 2**64 - 5]):  # a valid uint64 log time, beyond int64 ns
            w.add_message(cid, t, json.dumps({"q": 1.0 + i}).encode(), t)
        w.finish()
    _refuse(
        raw,
        '[source]\ntopic = "/iws"\n[channels]\nQ_fR = { column = "q", unit = "kN" }\n',
        tmp_path / "camp",
        "far.mcap",
        "channel '/iws'",
        "2262",
    )


def test_mdf4_master_beyond_int64_ns_is_refused_naming_the_group(tmp_path: Path) -> None:
    from asammdf import MDF, Signal

    raw = tmp_path / "farmaster.mf4"
    mdf = MDF(version="4.10")
    mdf.append([Signal(np.arange(3.0), np.array([0.0, 1.0, 1e10]), name="FZ", unit="kN")], acq_name="IWS")
    mdf.save(raw, overwrite=True)
    mdf.close()
    _refuse(raw, MDF_MAP.format(unit="").split("speed")[0], tmp_path / "camp", "'IWS'", "record 2", "int64")
