"""DAQ layouts as they come off the train: speed and tacho on the vehicle bus
(another MCAP topic, TDMS group, MDF4 channel group, or CSV columns with
their own time), at the force rate on another clock and at 50 Hz.  Ingest
puts them on the force clock in ``recording.parquet``, keeps the originals
in their own table, records the clock offset, and estimate runs."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
from conftest import assert_cli_refuses  # noqa: E402

from ingest.force_clock import unwrap_counter
from samples.simulate import SimConfig, synthesise_run
from schemas.errors import InputFileError

CFG = SimConfig(length_km=0.25, seed=5, speed_kmh=120.0)
OFFSET_S = 0.0137  # the vehicle bus starts a little after the forces
PPR, WHEEL_M = 100, 0.92
FORCES = {"QFR": "Q_fR", "QFL": "Q_fL", "QRR": "Q_rR", "QRL": "Q_rL"}


def _bus(data, rate_hz: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(time [s], speed [km/h], pulse counter) of a vehicle bus at ``rate_hz``."""
    t = data.t_s
    tv = np.arange(t[0] + OFFSET_S, t[-1], 1.0 / rate_hz)
    v = np.interp(tv, t, data.v_kmh)
    pulses = np.floor(np.interp(tv, t, data.pulses.astype(np.float64))).astype(np.int64)
    return tv, v, pulses


def _forces(data) -> dict[str, np.ndarray]:
    return {col: np.nan_to_num(data.forces_kn[k], nan=0.0) for col, k in FORCES.items()}


def _channels(where_forces: str, where_bus: str, bus_time: str = "") -> str:
    t = f', time = "{bus_time}"' if bus_time else ""
    return "\n".join(
        [
            "[channels]",
            *(f'{k} = {{ column = "{c}", unit = "kN"{where_forces} }}' for c, k in FORCES.items()),
            f'speed = {{ column = "V", unit = "km/h"{where_bus}{t} }}',
            f'tacho = {{ column = "PULSES", pulses_per_rev = {PPR}, wheel_diameter_m = {WHEEL_M}{where_bus}{t} }}',
            "[run]",
            "start_chainage_m = 1000.0",
        ]
    )


def write_csv(d: Path, data, rate_hz: float, shift_s: float = 0.0) -> tuple[Path, str]:
    import pyarrow as pa
    import pyarrow.csv as pacsv

    tv, v, p = _bus(data, rate_hz)
    n = data.t_s.size
    rows = np.searchsorted(data.t_s, tv)  # the bus value lands on the next force row
    keep = np.concatenate([[True], np.diff(rows) > 0]) & (rows < n)
    rows, tv, v, p = rows[keep], tv[keep], v[keep], p[keep]

    def sparse(x: np.ndarray) -> pa.Array:
        full = np.full(n, np.nan)
        full[rows] = x
        return pa.array(full, from_pandas=True)

    cols = {"Time": pa.array(np.round(data.t_s, 6))}
    cols |= {c: pa.array(np.round(x, 3)) for c, x in _forces(data).items()}
    cols |= {"VTime": sparse(np.round(tv + shift_s, 6)), "V": sparse(np.round(v, 3)), "PULSES": sparse(p)}
    raw = d / "rec.csv"
    pacsv.write_csv(pa.table(cols), raw)
    return raw, '[source]\ntime = { column = "Time", unit = "s" }\n' + _channels("", "", "VTime")


def write_tdms(d: Path, data, rate_hz: float, shift_s: float = 0.0) -> tuple[Path, str]:
    from nptdms import ChannelObject, GroupObject, TdmsWriter

    tv, v, p = _bus(data, rate_hz)
    tv = tv + shift_s
    chans = [GroupObject("IWS"), GroupObject("VEH"), ChannelObject("IWS", "Time", data.t_s)]
    chans += [ChannelObject("IWS", c, x.astype(np.float32)) for c, x in _forces(data).items()]
    chans += [
        ChannelObject("VEH", "VTime", tv),
        ChannelObject("VEH", "V", v.astype(np.float32)),
        ChannelObject("VEH", "PULSES", p.astype(np.int32)),
    ]
    raw = d / "rec.tdms"
    with TdmsWriter(str(raw)) as w:
        w.write_segment(chans)
    src = '[source]\nformat = "tdms"\ngroup = "IWS"\ntime = { column = "Time", unit = "s" }\n'
    return raw, src + _channels("", ', group = "VEH"', "VTime")


