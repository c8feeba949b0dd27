"""What a new user trips over with files trackforce has never seen (a CSV
written by hand with ';' and decimal commas, units in its header, another
encoding; an MDF4 with prefixed channel names in two groups): each mistake
in the map is refused with exit 2 and one line that names the file, the
channel and the fix, and nothing is left behind; the corrected map ingests."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from trackforce.cli import app

runner = CliRunner()

CSV_MAP = """[source]
format = "csv"
delimiter = ";"
decimal = ","
time = { column = "Zeit [s]", unit = "s" }

[channels]
Q_fR = { column = "Kraft_VR [kN]", unit = "kN" }
Q_fL = { column = "Kraft_VL [kN]", unit = "kN" }
Q_rR = { column = "Kraft_HR [kN]", unit = "kN" }
Q_rL = { column = "Kraft_HL [kN]", unit = "kN" }
speed = { column = "Geschw [km/h]", unit = "km/h" }
odometer = { column = "Weg [m]", unit = "m" }

[run]
start_chainage_m = 1000.0
"""

MDF_MAP = """[source]
format = "mdf4"

[channels]
Q_fR = { column = "IWS.Q_VR", unit = "kN" }
Q_fL = { column = "IWS.Q_VL", unit = "kN" }
Q_rR = { column = "IWS.Q_HR", unit = "kN" }
Q_rL = { column = "IWS.Q_HL", unit = "kN" }
speed = { column = "Speed", unit = "km/h", group = "iws" }
odometer = { column = "Odo", unit = "m" }

[run]
start_chainage_m = 0.0
"""


def _csv_rows(n: int = 2000, fs: float = 500.0) -> list[str]:
    """A DAQ's export: ';' between cells, decimal commas, units in the header."""
    rng = np.random.default_rng(4)
    lines = [
        "Zeit [s];Kraft_VR [kN];Kraft_VL [kN];Kraft_HR [kN];Kraft_HL [kN];Geschw [km/h];Weg [m];Temp [°C]"
    ]
    for i in range(n):
        f = 60.0 + rng.normal(0, 0.3, 4)
        cells = [f"{i / fs:.3f}", *(f"{q:.3f}" for q in f), "120.00", f"{i / fs * 120 / 3.6:.3f}", "21.5"]
        lines.append(";".join(c.replace(".", ",") for c in cells))
    return lines


def _ingest(raw: Path, map_text: str, out: Path, name: str = "map.toml") -> tuple[int, str]:
    m = raw.parent / name
    m.write_text(map_text, encoding="utf-8")
    res = runner.invoke(app, ["ingest", str(raw), "--map", str(m), "--out", str(out), "--quiet"])
    return res.exit_code, res.output


def _refused(code: int, output: str, out: Path, words: list[str]) -> None:
    assert code == 2, output
    lines = [line for line in output.splitlines() if line.strip()]
    assert len(lines) == 1 and "Traceback" not in output, output
    for w in words:
        assert w in lines[0], (w, lines[0])
    assert not out.exists()


@pytest.fixture()
def csv_file(tmp_path: Path) -> Path:
    raw = tmp_path / "messung.csv"
    raw.write_text("\n".join(_csv_rows()) + "\n", encoding="utf-8")
    return raw


def test_hand_written_semicolon_decimal_comma_csv_ingests(csv_file: Path, tmp_path: Path) -> None:
    code, output = _ingest(csv_file, CSV_MAP, tmp_path / "camp")
    assert code == 0, output
    assert (tmp_path / "camp" / "runs" / "messung" / "recording.parquet").exists()


@pytest.mark.parametrize(
    "old, new, words",
    [
        # the header's unit is part of the column's name
        (
            '"Kraft_VR [kN]", unit',
            '"Kraft_VR", unit',
            ["messung.csv", "Q_fR", 'write column = "Kraft_VR [kN]"'],
        ),
        ('"Zeit [s]"', '"zeit"', ["messung.csv", "'time'", 'write column = "Zeit [s]"']),
        # decimal comma without naming the delimiter: the default ',' cannot be both
        ('delimiter = ";"\n', "", ["map.toml", 'decimal = ","', 'set delimiter = ";"']),
    ],
)
def test_csv_map_mistakes_name_the_fix(
    old: str, new: str, words: list[str], csv_file: Path, tmp_path: Path
) -> None:
    assert old in CSV_MAP
    _refused(*_ingest(csv_file, CSV_MAP.replace(old, new), tmp_path / "camp"), tmp_path / "camp", words)


