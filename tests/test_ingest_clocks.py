"""GNSS (and any other table) on another clock than the forces: a GNSS on GPS
time, 18 s ahead of the DAQ's clock, in another TDMS group, MDF4 channel
group, MCAP topic or CSV time column.  Without ``clock_offset_s`` in the map
it is refused (no overlap) with the offset that would align it; with it,
``gnss.parquet`` and ``recording.mcap`` hold the fixes on the force clock
(the file's own times kept as ``source_time_ns``), so the replay map and the
export put each fix where the train was at that moment."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
from conftest import assert_cli_refuses

from samples.simulate import SimConfig, synthesise_run

CFG = SimConfig(length_km=0.4, seed=8, speed_kmh=120.0)  # 12 s of recording
SHIFT_S = 18.0  # GPS time minus the DAQ clock (the GPS-UTC leap seconds, say)
FORCES = {"QFR": "Q_fR", "QFL": "Q_fL", "QRR": "Q_rR", "QRL": "Q_rL"}
CHANNELS = "\n".join(
    [
        "[channels]",
        *(f'{k} = {{ column = "{c}", unit = "kN" }}' for c, k in FORCES.items()),
        'speed = { column = "V", unit = "km/h" }',
        'tacho = { column = "PULSES", pulses_per_rev = 100, wheel_diameter_m = 0.92 }',
        'lat = { column = "LAT", unit = "deg"WHERE }',
        'lon = { column = "LON", unit = "deg"WHERE }',
        "[run]",
        "start_chainage_m = 1000.0",
    ]
)


@pytest.fixture(scope="module")
def data():
    return synthesise_run(CFG)


def _forces(data) -> dict[str, np.ndarray]:
    return {c: np.nan_to_num(data.forces_kn[k], nan=0.0) for c, k in FORCES.items()}


def write_csv(d: Path, data, shift_s: float) -> tuple[Path, str]:
    import pyarrow as pa
    import pyarrow.csv as pacsv

    n = data.t_s.size
    rows = np.searchsorted(data.t_s, data.gnss_t_s)  # a fix is written on the next force row
    keep = rows < n

    def sparse(x: np.ndarray) -> pa.Array:
        full = np.full(n, np.nan)
        full[rows[keep]] = x[keep]
        return pa.array(full, from_pandas=True)

    cols = {"Time": pa.array(np.round(data.t_s, 6))}
    cols |= {c: pa.array(np.round(x, 3)) for c, x in _forces(data).items()}
    cols |= {"V": pa.array(np.round(data.v_kmh, 3)), "PULSES": pa.array(data.pulses)}
    cols |= {
        "GTime": sparse(np.round(data.gnss_t_s + shift_s, 6)),
        "LAT": sparse(data.lat_deg),
        "LON": sparse(data.lon_deg),
    }
    raw = d / "rec.csv"
    pacsv.write_csv(pa.table(cols), raw)
    return raw, '[source]\ntime = { column = "Time", unit = "s" }\n' + CHANNELS.replace(
        "WHERE", ', time = "GTime"'
    )


def write_tdms(d: Path, data, shift_s: float) -> tuple[Path, str]:
    from nptdms import ChannelObject, GroupObject, TdmsWriter

    chans = [GroupObject("IWS"), GroupObject("GPS"), ChannelObject("IWS", "Time", data.t_s)]
    chans += [ChannelObject("IWS", c, x) for c, x in _forces(data).items()]
    chans += [ChannelObject("IWS", "V", data.v_kmh), ChannelObject("IWS", "PULSES", data.pulses)]
    chans += [
        ChannelObject("GPS", "GTime", data.gnss_t_s + shift_s),
        ChannelObject("GPS", "LAT", data.lat_deg),
        ChannelObject("GPS", "LON", data.lon_deg),
    ]
    raw = d / "rec.tdms"
    with TdmsWriter(str(raw)) as w:
        w.write_segment(chans)
    src = '[source]\nformat = "tdms"\ngroup = "IWS"\ntime = { column = "Time", unit = "s" }\n'
    return raw, src + CHANNELS.replace("WHERE", ', group = "GPS", time = "GTime"')


def write_mdf4(d: Path, data, shift_s: float) -> tuple[Path, str]:
    from asammdf import MDF, Signal

    mdf = MDF(version="4.10")
    sig = [Signal(x, data.t_s, name=c) for c, x in _forces(data).items()]
    sig += [Signal(data.v_kmh, data.t_s, name="V"), Signal(data.pulses, data.t_s, name="PULSES")]
    mdf.append(sig, acq_name="IWS")
    g = data.gnss_t_s + shift_s
    mdf.append([Signal(data.lat_deg, g, name="LAT"), Signal(data.lon_deg, g, name="LON")], acq_name="GPS")
    raw = d / "rec.mf4"
    mdf.save(raw, overwrite=True)
    mdf.close()
    return raw, '[source]\nformat = "mdf4"\ngroup = "IWS"\n' + CHANNELS.replace("WHERE", ', group = "GPS"')


def write_mcap(d: Path, data, shift_s: float) -> tuple[Path, str]:
    from mcap.writer import Writer

    f = _forces(data)
    msgs = []
    for i, t in enumerate(np.rint(data.t_s * 1e9).astype(np.int64)):
        body = {c: round(float(x[i]), 3) for c, x in f.items()}
        body |= {"V": round(float(data.v_kmh[i]), 3), "PULSES": int(data.pulses[i])}
        msgs.append((int(t), 0, json.dumps(body)))
    for i, t in enumerate(np.rint((data.gnss_t_s + shift_s) * 1e9).astype(np.int64)):
        msgs.append((int(t), 1, json.dumps({"LAT": float(data.lat_deg[i]), "LON": float(data.lon_deg[i])})))
    msgs.sort()
    raw = d / "rec.mcap"
    with raw.open("wb") as fh:
        w = Writer(fh)
        w.start()
        sid = w.register_schema("x", "jsonschema", b"{}")
        cids = [w.register_channel("/iws", "json", sid), w.register_channel("/gps", "json", sid)]
        for t, c, m in msgs:
            w.add_message(cids[c], t, m.encode(), t)
        w.finish()
    src = '[source]\nformat = "mcap"\ntopic = "/iws"\n'
    return raw, src + CHANNELS.replace("WHERE", ', topic = "/gps"')


WRITERS = {"csv": write_csv, "tdms": write_tdms, "mdf4": write_mdf4, "mcap": write_mcap}


def _map(d: Path, text: str) -> Path:
    (d / "map.toml").write_text(text)
    return d / "map.toml"


def _with_offset(text: str, offset: float) -> str:
    return text.replace('unit = "deg"', f'unit = "deg", clock_offset_s = {offset!r}')


def _ingest(d: Path, raw: Path, text: str) -> Path:
    from typer.testing import CliRunner

    from trackforce.cli import app

    args = ["ingest", str(raw), "--map", str(_map(d, text)), "--out", str(d / "camp"), "--quiet"]
    res = CliRunner().invoke(app, args)
    assert res.exit_code == 0, res.output
    return d / "camp" / "runs" / raw.stem


@pytest.mark.parametrize("fmt", list(WRITERS))
def test_a_gnss_on_another_clock_is_refused_without_and_put_on_the_force_clock_with_clock_offset_s(
    tmp_path: Path, fmt: str, data
) -> None:
    from typer.testing import CliRunner

    from schemas.limits import load_limits
    from trackforce.cli import app
    from trackforce.stages.export_tables import export_run
    from trackforce.stages.view_content import build_replay

    raw, text = WRITERS[fmt](tmp_path, data, SHIFT_S)
    # no offset in the map: 18 s on a 12 s run never meets the forces; the message gives the offset
    assert_cli_refuses(
        # --quiet: a read slower than 1 s (a loaded machine) would add a progress line
        ["ingest", str(raw), "--map", str(_map(tmp_path, text)), "--out", str(tmp_path / "c0"), "--quiet"],
        "table 'gnss' (lat, lon)",
        "does not overlap the forces",
        "clock_offset_s = 18",
    )
    run = _ingest(tmp_path, raw, _with_offset(text, SHIFT_S))
    meta = json.loads((run / "run.json").read_text())
    g = pq.read_table(run / meta["tables"]["gnss"]["file"])
    t0 = int(pq.read_table(run / "recording.parquet", columns=["time_ns"]).column("time_ns")[0].as_py())
    t = g.column("time_ns").to_numpy()
    fixes = data.gnss_t_s[: t.size]  # CSV: a fix after the last force row has no row to live on
    # the fixes on the force clock, the file's own times kept beside them
    np.testing.assert_allclose((t - t0) / 1e9, fixes - data.t_s[0], atol=1e-6)
    np.testing.assert_array_equal(g.column("source_time_ns").to_numpy() - t, int(SHIFT_S * 1e9))
    np.testing.assert_array_equal(g.column("lat").to_numpy(), data.lat_deg[: t.size])
    clock = meta["clocks"]["gnss"]
    assert clock["clock_offset_s"] == SHIFT_S and clock["coverage"] > 0.95
    assert abs(clock["start_offset_s"]) < 0.2 and not any("gnss" in w for w in meta["warnings"])
    # the MCAP copy: Foxglove's /gnss fixes at the force-clock times too
    from mcap.reader import make_reader

    with (run / "recording.mcap").open("rb") as f:
        log = [m.log_time for _s, c, m in make_reader(f).iter_messages(topics=["/gnss"])]
    np.testing.assert_array_equal(np.array(log, dtype=np.int64), t)
    # the replay map: each fix at the chainage the train had at its time (not 18 s = 600 m later)
    res = CliRunner().invoke(app, ["estimate", str(run)])
    assert res.exit_code == 0, res.output
    replay = build_replay(run, load_limits())
    assert replay.gnss is not None and replay.gnss.time_ns.size >= fixes.size - 1
    np.testing.assert_allclose(replay.gnss.time_ns / 1e9, fixes[: replay.gnss.time_ns.size], atol=1e-6)
    assert replay.forces is not None  # the run has its recording
    expected_ch = np.interp(replay.gnss.time_ns, replay.forces.time_ns, replay.forces.chainage_m)
    np.testing.assert_allclose(replay.gnss.chainage_m, expected_ch, atol=0.5)  # forces shown decimated
    assert replay.gnss.chainage_m[-1] - replay.gnss.chainage_m[0] > 300  # the fixes span the run
    # the export: the profile's lat/lon are the fixes at the profile's (force-clock) times
    x = export_run(run, load_limits(), "c", "2026-12-16T00:00:00Z")
    prof = x.tables["profiles"]
    lat = prof.column("lat").to_numpy(zero_copy_only=False)
    pt = pq.read_table(run / "profile.parquet", columns=["time_ns"]).column("time_ns").to_numpy()
    expected = np.interp((pt - t0) / 1e9, fixes - data.t_s[0], data.lat_deg[: fixes.size])
    ok = np.isfinite(lat.astype(float))
    assert ok.mean() > 0.8
    np.testing.assert_allclose(lat[ok].astype(float), expected[ok], atol=1e-9)


def test_a_gnss_partly_outside_the_forces_is_a_warning(tmp_path: Path, data) -> None:
    raw, text = write_csv(tmp_path, data, 4.0)  # 4 s late on a 12 s run: a third of it has no fix
    run = _ingest(tmp_path, raw, text)
    meta = json.loads((run / "run.json").read_text())
    assert 0.5 < meta["clocks"]["gnss"]["coverage"] < 0.75
    assert any("table 'gnss' (lat, lon) covers" in w and "clock_offset_s" in w for w in meta["warnings"])


@pytest.mark.parametrize(
    ("edit", "words"),
    [
        (
            lambda t: t.replace('"LAT", unit = "deg"', '"LAT", unit = "deg", clock_offset_s = 18.0'),
            ["lat 18 s, lon none"],
        ),
        (
            lambda t: t.replace('"V", unit = "km/h"', '"V", unit = "km/h", clock_offset_s = 1.0'),
            ["on the force clock itself"],
        ),
        (lambda t: _with_offset(t, 1e9), ["outside 1970..2262", "the offset's sign"]),
        (lambda t: _with_offset(t, -18.0), ["does not overlap", "set clock_offset_s = 18 on lat and lon"]),
        (lambda t: _with_offset(t, float("nan")), ["finite"]),
        (lambda t: _with_offset(t, 1e12), ["plausible range"]),
    ],
)
def test_clock_offset_s_is_refused_where_it_cannot_mean_anything(tmp_path: Path, data, edit, words) -> None:
    raw, text = write_csv(tmp_path, data, SHIFT_S)
    assert_cli_refuses(
        [
            "ingest",
            str(raw),
            "--map",
            str(_map(tmp_path, edit(text))),
            "--out",
            str(tmp_path / "c"),
            "--quiet",
        ],
        *words,
    )


def test_a_vehicle_bus_offset_is_applied_before_it_goes_on_the_force_clock(tmp_path: Path, data) -> None:
    """speed on its own time column 5 s ahead: with clock_offset_s = 5 the resampled speed is the speed."""
    import pyarrow as pa
    import pyarrow.csv as pacsv

    n = data.t_s.size
    cols = {"Time": pa.array(np.round(data.t_s, 6))}
    cols |= {c: pa.array(np.round(x, 3)) for c, x in _forces(data).items()}
    cols |= {"VTime": pa.array(np.round(data.t_s + 5.0, 6)), "V": pa.array(np.round(data.v_kmh, 3))}
    raw = tmp_path / "rec.csv"
    pacsv.write_csv(pa.table(cols), raw)
    text = '[source]\ntime = { column = "Time", unit = "s" }\n[channels]\n' + "\n".join(
        f'{k} = {{ column = "{c}", unit = "kN" }}' for c, k in FORCES.items()
    )
    text += '\nspeed = { column = "V", unit = "km/h", time = "VTime", clock_offset_s = 5.0 }\n'
    run = _ingest(tmp_path, raw, text)
    speed = pq.read_table(run / "recording.parquet").column("speed").to_numpy()
    np.testing.assert_allclose(speed * 3.6, np.round(data.v_kmh, 3)[:n], atol=1e-9)
    meta = json.loads((run / "run.json").read_text())
    assert (
        meta["resampled"]["speed"]["clock_offset_s"] == 5.0 and meta["resampled"]["speed"]["coverage"] == 1.0
    )


def test_the_export_finds_a_gnss_that_lives_in_the_force_table(tmp_path: Path, data) -> None:
    """lat/lon on the force rows (NaN between fixes), no table of their own: the export
    still gives each profile row its position (it looked for gnss.parquet only)."""
    from typer.testing import CliRunner

    from schemas.limits import load_limits
    from trackforce.cli import app
    from trackforce.stages.export_tables import export_run

    raw, text = write_csv(tmp_path, data, 0.0)
    text = text.replace(', time = "GTime"', "")
    run = _ingest(tmp_path, raw, text)
    assert "gnss" not in json.loads((run / "run.json").read_text())["tables"]
    res = CliRunner().invoke(app, ["estimate", str(run)])
    assert res.exit_code == 0, res.output
    lat = export_run(run, load_limits(), "c", "2026-12-16T00:00:00Z").tables["profiles"].column("lat")
    assert lat.null_count < 0.2 * len(lat)


@pytest.mark.parametrize("fmt", ["csv", "tdms", "mdf4", "mcap"])
def test_a_vehicle_bus_on_its_own_clock_goes_on_the_force_clock_by_clock_offset_s(
    tmp_path: Path, fmt: str
) -> None:
    """Speed and tacho in another group / topic / time column at 50 Hz, whose clock is
    30 s ahead: refused without the offset; with it, the same speed and tacho on the
    force clock as from a bus on the force clock itself."""
    from test_ingest_layouts import CFG as BUS_CFG
    from test_ingest_layouts import WRITERS as BUS_WRITERS

    bus = synthesise_run(BUS_CFG)
    shift = 30.0
    (tmp_path / "same").mkdir()
    (tmp_path / "ahead").mkdir()
    raw0, text0 = BUS_WRITERS[fmt](tmp_path / "same", bus, 50.0)
    raw1, text1 = BUS_WRITERS[fmt](tmp_path / "ahead", bus, 50.0, shift_s=shift)
    assert text0 == text1
    assert_cli_refuses(
        ["ingest", str(raw1), "--map", str(_map(tmp_path / "ahead", text1)), "--out", str(tmp_path / "c")]
        + ["--quiet"],
        "does not overlap the forces",
        "set clock_offset_s = 30",
    )
    offset = text1.replace('unit = "km/h"', 'unit = "km/h", clock_offset_s = 30.0').replace(
        "wheel_diameter_m = 0.92", "wheel_diameter_m = 0.92, clock_offset_s = 30.0"
    )
    want = pq.read_table(_ingest(tmp_path / "same", raw0, text0) / "recording.parquet")
    run = _ingest(tmp_path / "ahead", raw1, offset)
    got = pq.read_table(run / "recording.parquet")
    for name in ("speed", "tacho"):
        np.testing.assert_allclose(got.column(name).to_numpy(), want.column(name).to_numpy(), atol=1e-6)
    meta = json.loads((run / "run.json").read_text())
    assert {meta["resampled"][c]["clock_offset_s"] for c in ("speed", "tacho")} == {shift}
    (home,) = {meta["resampled"][c]["from_table"] for c in ("speed", "tacho")}
    assert meta["clocks"][home]["clock_offset_s"] == shift and meta["clocks"][home]["coverage"] > 0.95
    src = pq.read_table(run / meta["tables"][home]["file"], columns=["time_ns", "source_time_ns"])
    np.testing.assert_array_equal(
        src.column("source_time_ns").to_numpy() - src.column("time_ns").to_numpy(), int(shift * 1e9)
    )


def test_an_unmapped_column_with_a_mapped_channels_name_is_kept_renamed(tmp_path: Path, data) -> None:
    """A CSV with a raw column 'speed' beside the mapped speed (from 'V'): nothing is dropped."""
    import pyarrow as pa
    import pyarrow.csv as pacsv

    cols = {"Time": pa.array(np.round(data.t_s, 6))}
    cols |= {c: pa.array(np.round(x, 3)) for c, x in _forces(data).items()}
    cols |= {"V": pa.array(np.round(data.v_kmh, 3)), "speed": pa.array(np.arange(data.t_s.size) % 7)}
    raw = tmp_path / "rec.csv"
    pacsv.write_csv(pa.table(cols), raw)
    text = '[source]\ntime = { column = "Time", unit = "s" }\n[channels]\n' + "\n".join(
        f'{k} = {{ column = "{c}", unit = "kN" }}' for c, k in FORCES.items()
    )
    run = _ingest(tmp_path, raw, text + '\nspeed = { column = "V", unit = "km/h" }\n')
    t = pq.read_table(run / "recording.parquet")
    np.testing.assert_array_equal(t.column("speed.unmapped").to_numpy(), np.arange(data.t_s.size) % 7)
    np.testing.assert_allclose(t.column("speed").to_numpy() * 3.6, np.round(data.v_kmh, 3), atol=1e-9)
    assert any(
        "kept as 'speed.unmapped'" in w for w in json.loads((run / "run.json").read_text())["warnings"]
    )
