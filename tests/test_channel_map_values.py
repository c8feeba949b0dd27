"""Every key of the channel map, given NaN, infinity or a value of the wrong
type, is refused at ingest: exit 2, one line naming the key and the value,
never a traceback, never a run ingested with it."""

from __future__ import annotations

from pathlib import Path

import pytest
from conftest import assert_cli_refuses  # noqa: E402

CSV = "t,QFR,QFL,QRR,QRL,V,P\n" + "".join(
    f"{i / 1000:.3f},{50 + i % 3},{50},{50},{50},{100.0},{i // 2}\n" for i in range(40)
)
REF = "KM,L,R\n" + "".join(f"{1 + i / 4000:.6f},0.1,0.2\n" for i in range(20))
# section -> key -> its TOML value (None: the key is left out)
MAP: dict[str, dict[str, str | None]] = {
    "source": {
        "format": '"csv"',
        "time": '{ column = "t", unit = "s" }',
        "delimiter": '","',
        "decimal": '"."',
        "encoding": '"utf-8"',
        "group": None,
        "topic": None,
    },
    "channels": {
        "Q_fR": '{ column = "QFR", unit = "kN" }',
        "Q_fL": '{ column = "QFL", unit = "kN" }',
        "Q_rR": '{ column = "QRR", unit = "kN" }',
        "Q_rL": '{ column = "QRL", unit = "kN" }',
        "speed": '{ column = "V", unit = "km/h" }',
        "tacho": '{ column = "P", pulses_per_rev = 100, wheel_diameter_m = 0.92 }',
    },
    "run": {
        "line": '"L1"',
        "track": '"1"',
        "direction": '"increasing"',
        "start_chainage_m": "1000.0",
        "iws_offset_m": "0.0",
        "date": '"2024-05-01"',
        "vehicle": '"v"',
        "operator": '"o"',
        "notes": '"n"',
    },
    "reference": {
        "file": '"ref.csv"',
        "format": '"csv"',
        "chainage": '{ column = "KM", unit = "km" }',
        "left": '{ column = "L", unit = "mm" }',
        "right": '{ column = "R", unit = "mm" }',
        "delimiter": '","',
        "decimal": '"."',
    },
}
# keys inside the tables above: [source] time.*, every channel's keys
INNER = {
    ("source", "time"): ["column", "unit"],
    ("channels", "tacho"): [
        "column",
        "unit",
        "group",
        "topic",
        "time",
        "pulses_per_rev",
        "wheel_diameter_m",
        "wrap",
    ],
    ("channels", "speed"): ["column", "unit", "group", "topic", "time"],
    ("reference", "chainage"): ["column", "unit"],
}
BAD = {"nan": "nan", "inf": "inf", "table": "{ a = 1 }", "array": "[1, 2]", "bool": "true"}


def _render(override: tuple[str, str, str | None, str]) -> str:
    section, key, inner, value = override
    out = []
    for sec, keys in MAP.items():
        out.append(f"[{sec}]")
        for k, v in keys.items():
            if sec == section and k == key:
                if inner is None:
                    v = value
                else:
                    body = v.strip("{} ") if v else ""
                    parts = [p for p in body.split(", ") if p and not p.startswith(f"{inner} =")]
                    v = "{ " + ", ".join([*parts, f"{inner} = {value}"]) + " }"
            if v is not None:
                out.append(f"{k} = {v}")
    return "\n".join(out) + "\n"


CASES = [(s, k, None) for s, keys in MAP.items() for k in keys] + [
    (s, k, i) for (s, k), inner in INNER.items() for i in inner
]


@pytest.fixture(scope="module")
def files(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("mapvalues")
    (d / "rec.csv").write_text(CSV)
    (d / "ref.csv").write_text(REF)
    return d


def test_the_base_map_ingests(files: Path, tmp_path: Path) -> None:
    from typer.testing import CliRunner

    from trackforce.cli import app

    (files / "ok.toml").write_text(_render(("", "", None, "")))
    res = CliRunner().invoke(
        app,
        [
            "ingest",
            str(files / "rec.csv"),
            "--map",
            str(files / "ok.toml"),
            "--out",
            str(tmp_path),
            "--quiet",
        ],
    )
    assert res.exit_code == 0, res.output


@pytest.mark.parametrize("bad", list(BAD))
@pytest.mark.parametrize(
    ("section", "key", "inner"), CASES, ids=[f"{s}.{k}{'.' + i if i else ''}" for s, k, i in CASES]
)
def test_a_bad_map_value_is_refused_naming_key_and_value(
    files: Path, tmp_path: Path, section: str, key: str, inner: str | None, bad: str
) -> None:
    value = BAD[bad]
    text = _render((section, key, inner, value))
    m = tmp_path / "map.toml"
    m.write_text(text)
    name = inner or key
    shown = {
        "nan": "nan",
        "inf": "inf",
        "-inf": "-inf",
        "table": "{'a': 1}",
        "array": "[1, 2]",
        "bool": "True",
    }[bad]
    if (
        bad == "table"
        and inner is None
        and (section == "channels" or key in ("time", "chainage", "left", "right"))
    ):
        words = ["unknown key", "'a'", key]  # a table where a table belongs: its unknown key is named
    else:
        words = [name, shown]
    assert_cli_refuses(
        ["ingest", str(files / "rec.csv"), "--map", str(m), "--out", str(tmp_path / "c")], *words
    )
    assert not (tmp_path / "c" / "runs").exists() or not any((tmp_path / "c" / "runs").iterdir())