def test_latin1_csv_says_how_to_set_the_encoding(tmp_path: Path) -> None:
    raw = tmp_path / "messung.csv"
    raw.write_bytes(("\n".join(_csv_rows()) + "\n").encode("latin-1"))
    words = ["messung.csv", "not utf-8 text", 'encoding = "latin-1"', "[source]"]
    _refused(*_ingest(raw, CSV_MAP, tmp_path / "camp"), tmp_path / "camp", words)
    fixed = CSV_MAP.replace('decimal = ","\n', 'decimal = ","\nencoding = "latin-1"\n')
    code, output = _ingest(raw, fixed, tmp_path / "camp")
    assert code == 0, output


def test_latin1_reference_is_read_with_its_encoding(csv_file: Path, tmp_path: Path) -> None:
    ref = tmp_path / "tg.csv"
    rows = ["Kilometer;Höhe_L;Höhe_R"] + [
        f"{1 + i * 0.00025:.5f};0,1;0,2".replace(".", ",") for i in range(400)
    ]
    ref.write_bytes(("\n".join(rows) + "\n").encode("latin-1"))
    table = (
        '\n[reference]\nfile = "tg.csv"\ndelimiter = ";"\ndecimal = ","\n'
        'chainage = { column = "Kilometer", unit = "km" }\n'
        'left = { column = "Höhe_L", unit = "mm" }\nright = { column = "Höhe_R", unit = "mm" }\n'
    )
    words = ["tg.csv", "not utf-8 text", 'encoding = "latin-1"', "[reference]"]
    _refused(*_ingest(csv_file, CSV_MAP + table, tmp_path / "camp"), tmp_path / "camp", words)
    code, output = _ingest(csv_file, CSV_MAP + table + 'encoding = "latin-1"\n', tmp_path / "camp")
    assert code == 0, output
    assert (tmp_path / "camp" / "runs" / "messung" / "reference.parquet").exists()


def test_time_going_back_says_by_how_much(tmp_path: Path) -> None:
    rows = _csv_rows()
    cells = rows[801].split(";")
    cells[0] = "0,100"  # sample 800 at 1.600 s, after 1.598 s
    rows[801] = ";".join(cells)
    raw = tmp_path / "messung.csv"
    raw.write_text("\n".join(rows) + "\n", encoding="utf-8")
    words = ["messung.csv", "Zeit [s]", "non-monotonic timestamp at sample 800", "back by 1.498 s"]
    _refused(*_ingest(raw, CSV_MAP, tmp_path / "camp"), tmp_path / "camp", words)


@pytest.fixture()
def mdf_file(tmp_path: Path) -> Path:
    """Two channel groups (IWS at 500 Hz, GPS at 10 Hz) that both hold a
    'Speed'; force channels named with their group's prefix."""
    from asammdf import MDF, Signal

    n, fs = 3000, 500.0
    t = np.arange(n) / fs
    rng = np.random.default_rng(5)
    names = ["IWS.Q_VR", "IWS.Q_VL", "IWS.Q_HR", "IWS.Q_HL"]
    sigs = [Signal(60 + rng.normal(0, 0.2, n), t, name=nm, unit="kN") for nm in names]
    sigs += [
        Signal(np.full(n, 120.0), t, name="Speed", unit="km/h"),
        Signal(t * 33.3, t, name="Odo", unit="m"),
    ]
    mdf = MDF(version="4.10")
    mdf.append(sigs, comment="iws")
    tg = np.arange(0, n / fs, 0.1)
    mdf.append([Signal(np.full(tg.size, 120.0), tg, name="Speed", unit="km/h")], comment="gps")
    path = tmp_path / "odd.mf4"
    mdf.save(path, overwrite=True)
    return path


def test_mdf4_with_prefixed_names_in_two_groups_ingests(mdf_file: Path, tmp_path: Path) -> None:
    code, output = _ingest(mdf_file, MDF_MAP, tmp_path / "camp")
    assert code == 0, output


@pytest.mark.parametrize(
    "old, new, words",
    [
        # a channel named without its group's prefix
        (
            '"IWS.Q_VR"',
            '"Q_VR"',
            ["odd.mf4", "Q_fR", "not found in any group (gps, iws)", 'column = "IWS.Q_VR"'],
        ),
        # a column that two groups hold, no group said
        (', group = "iws"', "", ["map.toml", "speed", "several groups (gps, iws)", 'group = "gps"']),
        # a group named in another case than the file's
        ('group = "iws"', 'group = "IWS"', ["odd.mf4", "speed", "group 'IWS' not found (found: gps, iws)"]),
        # the map says csv, the file is an MDF4
        (
            'format = "mdf4"',
            'format = "csv"',
            ["odd.mf4", "format is 'csv' but the file is mdf4", 'format = "mdf4"'],
        ),
    ],
)
def test_mdf4_map_mistakes_name_the_fix(
    old: str, new: str, words: list[str], mdf_file: Path, tmp_path: Path
) -> None:
    assert old in MDF_MAP
    _refused(*_ingest(mdf_file, MDF_MAP.replace(old, new), tmp_path / "camp"), tmp_path / "camp", words)
