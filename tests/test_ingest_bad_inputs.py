"""Bad inputs through the CLI: exit 2, one line naming file / channel /
position, and no run folder or campaign folder left behind.  Truncated
binary files either refuse or keep exactly the readable part and say so."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
from conftest import RAW_NAME, simulate_formats
from typer.testing import CliRunner

from trackforce.cli import app

runner = CliRunner()
RAW = RAW_NAME


@pytest.fixture(scope="module")
def sims(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    return simulate_formats(tmp_path_factory, list(RAW), seed=5, tag="bad")


def _case(
    tmp: Path,
    sim: Path,
    fmt: str,
    *,
    raw: bytes | None = None,
    map_edit: tuple[str, str] | None = None,
    ref: bytes | None = None,
    extra: tuple[str, ...] = (),
) -> tuple[int, str, Path]:
    work = tmp / "in"
    work.mkdir(parents=True)
    name = RAW[fmt]
    (work / name).write_bytes(raw if raw is not None else (sim / name).read_bytes())
    text = (sim / "channels.toml").read_text()
    if map_edit:
        assert map_edit[0] in text, map_edit
        text = text.replace(map_edit[0], map_edit[1])
    (work / "channels.toml").write_text(text)
    (work / "reference.csv").write_bytes(ref if ref is not None else (sim / "reference.csv").read_bytes())
    campaign = tmp / "camp"
    result = runner.invoke(
        app,
        [
            "ingest",
            str(work / name),
            "--map",
            str(work / "channels.toml"),
            "--out",
            str(campaign),
            "--run-id",
            "bad",
            "--quiet",
            *extra,
        ],
    )
    return result.exit_code, result.output, campaign


def _expect_refused(code: int, output: str, campaign: Path, words: list[str]) -> None:
    assert code == 2, output
    lines = [line for line in output.splitlines() if line.strip()]
    assert len(lines) == 1, output
    assert "Traceback" not in output
    for w in words:
        assert w in lines[0], (w, lines[0])
    assert not campaign.exists()


def _csv_lines(sim: Path, n: int | None = None) -> list[str]:
    lines = (sim / "recording.csv").read_text().splitlines(keepends=True)
    return lines if n is None else lines[:n]


@pytest.mark.parametrize("fmt", list(RAW))
def test_empty_file(fmt: str, sims: dict[str, Path], tmp_path: Path) -> None:
    _expect_refused(*_case(tmp_path, sims[fmt], fmt, raw=b""), [RAW[fmt], "empty"])


def test_truncated_csv_row(sims: dict[str, Path], tmp_path: Path) -> None:
    lines = _csv_lines(sims["csv"], 300)
    lines[-1] = lines[-1][:12] + "\n"  # the logger died mid-row
    _expect_refused(
        *_case(tmp_path, sims["csv"], "csv", raw="".join(lines).encode()),
        ["recording.csv", "line 300", "fields"],
    )


def _segmented_tdms(sim: Path, out: Path, segments: int) -> None:
    """The simulator's TDMS rewritten as a streaming DAQ writes it: many segments."""
    from nptdms import ChannelObject, TdmsFile, TdmsWriter

    src = TdmsFile.read(sim / RAW["tdms"])
    with TdmsWriter(str(out)) as w:
        for k in range(segments):
            chans = []
            for g in src.groups():
                for c in g.channels():
                    data = c[:]
                    n = len(data)
                    part = data[k * n // segments : (k + 1) * n // segments]
                    chans.append(
                        ChannelObject(g.name, c.name, part, properties=dict(c.properties) if k == 0 else {})
                    )
            w.write_segment(chans)


def test_truncated_tdms_keeps_the_complete_samples_and_says_so(sims: dict[str, Path], tmp_path: Path) -> None:
    seg = tmp_path / "seg.tdms"
    _segmented_tdms(sims["tdms"], seg, 10)
    full = seg.read_bytes()
    cut = full[: int(len(full) * 0.95)]
    code, output, campaign = _case(tmp_path / "strict", sims["tdms"], "tdms", raw=cut)
    assert code == 2 and "truncated" in output and "--best-effort" in output and not campaign.exists()
    code, output, campaign = _case(tmp_path, sims["tdms"], "tdms", raw=cut, extra=("--best-effort",))
    assert code == 0, output
    run = campaign / "runs" / "bad"
    meta = json.loads((run / "run.json").read_text())
    assert any("truncated" in w for w in meta["warnings"]), meta["warnings"]
    from nptdms import TdmsFile

    src = TdmsFile.read(sims["tdms"] / RAW["tdms"])["IWS"]["QFR"][:]
    got = pq.read_table(run / "recording.parquet").column("Q_fR").to_numpy()
    assert 0.8 * src.size < got.size < src.size
    np.testing.assert_array_equal(got, src[: got.size].astype(np.float64) * 1e3)  # a prefix, nothing invented


def test_tdms_cut_in_its_header_is_refused(sims: dict[str, Path], tmp_path: Path) -> None:
    full = (sims["tdms"] / RAW["tdms"]).read_bytes()
    _expect_refused(*_case(tmp_path, sims["tdms"], "tdms", raw=full[:200]), ["recording.tdms"])


@pytest.mark.parametrize("frac", [0.02, 0.6, 0.97])
def test_truncated_mdf4_is_refused(frac: float, sims: dict[str, Path], tmp_path: Path) -> None:
    full = (sims["mdf4"] / RAW["mdf4"]).read_bytes()
    _expect_refused(
        *_case(tmp_path, sims["mdf4"], "mdf4", raw=full[: int(len(full) * frac)]),
        ["recording.mf4", "truncated"],
    )


def test_truncated_mcap_inside_its_only_chunk_is_refused(sims: dict[str, Path], tmp_path: Path) -> None:
    full = (sims["mcap"] / RAW["mcap"]).read_bytes()
    _expect_refused(
        *_case(tmp_path, sims["mcap"], "mcap", raw=full[: len(full) // 2]),
        ["recording.mcap", "truncated or damaged"],
    )


def test_truncated_mcap_after_the_data_is_refused_then_keeps_every_message_with_best_effort(
    sims: dict[str, Path], tmp_path: Path
) -> None:
    full = (sims["mcap"] / RAW["mcap"]).read_bytes()
    cut = full[: len(full) - 40]  # summary/footer cut
    _expect_refused(
        *_case(tmp_path / "strict", sims["mcap"], "mcap", raw=cut),
        ["recording.mcap", "truncated", "no message lost", "--best-effort"],
    )
    code, output, campaign = _case(tmp_path, sims["mcap"], "mcap", raw=cut, extra=("--best-effort",))
    assert code == 0, output
    meta = json.loads((campaign / "runs" / "bad" / "run.json").read_text())
    assert any("truncated" in w for w in meta["warnings"])
    from mcap.reader import make_reader

    with (sims["mcap"] / RAW["mcap"]).open("rb") as f:
        n_iws = sum(1 for _, ch, _ in make_reader(f).iter_messages() if ch.topic == "/iws")
    assert meta["tables"]["recording"]["rows"] == n_iws


def test_duplicate_timestamp_names_the_first_offending_sample(sims: dict[str, Path], tmp_path: Path) -> None:
    lines = _csv_lines(sims["csv"], 400)
    t_prev = lines[120].split(",")[0]
    parts = lines[121].split(",")
    parts[0] = t_prev
    lines[121] = ",".join(parts)  # data row 120 repeats the time of row 119
    _expect_refused(
        *_case(tmp_path, sims["csv"], "csv", raw="".join(lines).encode()),
        ["recording.csv", "duplicate timestamp at sample 120", "Time"],
    )


def test_non_monotonic_tdms_time(sims: dict[str, Path], tmp_path: Path) -> None:
    from nptdms import ChannelObject, TdmsFile, TdmsWriter

    src = TdmsFile.read(sims["tdms"] / RAW["tdms"])
    raw = tmp_path / "x.tdms"
    with TdmsWriter(str(raw)) as w:
        chans = []
        for g in src.groups():
            for c in g.channels():
                data = c[:].copy()
                if c.name == "Time":
                    data[70] = data[60]
                chans.append(ChannelObject(g.name, c.name, data, properties=dict(c.properties)))
        w.write_segment(chans)
    _expect_refused(
        *_case(tmp_path, sims["tdms"], "tdms", raw=raw.read_bytes()),
        ["recording.tdms", "non-monotonic timestamp at sample 70"],
    )


def test_decimal_comma_file_read_with_the_wrong_setting(sims: dict[str, Path], tmp_path: Path) -> None:
    code, output, campaign = _case(
        tmp_path, sims["csv-eu"], "csv-eu", map_edit=('decimal = ","', 'decimal = "."')
    )
    _expect_refused(code, output, campaign, ["recording.csv", "not a number", 'decimal = ","'])


def test_channel_entirely_nan(sims: dict[str, Path], tmp_path: Path) -> None:
    lines = _csv_lines(sims["csv"], 200)
    out = [lines[0]]
    for line in lines[1:]:
        parts = line.split(",")
        parts[2] = ""  # QFL
        out.append(",".join(parts))
    _expect_refused(
        *_case(tmp_path, sims["csv"], "csv", raw="".join(out).encode()),
        ["recording.csv", "Q_fL", "all 199 samples are NaN"],
    )


def test_unknown_unit_in_a_tdms_map(sims: dict[str, Path], tmp_path: Path) -> None:
    code, output, campaign = _case(
        tmp_path,
        sims["tdms"],
        "tdms",
        map_edit=(
            'speed = { column = "V", unit = "km/h" }',
            'speed = { column = "V", unit = "ft/min" }',
        ),
    )
    _expect_refused(code, output, campaign, ["channels.toml", "speed", "unknown unit 'ft/min'"])


@pytest.mark.parametrize("fmt, found", [("tdms", "QRR"), ("mdf4", "QRR"), ("mcap", "QRR")])
def test_mapped_column_missing(fmt: str, found: str, sims: dict[str, Path], tmp_path: Path) -> None:
    code, output, campaign = _case(tmp_path, sims[fmt], fmt, map_edit=('column = "QFR"', 'column = "QFX"'))
    _expect_refused(code, output, campaign, [RAW[fmt], "Q_fR", "'QFX' not found", found])


def test_reference_chainage_not_monotonic(sims: dict[str, Path], tmp_path: Path) -> None:
    ref = (sims["csv"] / "reference.csv").read_text().splitlines(keepends=True)
    ref[30], ref[31] = ref[31], ref[30]
    _expect_refused(
        *_case(tmp_path, sims["csv"], "csv", ref="".join(ref).encode()),
        ["reference.csv", "chainage", "not strictly monotonic at data row 31"],
    )


@pytest.mark.parametrize(
    "edit",
    [
        ("[run]", "[run]\nspeed_limit = 3"),
        ("[source]", "[source]\nsheet = 1"),
        ('unit = "km/h"', 'unit = "km/h", scale = 2'),
    ],
)
def test_unknown_channel_map_keys(edit: tuple[str, str], sims: dict[str, Path], tmp_path: Path) -> None:
    code, output, campaign = _case(tmp_path, sims["csv"], "csv", map_edit=edit)
    key = edit[1].split("\n")[-1].split(", ")[-1].split(" =")[0]
    _expect_refused(code, output, campaign, ["channels.toml", "unknown key", key])


@pytest.mark.parametrize("typo, meant", [("Q_fl", "Q_fL"), ("speeed", "speed"), ("Q_fLL", "Q_fL")])
def test_misspelt_canonical_channel_is_refused(
    typo: str, meant: str, sims: dict[str, Path], tmp_path: Path
) -> None:
    """A typo would otherwise be kept as an extra channel and only fail at estimate."""
    line = next(
        x for x in (sims["csv"] / "channels.toml").read_text().splitlines() if x.startswith(meant + " =")
    )
    edit = (line, typo + line[len(meant) :])
    code, output, campaign = _case(tmp_path, sims["csv"], "csv", map_edit=edit)
    _expect_refused(code, output, campaign, ["channels.toml", typo, f"did you mean '{meant}'"])


def test_failure_leaves_other_runs_alone(sims: dict[str, Path], tmp_path: Path) -> None:
    camp = tmp_path / "camp"
    d = sims["csv"]
    ok = runner.invoke(
        app,
        [
            "ingest",
            str(d / "recording.csv"),
            "--map",
            str(d / "channels.toml"),
            "--out",
            str(camp),
            "--run-id",
            "good",
            "--quiet",
        ],
    )
    assert ok.exit_code == 0, ok.output
    bad = tmp_path / "bad.csv"
    bad.write_text("")
    res = runner.invoke(
        app,
        [
            "ingest",
            str(bad),
            "--map",
            str(d / "channels.toml"),
            "--out",
            str(camp),
            "--run-id",
            "bad",
        ],
    )
    assert res.exit_code == 2
    assert sorted(p.name for p in (camp / "runs").iterdir()) == ["good"]
    shutil.rmtree(camp)