def write_mdf4(d: Path, data, rate_hz: float, shift_s: float = 0.0) -> tuple[Path, str]:
    from asammdf import MDF, Signal

    tv, v, p = _bus(data, rate_hz)
    tv = tv + shift_s
    mdf = MDF(version="4.10")
    mdf.append(
        [Signal(x.astype(np.float32), data.t_s, name=c) for c, x in _forces(data).items()], acq_name="IWS"
    )
    mdf.append(
        [Signal(v.astype(np.float32), tv, name="V"), Signal(p.astype(np.uint32), tv, name="PULSES")],
        acq_name="VEH",
    )
    raw = d / "rec.mf4"
    mdf.save(raw, overwrite=True)
    mdf.close()
    return raw, '[source]\nformat = "mdf4"\ngroup = "IWS"\n' + _channels("", ', group = "VEH"')


def write_mcap(d: Path, data, rate_hz: float, shift_s: float = 0.0) -> tuple[Path, str]:
    from mcap.writer import Writer

    tv, v, p = _bus(data, rate_hz)
    tv = tv + shift_s
    raw = d / "rec.mcap"
    f = _forces(data)
    msgs = []
    for i, t in enumerate(np.rint(data.t_s * 1e9).astype(np.int64)):
        msgs.append((int(t), 0, json.dumps({c: round(float(x[i]), 3) for c, x in f.items()})))
    for i, t in enumerate(np.rint(tv * 1e9).astype(np.int64)):
        msgs.append((int(t), 1, json.dumps({"speed_kmh": round(float(v[i]), 3), "pulses": int(p[i])})))
    msgs.sort()
    with raw.open("wb") as fh:
        w = Writer(fh)
        w.start()
        sid = w.register_schema("x", "jsonschema", b"{}")
        cids = [w.register_channel("/iws/forces", "json", sid), w.register_channel("/vehicle", "json", sid)]
        for t, c, m in msgs:
            w.add_message(cids[c], t, m.encode(), t)
        w.finish()
    chans = (
        _channels("", ', topic = "/vehicle"').replace('"V"', '"speed_kmh"').replace('"PULSES"', '"pulses"')
    )
    return raw, '[source]\nformat = "mcap"\ntopic = "/iws/forces"\n' + chans


WRITERS = {"csv": write_csv, "tdms": write_tdms, "mdf4": write_mdf4, "mcap": write_mcap}


def _ingest(tmp: Path, raw: Path, map_text: str, *extra: str) -> Path:
    from typer.testing import CliRunner

    from trackforce.cli import app

    (tmp / "map.toml").write_text(map_text)
    args = ["ingest", str(raw), "--map", str(tmp / "map.toml"), "--out", str(tmp / "camp"), "--quiet", *extra]
    res = CliRunner().invoke(app, args)
    assert res.exit_code == 0, res.output
    return tmp / "camp" / "runs" / raw.stem


