"""A new user's files that ingested without complaint but gave a wrong run,
or were refused with a message that sent them the wrong way: each case
here failed before its fix (the review of issue #11's user path)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from conftest import assert_cli_refuses  # noqa: E402
from typer.testing import CliRunner

from ingest.speed_check import MAX_RATIO, check_speed, speed_ratio
from schemas.errors import InputFileError
from trackforce.cli import app

runner = CliRunner()

MAP = """[source]
format = "csv"
time = { column = "t", unit = "s" }

[channels]
Q_fR = { column = "qfr", unit = "kN" }
Q_fL = { column = "qfl", unit = "kN" }
Q_rR = { column = "qrr", unit = "kN" }
Q_rL = { column = "qrl", unit = "kN" }
speed = { column = "v", unit = "km/h" }
odometer = { column = "odo", unit = "m" }

[run]
start_chainage_m = 1000.0
"""


def _rows(
    v_kmh: float, written_speed: float, n: int = 2000, fs: float = 500.0, odo_per_m: float = 1.0
) -> list[str]:
    """Forces, ``written_speed`` in the speed column, the odometer of ``v_kmh``
    (``odo_per_m`` odometer units per metre)."""
    rng = np.random.default_rng(3)
    lines = ["t,qfr,qfl,qrr,qrl,v,odo"]
    for i in range(n):
        f = 60.0 + rng.normal(0, 0.3, 4)
        cells = [
            f"{i / fs:.3f}",
            *(f"{q:.3f}" for q in f),
            f"{written_speed:.3f}",
            f"{i / fs * v_kmh / 3.6 * odo_per_m:.7g}",
        ]
        lines.append(",".join(cells))
    return lines


def _files(tmp_path: Path, lines: list[str], map_text: str) -> tuple[list[str], Path]:
    """messung.csv and map.toml in ``tmp_path``: (the ingest command's arguments, the campaign)."""
    raw = tmp_path / "messung.csv"
    raw.write_text("\n".join(lines) + "\n", encoding="utf-8")
    m = tmp_path / "map.toml"
    m.write_text(map_text, encoding="utf-8")
    out = tmp_path / "camp"
    return ["ingest", str(raw), "--map", str(m), "--out", str(out), "--quiet"], out


def _ingest(tmp_path: Path, lines: list[str], map_text: str) -> tuple[int, str, Path]:
    args, out = _files(tmp_path, lines, map_text)
    res = runner.invoke(app, args)
    return res.exit_code, res.output, out


def _refuses(args: list[str], out: Path, words: list[str]) -> None:
    """Exit 2, one line holding every one of ``words``, and no campaign left behind."""
    assert_cli_refuses(args, *words)
    assert not out.exists()


@pytest.mark.parametrize(
    "written, map_unit, words",
    [
        # m/s in the file, km/h in the map: a third of the speed, half the run masked as "low speed"
        (120 / 3.6, "km/h", ['set unit = "m/s" on speed', "x0.278", "odometer"]),
        # km/h in the file, m/s in the map
        (120.0, "m/s", ['set unit = "km/h" on speed', "x3.6"]),
    ],
)
def test_a_speed_channel_in_another_unit_than_the_map_says_is_refused_naming_the_unit(
    tmp_path: Path, written: float, map_unit: str, words: list[str]
) -> None:
    map_text = MAP.replace('unit = "km/h"', f'unit = "{map_unit}"')
    _refuses(
        *_files(tmp_path, _rows(120.0, written), map_text),
        ["messung.csv", "channel 'speed'", "column 'v'", *words],
    )


def test_an_odometer_in_km_mapped_as_m_is_refused_naming_the_odometer(tmp_path: Path) -> None:
    words = ["messung.csv", "channel 'odometer'", "column 'odo' read as m", 'set unit = "km" on odometer']
    _refuses(*_files(tmp_path, _rows(120.0, 120.0, odo_per_m=1e-3), MAP), words)


def test_a_speed_channel_that_agrees_with_the_odometry_ingests(tmp_path: Path) -> None:
    # 3 % off (a worn wheel, a nominal diameter): not a unit mistake
    code, output, out = _ingest(tmp_path, _rows(120.0, 120.0 * 1.03), MAP)
    assert code == 0, output
    assert (out / "runs" / "messung" / "recording.parquet").is_file()


def test_speed_check_tolerates_dropouts_and_standstill_and_names_a_dead_odometer() -> None:
    t = np.arange(0, 20_000_000_001, 10_000_000)
    d = 20.0 * t / 1e9
    v = np.full(t.size, 20.0)
    v[100:300] = np.nan  # a dropout: those intervals are left out, not counted as standstill
    by_speed, by_odo = speed_ratio(t, v, d) or (0.0, 0.0)
    assert by_speed == pytest.approx(by_odo, rel=1e-6)
    check_speed({"speed": v, "odometer": d}, t, None, None, "f.csv")
    # standing still (under 50 m on both): nothing to compare
    assert speed_ratio(t, np.zeros(t.size), np.zeros(t.size)) is None
    # a tacho that never counts under a moving train: the tacho is named, not the speed
    with pytest.raises(InputFileError, match="the odometer counts 0 m where speed travels 400 m"):
        check_speed({"speed": np.full(t.size, 20.0), "odometer": np.zeros(t.size)}, t, None, None, "f.csv")
    with pytest.raises(InputFileError, match="column 'speed' travels 486 m where the odometer counts 360 m"):
        check_speed({"speed": v * (MAX_RATIO + 0.1), "odometer": d}, t, None, None, "f.csv")


def _plain_rows() -> list[str]:
    return _rows(120.0, 120.0)


def _table(out: Path) -> dict[str, np.ndarray]:
    import pyarrow.parquet as pq

    t = pq.read_table(out / "runs" / "messung" / "recording.parquet")
    return {c: t.column(c).to_numpy() for c in t.column_names}


def _same_as_plain(tmp_path: Path, out: Path) -> None:
    """The run in ``out`` holds what the plain file (no preamble, no units row) gives."""
    (tmp_path / "plain").mkdir()
    code, output, plain = _ingest(tmp_path / "plain", _plain_rows(), MAP)
    assert code == 0, output
    a, b = _table(out), _table(plain)
    assert a.keys() == b.keys()
    for c in a:
        np.testing.assert_array_equal(a[c], b[c])


@pytest.mark.parametrize("chunk", [None, "300"])
def test_csv_with_a_preamble_before_the_header_ingests_with_skip_rows(
    tmp_path: Path, chunk: str | None
) -> None:
    lines = ["# QuantumX export", "# 2026-05-12 10:00:00", *_plain_rows()]
    # refused, naming the key and the count that fix it
    _refuses(
        *_files(tmp_path, lines, MAP),
        ["messung.csv", "line 3", "2 line(s) before the header", "set skip_rows = 2"],
    )
    args, out = _files(tmp_path, lines, MAP.replace('format = "csv"', 'format = "csv"\nskip_rows = 2'))
    res = runner.invoke(app, args + (["--chunk-rows", chunk] if chunk else []))
    assert res.exit_code == 0, res.output
    _same_as_plain(tmp_path, out)


@pytest.mark.parametrize("chunk", [None, "300"])
def test_csv_with_a_line_of_units_under_the_header_ingests_with_units_row(
    tmp_path: Path, chunk: str | None
) -> None:
    lines = _plain_rows()
    lines.insert(1, "s,kN,kN,kN,kN,km/h,m")
    words = ["messung.csv", "value 'kN' is not a number", "set units_row = true in [source]"]
    _refuses(*_files(tmp_path, lines, MAP), words)
    # the units row is the file's declared unit: the map may leave the forces' unit out
    no_units = MAP.replace(', unit = "kN"', "").replace('format = "csv"', 'format = "csv"\nunits_row = true')
    args, out = _files(tmp_path, lines, no_units)
    res = runner.invoke(app, args + (["--chunk-rows", chunk] if chunk else []))
    assert res.exit_code == 0, res.output
    _same_as_plain(tmp_path, out)


@pytest.mark.parametrize(
    "map_edit, words",
    [
        ("skip_rows = -1", ["skip_rows must be a whole number of lines"]),
        ("units_row = 1", ["units_row must be true or false"]),
    ],
)
def test_bad_skip_rows_and_units_row_are_refused(tmp_path: Path, map_edit: str, words: list[str]) -> None:
    map_text = MAP.replace('format = "csv"', f'format = "csv"\n{map_edit}')
    _refuses(*_files(tmp_path, _plain_rows(), map_text), ["map.toml", *words])


@pytest.mark.parametrize("delimiter", ["\t", ";"])
def test_a_csv_in_another_delimiter_than_the_map_says_names_the_one_it_holds(
    tmp_path: Path, delimiter: str
) -> None:
    lines = [line.replace(",", delimiter) for line in _plain_rows()]
    shown = "\\t" if delimiter == "\t" else delimiter
    _refuses(*_files(tmp_path, lines, MAP), ["messung.csv", f'set delimiter = "{shown}" in [source]'])


@pytest.mark.parametrize("fmt_line", ['format = "csv"\n', ""])
def test_a_gzip_compressed_csv_is_refused_as_compressed_not_as_a_bad_delimiter(
    tmp_path: Path, fmt_line: str
) -> None:
    import gzip

    raw = tmp_path / "messung.csv.gz"
    raw.write_bytes(gzip.compress(("\n".join(_plain_rows()) + "\n").encode()))
    m = tmp_path / "map.toml"
    m.write_text(MAP.replace('format = "csv"\n', fmt_line), encoding="utf-8")
    out = tmp_path / "camp"
    args = ["ingest", str(raw), "--map", str(m), "--out", str(out), "--quiet"]
    _refuses(args, out, ["messung.csv.gz", "gzip-compressed", "gunzip"])


@pytest.mark.parametrize("chunk", [None, "300"])
def test_a_csv_cut_mid_line_is_refused_and_with_best_effort_ingests_every_whole_row(
    tmp_path: Path, chunk: str | None
) -> None:
    """A DAQ stopped mid-write (power lost, a copy cut off): the last line has
    no line end and fewer fields.  Refused, naming the line; ``--best-effort``
    ingests the rows before it and says what was not read."""
    lines = _plain_rows()
    text = "\n".join(lines) + "\n"
    cut = text[: text.rindex(",", 0, len(text) - 1) - 2]  # the last row cut inside its speed: 6 of 7 fields
    raw = tmp_path / "messung.csv"
    raw.write_text(cut, encoding="utf-8")
    whole_rows = cut.count("\n") - 1  # the header's line end is not a row's
    m = tmp_path / "map.toml"
    m.write_text(MAP, encoding="utf-8")
    out = tmp_path / "camp"
    args = ["ingest", str(raw), "--map", str(m), "--out", str(out), "--quiet"] + (
        ["--chunk-rows", chunk] if chunk else []
    )
    _refuses(args, out, ["messung.csv", f"the last line (line {whole_rows + 2})", "--best-effort"])
    res = runner.invoke(app, [*args, "--best-effort"])
    assert res.exit_code == 0, res.output
    assert "best effort: the last line" in res.output
    t = _table(out)
    assert t["time_ns"].size == whole_rows
    np.testing.assert_array_equal(t["time_ns"], np.arange(whole_rows) * 2_000_000)


def test_a_csv_whose_last_row_is_whole_but_has_no_line_end_is_not_damaged(tmp_path: Path) -> None:
    args, out = _files(tmp_path, _plain_rows(), MAP)
    (tmp_path / "messung.csv").write_text("\n".join(_plain_rows()), encoding="utf-8")  # no final line end
    res = runner.invoke(app, args)
    assert res.exit_code == 0, res.output
    assert "best effort" not in res.output
    assert _table(out)["time_ns"].size == 2000


def test_a_british_daq_in_mph_kgf_and_miles_ingests_the_same_run_as_in_si(
    sim_csv: Path, tmp_path: Path
) -> None:
    """Speed in mph, wheel loads as weights (kgf), time in ms, the GNSS in radians
    and the reference chainage in miles (a British recording train's units, an
    INS's angles: refused as unknown units before): the same recording, GNSS and
    reference as the SI files give."""
    import pyarrow as pa
    import pyarrow.csv as pacsv
    import pyarrow.parquet as pq

    def ingest(folder: Path, out: Path) -> Path:
        args = ["ingest", str(folder / "recording.csv"), "--map", str(folder / "channels.toml")]
        res = runner.invoke(app, [*args, "--out", str(out), "--run-id", "r", "--quiet"])
        assert res.exit_code == 0, res.output
        return out / "runs" / "r"

    uk = tmp_path / "uk"
    uk.mkdir()
    rec = pacsv.read_csv(sim_csv / "recording.csv")
    cols = {n: rec.column(n).to_numpy(zero_copy_only=False) for n in rec.column_names}
    cols["Time"] = np.round(cols["Time"] * 1e3).astype(np.int64)
    cols["GPS_Time"] = np.round(cols["GPS_Time"] * 1e3)  # the source's time unit (NaN off the fix rows)
    for q in ("QFR", "QFL", "QRR", "QRL"):
        cols[q] = cols[q] * 1e3 / 9.80665
    cols["V"] = cols["V"] / 3.6 / 0.44704
    for g in ("LAT", "LON"):
        cols[g] = np.radians(cols[g])
    pacsv.write_csv(pa.table(cols), uk / "recording.csv")
    ref = pacsv.read_csv(sim_csv / "reference.csv")
    km = ref.column("KM").to_numpy()
    pacsv.write_csv(ref.set_column(0, "KM", pa.array(km * 1e3 / 1609.344)), uk / "reference.csv")
    text = (sim_csv / "channels.toml").read_text()
    for old, new in [
        ('unit = "kN"', 'unit = "kgf"'),
        ('{ column = "V", unit = "km/h" }', '{ column = "V", unit = "mph" }'),
        ('{ column = "Time", unit = "s" }', '{ column = "Time", unit = "ms" }'),
        ('{ column = "KM", unit = "km" }', '{ column = "KM", unit = "mi" }'),
        ('unit = "deg"', 'unit = "rad"'),
    ]:
        assert old in text, old
        text = text.replace(old, new)
    (uk / "channels.toml").write_text(text)
    si, gb = ingest(sim_csv, tmp_path / "si"), ingest(uk, tmp_path / "gb")
    for name in ("recording.parquet", "gnss.parquet", "reference.parquet"):
        a, b = pq.read_table(si / name), pq.read_table(gb / name)
        assert a.column_names == b.column_names and a.num_rows == b.num_rows > 300
        for c in a.column_names:
            x, y = a.column(c).to_numpy(), b.column(c).to_numpy()
            if x.dtype.kind == "f":
                np.testing.assert_allclose(y, x, rtol=1e-12, atol=1e-9, err_msg=f"{name} {c}")
            else:
                np.testing.assert_array_equal(y, x, err_msg=f"{name} {c}")


@pytest.mark.parametrize("command", ["estimate", "calibrate"])
def test_a_campaign_given_where_a_run_folder_is_needed_names_its_runs(campaign: Path, command: str) -> None:
    """``estimate CAMPAIGN`` said only "not a run folder (make one with trackforce
    ingest)", sending the user to ingest what they had ingested."""
    assert_cli_refuses(
        [command, str(campaign)],
        "a campaign folder, not a run folder",
        str(campaign / "runs" / "a160"),
        str(campaign / "runs" / "b120"),
    )