@pytest.mark.parametrize("rate_hz", [1000.0, 50.0])
@pytest.mark.parametrize("fmt", list(WRITERS))
def test_speed_and_tacho_on_another_bus_reach_the_estimator_on_the_force_clock(
    tmp_path: Path, fmt: str, rate_hz: float
) -> None:
    from typer.testing import CliRunner

    from trackforce.cli import app

    data = synthesise_run(CFG)
    raw, map_text = WRITERS[fmt](tmp_path, data, rate_hz)
    run = _ingest(tmp_path, raw, map_text)
    meta = json.loads((run / "run.json").read_text())
    main = pq.read_table(run / "recording.parquet")
    assert main.num_rows == data.t_s.size
    t = (main.column("time_ns").to_numpy() - main.column("time_ns").to_numpy()[0]) / 1e9
    speed = main.column("speed").to_numpy()
    tacho = main.column("tacho").to_numpy()
    (home,) = {e["from_table"] for e in meta["resampled"].values()}
    original = pq.read_table(run / meta["tables"][home]["file"])
    t_bus = (original.column("time_ns").to_numpy() - main.column("time_ns").to_numpy()[0]) / 1e9
    inside = (t >= t_bus[0]) & (t <= t_bus[-1])
    assert inside.mean() > 0.99 and np.isfinite(speed[inside]).all()
    assert np.isnan(speed[~inside]).all()  # outside the bus's span: no invented value
    # speed: linear in time between the bus samples, and on the same clock as the forces
    oracle = np.interp(t[inside], t_bus, original.column("speed").to_numpy())
    np.testing.assert_allclose(speed[inside], oracle, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(speed[inside] * 3.6, data.v_kmh[inside], atol=1.5)  # measured speed noise
    good = tacho[np.isfinite(tacho)]
    assert np.all(np.diff(good) >= 0)  # monotone counts
    true_pulses = data.pulses[np.isfinite(tacho)].astype(float)
    assert (
        np.abs(good - true_pulses).max() <= 1.0 + 0.5 * rate_hz**-1 * CFG.speed_kmh
    )  # within the bus's counts
    # the originals, untouched, in their own table, and what was done in run.json
    assert set(meta["resampled"]) == {"speed", "tacho"}
    _, v_bus, p_bus = _bus(data, rate_hz)
    assert original.num_rows == meta["tables"][home]["rows"] >= v_bus.size - 1
    np.testing.assert_array_equal(original.column("tacho").to_numpy()[:10], p_bus[:10])
    offset = meta["resampled"]["speed"]["start_offset_s"]
    assert offset == pytest.approx(OFFSET_S, abs=1e-6)
    assert meta["resampled"]["speed"]["coverage"] < 1.0 and any("covers" in w for w in meta["warnings"])
    assert meta["tables"]["recording"]["channels"]["tacho"]["resampled_from"] == home
    res = CliRunner().invoke(app, ["estimate", str(run)])
    assert res.exit_code == 0, res.output
    assert (run / "profile.parquet").exists()


def test_a_wrapping_tacho_counter_on_the_bus_is_unwrapped(tmp_path: Path) -> None:
    data = synthesise_run(CFG)
    data = replace(data, pulses=(data.pulses + 65_000) % 65_536)  # a 16-bit counter, wraps early in the run
    raw, map_text = write_csv(tmp_path, data, 50.0)
    assert_cli_refuses(
        ["ingest", str(raw), "--map", str(_write(tmp_path, map_text)), "--out", str(tmp_path / "c0")],
        "tacho counter goes back",
        "wrap",
    )
    run = _ingest(
        tmp_path, raw, map_text.replace("wheel_diameter_m = 0.92", "wheel_diameter_m = 0.92, wrap = 65536")
    )
    meta = json.loads((run / "run.json").read_text())
    assert meta["resampled"]["tacho"]["wraps"] == 1
    tacho = pq.read_table(run / "recording.parquet").column("tacho").to_numpy()
    good = tacho[np.isfinite(tacho)]
    assert np.all(np.diff(good) >= 0) and good[-1] > 65_536


def _write(d: Path, text: str) -> Path:
    (d / "map.toml").write_text(text)
    return d / "map.toml"


def test_a_bus_on_a_clock_that_never_meets_the_forces_is_refused(tmp_path: Path) -> None:
    data = synthesise_run(CFG)
    raw, map_text = write_csv(tmp_path, data, 50.0, shift_s=3600.0)  # the bus in another time origin
    assert_cli_refuses(
        ["ingest", str(raw), "--map", str(_write(tmp_path, map_text)), "--out", str(tmp_path / "c")],
        "does not overlap the forces",
        "clock offset",
    )
    assert not (tmp_path / "c" / "runs").exists() or not any((tmp_path / "c" / "runs").iterdir())


@pytest.mark.parametrize(
    ("counts", "wrap", "expected", "wraps"),
    [
        ([1, 2, 3], None, [1, 2, 3], 0),
        ([65534, 65535, 0, 1], 65536, [65534, 65535, 65536, 65537], 1),
        ([10, np.nan, 12], None, [10, np.nan, 12], 0),
        ([250, 5, 250, 5], 256, [250, 261, 506, 517], 2),
    ],
)
def test_unwrap_counter(counts, wrap, expected, wraps) -> None:
    out, n = unwrap_counter(np.array(counts, dtype=float), wrap, file="f", table="t")
    np.testing.assert_array_equal(out, np.array(expected, dtype=float))
    assert n == wraps


def test_unwrap_counter_refuses_a_step_back_that_is_no_wrap() -> None:
    with pytest.raises(InputFileError, match="goes back at sample 2"):
        unwrap_counter(np.array([100.0, 101.0, 60.0]), 256.0, file="f", table="t")


@pytest.fixture(scope="module")
def sims(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    from conftest import simulate_formats

    return simulate_formats(tmp_path_factory, ["csv", "tdms", "mdf4", "mcap"], seed=11, tag="layouts")


def _with_time(folder: Path, time_line: str, tmp: Path) -> Path:
    """The simulator's map with its [source] time (or group/topic default clock) replaced."""
    lines = [
        ln
        for ln in (folder / "channels.toml").read_text().splitlines()
        if not ln.startswith(("time =", "file ="))
    ]
    i = lines.index("[source]")
    lines.insert(i + 1, time_line)
    out = tmp / "map.toml"
    out.write_text("\n".join(lines) + "\n")
    return out


@pytest.mark.parametrize(("fmt", "unit"), [("mdf4", "s"), ("mcap", "ns"), ("tdms", "s")])
def test_a_unit_only_time_is_the_formats_own_clock(
    sims: dict[str, Path], tmp_path: Path, fmt: str, unit: str
) -> None:
    from conftest import RAW_NAME
    from typer.testing import CliRunner

    from trackforce.cli import app

    folder = sims[fmt]
    cmap = _with_time(folder, f'time = {{ unit = "{unit}" }}', tmp_path)
    raw = folder / RAW_NAME[fmt]
    res = CliRunner().invoke(
        app, ["ingest", str(raw), "--map", str(cmap), "--out", str(tmp_path / "c"), "--quiet"]
    )
    assert res.exit_code == 0, res.output
    meta = json.loads((tmp_path / "c" / "runs" / raw.stem / "run.json").read_text())
    assert meta["tables"]["recording"]["time_source"].startswith(f"{fmt} clock")


@pytest.mark.parametrize(
    ("fmt", "unit", "words"),
    [
        ("mdf4", "ns", ["contradicts the file", "master channel", "'s'"]),
        ("mcap", "s", ["contradicts the file", "log time", "'ns'"]),
        ("csv", "s", ["has none", "name the time column"]),
    ],
)
def test_a_unit_only_time_that_contradicts_the_format_is_refused(
    sims: dict[str, Path], tmp_path: Path, fmt: str, unit: str, words: list[str]
) -> None:
    from conftest import RAW_NAME

    folder = sims[fmt]
    cmap = _with_time(folder, f'time = {{ unit = "{unit}" }}', tmp_path)
    raw = folder / RAW_NAME[fmt]
    assert_cli_refuses(["ingest", str(raw), "--map", str(cmap), "--out", str(tmp_path / "c")], *words)


def _set_cycle_count(path: Path, group: int, new: int) -> int:
    """Write ``new`` into the cycle count of channel group ``group`` (as a
    damaged or badly closed file has it); returns the old count."""
    import struct

    from asammdf import MDF

    m = MDF(path)
    cg = m.groups[group].channel_group
    addr, old = int(cg.address), int(cg.cycles_nr)
    m.close()
    data = bytearray(path.read_bytes())
    assert data[addr : addr + 4] == b"##CG"
    links = struct.unpack_from("<Q", data, addr + 16)[0]
    at = addr + 24 + 8 * links + 8  # after the links: record id (8 bytes), then the cycle count
    assert struct.unpack_from("<Q", data, at)[0] == old
    struct.pack_into("<Q", data, at, new)
    path.write_bytes(bytes(data))
    return old


def test_mdf4_rows_beyond_the_cycle_count_are_not_lost_silently(
    sims: dict[str, Path], tmp_path: Path
) -> None:
    from conftest import RAW_NAME
    from typer.testing import CliRunner

    from trackforce.cli import app

    raw = tmp_path / RAW_NAME["mdf4"]
    raw.write_bytes((sims["mdf4"] / RAW_NAME["mdf4"]).read_bytes())
    cmap = _with_time(sims["mdf4"], "", tmp_path)
    old = _set_cycle_count(raw, 0, 3000)
    args = ["ingest", str(raw), "--map", str(cmap), "--out", str(tmp_path / "c")]
    assert_cli_refuses(args, "channel group 'IWS'", "counts 3000 records", f"hold {old}", "--best-effort")
    assert not (tmp_path / "c" / "runs").exists() or not any((tmp_path / "c" / "runs").iterdir())
    res = CliRunner().invoke(app, [*args, "--best-effort", "--quiet"])
    assert res.exit_code == 0, res.output
    assert f"hold {old} ({old - 3000} would not be read)" in res.output  # the warning, on stderr
    meta = json.loads((tmp_path / "c" / "runs" / raw.stem / "run.json").read_text())
    assert meta["tables"]["recording"]["rows"] == 3000
    assert any("best effort" in w and "'IWS'" in w for w in meta["warnings"])


def test_mdf4_a_cycle_count_beyond_the_data_is_refused_not_filled(
    sims: dict[str, Path], tmp_path: Path
) -> None:
    from conftest import RAW_NAME

    raw = tmp_path / RAW_NAME["mdf4"]
    raw.write_bytes((sims["mdf4"] / RAW_NAME["mdf4"]).read_bytes())
    cmap = _with_time(sims["mdf4"], "", tmp_path)
    old = _set_cycle_count(raw, 0, 9999)
    args = ["ingest", str(raw), "--map", str(cmap), "--out", str(tmp_path / "c")]
    assert_cli_refuses(args, "channel group 'IWS'", "counts 9999 records", f"only {old}", "truncated")


def test_the_reference_overlap_is_reported_and_none_is_refused(sims: dict[str, Path], tmp_path: Path) -> None:
    from conftest import RAW_NAME
    from typer.testing import CliRunner

    from trackforce.cli import app

    folder = sims["csv"]
    raw, ref = folder / RAW_NAME["csv"], folder / "reference.csv"
    good = _with_time(folder, 'time = { column = "Time", unit = "s" }', tmp_path)
    args = ["ingest", str(raw), "--reference", str(ref), "--out"]
    res = CliRunner().invoke(app, [*args, str(tmp_path / "a"), "--map", str(good)])
    assert res.exit_code == 0, res.output
    assert "overlaps" in res.output and "%" in res.output
    meta = json.loads((tmp_path / "a" / "runs" / raw.stem / "run.json").read_text())
    assert meta["reference"]["overlap_fraction"] > 0.95 and meta["reference"]["overlap_m"] > 150
    # the reference's km read as metres: 12.0..12.2 m against a recording at 12 km
    wrong = tmp_path / "wrong.toml"
    wrong.write_text(good.read_text().replace('column = "KM", unit = "km"', 'column = "KM", unit = "m"'))
    assert_cli_refuses(
        [*args, str(tmp_path / "b"), "--map", str(wrong)], "overlaps 0.0 m", "0.0 %", "--allow-no-overlap"
    )
    res = CliRunner().invoke(
        app, [*args, str(tmp_path / "b"), "--map", str(wrong), "--allow-no-overlap", "--quiet"]
    )
    assert res.exit_code == 0, res.output
    meta = json.loads((tmp_path / "b" / "runs" / raw.stem / "run.json").read_text())
    assert meta["reference"]["overlap_m"] == 0.0 and any("overlaps 0.0 m" in w for w in meta["warnings"])


def test_the_map_is_stored_once_per_run(sims: dict[str, Path], tmp_path: Path) -> None:
    from conftest import RAW_NAME
    from typer.testing import CliRunner

    from ingest.run_reader import load_run
    from trackforce.cli import app

    folder = sims["csv"]
    cmap = _with_time(folder, 'time = { column = "Time", unit = "s" }', tmp_path)
    comment = "# " + "c" * 200_000 + "\n"
    cmap.write_text(comment + cmap.read_text())
    raw = folder / RAW_NAME["csv"]
    res = CliRunner().invoke(
        app, ["ingest", str(raw), "--map", str(cmap), "--out", str(tmp_path / "c"), "--quiet"]
    )
    assert res.exit_code == 0, res.output
    run = tmp_path / "c" / "runs" / raw.stem
    assert (run / "channels.toml").read_text() == cmap.read_text()
    others = [p for p in run.iterdir() if p.name != "channels.toml"]
    assert len(others) >= 3 and all(b"c" * 1000 not in p.read_bytes() for p in others)
    meta = json.loads((run / "run.json").read_text())
    assert len(meta["channel_map"]["sha256"]) == 64
    assert load_run(run).channel_map.text == cmap.read_text()


def test_a_wrapping_tacho_on_the_force_clock_is_unwrapped_and_kept(tmp_path: Path) -> None:
    import pyarrow as pa
    import pyarrow.csv as pacsv

    data = synthesise_run(CFG)
    counter = (data.pulses + 65_000) % 65_536
    cols = {"Time": pa.array(np.round(data.t_s, 6))}
    cols |= {c: pa.array(np.round(x, 3)) for c, x in _forces(data).items()}
    cols |= {"V": pa.array(np.round(data.v_kmh, 2)), "PULSES": pa.array(counter)}
    raw = tmp_path / "rec.csv"
    pacsv.write_csv(pa.table(cols), raw)
    map_text = '[source]\ntime = { column = "Time", unit = "s" }\n' + _channels("", "")
    assert_cli_refuses(
        ["ingest", str(raw), "--map", str(_write(tmp_path, map_text)), "--out", str(tmp_path / "c0")],
        "tacho counter goes back",
        "wrap = N",
    )
    run = _ingest(
        tmp_path, raw, map_text.replace("wheel_diameter_m = 0.92", "wheel_diameter_m = 0.92, wrap = 65536")
    )
    main = pq.read_table(run / "recording.parquet")
    np.testing.assert_array_equal(main.column("tacho").to_numpy(), data.pulses + 65_000)
    np.testing.assert_array_equal(main.column("tacho_counter").to_numpy(), counter)
    assert json.loads((run / "run.json").read_text())["resampled"]["tacho"]["wraps"] == 1
