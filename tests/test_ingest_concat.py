"""Several consecutive raw files of ONE run (a DAQ that splits a recording)
ingest into one run: the same rows as the whole file, in order, refused when
the files overlap in time (a first sample that repeats the previous file's last
one, same time and values, is dropped once), keyed on every source; for
CSV, TDMS, MDF4 and MCAP."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow.parquet as pq
import pytest
from conftest import assert_cli_refuses

from ingest.readers import csv_reader
from ingest.run_folder import ingest_run
from samples.simulate import Format, SimConfig, simulate_run
from schemas.errors import ConfigError, InputFileError
from schemas.tables import META_PROVENANCE


@pytest.fixture(scope="module")
def sim(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("concat")
    simulate_run(d, SimConfig(length_km=0.2, seed=6, format="csv"))
    return d


def _split(sim: Path, out: Path, at: int, *, overlap: int = 0, restart_tacho: bool = False) -> list[Path]:
    """recording.csv cut into two files at data row ``at``, both with the header;
    ``overlap``: the second repeats the first's last rows; ``restart_tacho``:
    the second's PULSES counter starts again from 0 at the first's last count."""
    header, *rows = (sim / "recording.csv").read_text().splitlines(keepends=True)
    a, b = rows[:at], rows[at - overlap :]
    if restart_tacho:
        col = header.split(",").index("PULSES")
        last = int(a[-1].split(",")[col])
        b = [",".join(f[:col] + [str(int(f[col]) - last)] + f[col + 1 :]) for f in (r.split(",") for r in b)]
    out.mkdir(parents=True, exist_ok=True)
    paths = [out / "part1.csv", out / "part2.csv"]
    for p, part in zip(paths, (a, b), strict=True):
        p.write_text(header + "".join(part))
    return paths


def _same_tables(whole: Path, joined: Path) -> None:
    for name in ("recording", "gnss"):
        a, b = pq.read_table(whole / f"{name}.parquet"), pq.read_table(joined / f"{name}.parquet")
        assert a.num_rows > 1000 or name == "gnss"
        assert a.schema.equals(b.schema, check_metadata=False), name
        assert a.equals(b), name


@pytest.mark.parametrize("restart_tacho", [False, True], ids=["tacho_continues", "tacho_restarts"])
def test_two_consecutive_halves_ingest_to_the_rows_of_the_whole_file(
    sim: Path, tmp_path: Path, restart_tacho: bool, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(csv_reader, "STREAM_BLOCK_BYTES", 4096)  # many chunks per file
    whole = ingest_run(sim / "recording.csv", sim / "channels.toml", tmp_path / "a", run_id="r").run_dir
    parts = _split(sim, tmp_path / "raw", 2001, restart_tacho=restart_tacho)
    seen: list[float] = []
    joined = ingest_run(
        parts,
        sim / "channels.toml",
        tmp_path / "b",
        run_id="r",
        chunk_rows=700,
        progress=lambda f, _w: seen.append(f),
    )
    assert not joined.skipped and "part1.csv + part2.csv" in joined.message
    assert len(seen) > 6 and seen == sorted(seen) and seen[-1] > 0.99 and any(0.4 < f < 0.6 for f in seen)
    _same_tables(whole, joined.run_dir)
    meta = json.loads((joined.run_dir / "run.json").read_text())
    assert [s["name"] for s in meta["sources"]] == ["part1.csv", "part2.csv"]
    assert all(len(s["sha256"]) == 64 for s in meta["sources"])
    assert meta["sources"] == meta["ingest_key"]["sources"]
    prov = json.loads(pq.read_schema(joined.run_dir / "recording.parquet").metadata[META_PROVENANCE])
    assert [s["name"] for s in prov[-1]["parameters"]["sources"]] == ["part1.csv", "part2.csv"]
    whole_meta = json.loads((whole / "run.json").read_text())
    assert meta["tables"] == whole_meta["tables"]


def test_reingest_of_the_same_parts_is_a_noop_and_a_changed_part_is_named(sim: Path, tmp_path: Path) -> None:
    parts = _split(sim, tmp_path / "raw", 1500)
    cmap = sim / "channels.toml"
    ingest_run(parts, cmap, tmp_path / "c", run_id="r")
    assert ingest_run(parts, cmap, tmp_path / "c", run_id="r").skipped
    parts[1].write_text(
        parts[1].read_text()
        + parts[1]
        .read_text()
        .splitlines(keepends=True)[-1]
        .replace(parts[1].read_text().splitlines()[-1].split(",")[0], "999", 1)
    )
    with pytest.raises(ConfigError, match=r"the raw files \(part1.csv sha256 \w+ \+ part2.csv"):
        ingest_run(parts, cmap, tmp_path / "c", run_id="r")
    with pytest.raises(ConfigError, match="the raw files"):  # the same files in another order: another run
        ingest_run(parts[::-1], cmap, tmp_path / "c", run_id="r")


def test_overlapping_parts_are_refused_naming_both_files_and_leave_no_run(sim: Path, tmp_path: Path) -> None:
    parts = _split(sim, tmp_path / "raw", 2001, overlap=5)
    with pytest.raises(InputFileError) as err:
        ingest_run(parts, sim / "channels.toml", tmp_path / "c", run_id="r", chunk_rows=700)
    msg = str(err.value)
    assert "part2.csv starts at 1.996000 s but part1.csv ends at 2.000000 s" in msg, msg
    assert not (tmp_path / "c").exists()
    with pytest.raises(ConfigError, match="the same raw file is given twice"):
        ingest_run([parts[0], parts[0]], sim / "channels.toml", tmp_path / "c", run_id="r")
    assert_cli_refuses(
        [
            "ingest",
            *map(str, parts),
            "--map",
            str(sim / "channels.toml"),
            "--out",
            str(tmp_path / "d"),
            "--run-id",
            "r",
            "--concat",
            "--quiet",
        ],
        "part2.csv starts at",
        "part1.csv ends at",
    )
    assert not (tmp_path / "d").exists()


def test_cli_concat_makes_one_run_and_without_it_one_run_per_file(sim: Path, tmp_path: Path) -> None:
    from typer.testing import CliRunner

    from trackforce.cli import app

    parts = _split(sim, tmp_path / "raw", 1000)
    cmap = str(sim / "channels.toml")
    res = CliRunner().invoke(
        app,
        [
            "ingest",
            *map(str, parts),
            "--map",
            cmap,
            "--out",
            str(tmp_path / "c"),
            "--run-id",
            "R",
            "--concat",
            "--quiet",
        ],
    )
    assert res.exit_code == 0, res.output
    assert sorted(p.name for p in (tmp_path / "c" / "runs").iterdir()) == ["R"]
    res = CliRunner().invoke(
        app, ["ingest", *map(str, parts), "--map", cmap, "--out", str(tmp_path / "e"), "--quiet"]
    )
    assert res.exit_code == 0, res.output
    assert sorted(p.name for p in (tmp_path / "e" / "runs").iterdir()) == ["part1", "part2"]


def test_campaign_run_of_two_raw_files_is_processed(sim: Path, tmp_path: Path) -> None:
    from trackforce.campaign.outcome import Status
    from trackforce.stages.run import run_campaign

    root = tmp_path / "camp"
    _split(sim, root / "raw", 2001)
    (root / "channels.toml").write_text((sim / "channels.toml").read_text())
    (root / "reference.csv").write_text((sim / "reference.csv").read_text())
    (root / "campaign.toml").write_text(
        '[[run]]\nid = "two"\nraw = ["raw/part1.csv", "raw/part2.csv"]\nmap = "channels.toml"\n'
    )
    result = run_campaign(root, scheduler="processes", workers=1, figures=False)
    assert result.exit_code == 0
    assert {(o.run_id, o.step.value) for o in result.outcomes.values() if o.status is Status.DONE} >= {
        ("two", "ingest"),
        ("two", "estimate"),
        ("two", "report"),
    }
    meta = json.loads((root / "runs" / "two" / "run.json").read_text())
    assert [s["name"] for s in meta["sources"]] == ["part1.csv", "part2.csv"]
    rows = pq.read_metadata(root / "runs" / "two" / "recording.parquet").num_rows
    assert rows == len((sim / "recording.csv").read_text().splitlines()) - 1
    assert (root / "runs" / "two" / "metrics.json").is_file()


# --------------------------------------------------------------------------- every format; the boundary sample


def _format_parts(out: Path, fmt: Format, cut: int, *, repeat: bool = False, change: bool = False) -> tuple:
    """A simulated run in ``fmt`` written whole and as two consecutive files split at
    sample ``cut`` (GNSS fixes before the cut's time in the first);
    ``repeat``: the second file starts with the first's last sample again;
    ``change``: ... with one force value changed."""
    import dataclasses

    from samples import writers
    from samples.simulate import synthesise_run

    data = synthesise_run(SimConfig(length_km=0.2, seed=6, format=fmt))
    out.mkdir(parents=True, exist_ok=True)
    name = writers.RAW_NAME[fmt]
    suffix = Path(name).suffix

    def part(lo: int, hi: int, g: np.ndarray) -> Any:
        per = {f.name for f in dataclasses.fields(data) if getattr(data, f.name) is not None}
        rows = slice(lo, hi)
        sliced: dict[str, Any] = {
            k: getattr(data, k)[rows] for k in ("t_s", "x_tg_m", "v_kmh", "pulses", "temp_c") if k in per
        }
        sliced["forces_kn"] = {k: v[rows].copy() for k, v in data.forces_kn.items()}
        sliced["forces_true_n"] = {k: v[rows] for k, v in data.forces_true_n.items()}
        sliced |= {"gnss_t_s": data.gnss_t_s[g], "lat_deg": data.lat_deg[g], "lon_deg": data.lon_deg[g]}
        return dataclasses.replace(data, **sliced)

    t_cut = data.t_s[cut]
    first = part(0, cut, data.gnss_t_s < t_cut)
    second = part(cut - 1 if repeat else cut, data.t_s.size, data.gnss_t_s >= t_cut)
    if change:
        second.forces_kn["Q_fR"][0] += 1.5
    writers.write_raw(out / name, data)
    paths = [out / f"part1{suffix}", out / f"part2{suffix}"]
    writers.write_raw(paths[0], first)
    writers.write_raw(paths[1], second)
    (out / "reference.csv").unlink(missing_ok=True)
    writers.write_reference(out / "reference.csv", data)
    (out / "channels.toml").write_text(writers.channel_map(data, name, "reference.csv"))
    return out / name, paths, out / "channels.toml"


@pytest.mark.parametrize("fmt", ["tdms", "mdf4", "mcap"])
def test_two_consecutive_files_of_every_format_ingest_to_the_whole_file(fmt: Format, tmp_path: Path) -> None:
    whole_raw, parts, cmap = _format_parts(tmp_path / "raw", fmt, 3001)
    whole = ingest_run(whole_raw, cmap, tmp_path / "a", run_id="r").run_dir
    joined = ingest_run(parts, cmap, tmp_path / "b", run_id="r", chunk_rows=1100)
    assert f"part1{whole_raw.suffix} + part2{whole_raw.suffix}" in joined.message
    _same_tables(whole, joined.run_dir)
    meta = json.loads((joined.run_dir / "run.json").read_text())
    assert [s["name"] for s in meta["sources"]] == [p.name for p in parts]


@pytest.mark.parametrize("fmt", ["csv", "tdms", "mdf4", "mcap"])
def test_a_repeated_boundary_sample_is_dropped_once(fmt: Format, tmp_path: Path) -> None:
    """A DAQ that writes the boundary sample at the end of one file and again at
    the start of the next (same time, same values): one run, the rows of the whole file."""
    whole_raw, parts, cmap = _format_parts(tmp_path / "raw", fmt, 3001, repeat=True)
    whole = ingest_run(whole_raw, cmap, tmp_path / "a", run_id="r").run_dir
    joined = ingest_run(parts, cmap, tmp_path / "b", run_id="r", chunk_rows=1100)
    _same_tables(whole, joined.run_dir)
    assert any("repeats" in w and "dropped once" in w for w in joined.warnings), joined.warnings


@pytest.mark.parametrize("fmt", ["csv", "mdf4"])
def test_a_boundary_sample_at_the_same_time_with_other_values_is_refused(fmt: Format, tmp_path: Path) -> None:
    _whole, parts, cmap = _format_parts(tmp_path / "raw", fmt, 3001, repeat=True, change=True)
    with pytest.raises(InputFileError) as err:
        ingest_run(parts, cmap, tmp_path / "b", run_id="r")
    msg = str(err.value)
    assert f"part2{parts[0].suffix} starts with the sample at 3.000000 s" in msg, msg
    assert "other values (Q_fR" in msg, msg
    assert not (tmp_path / "b").exists()
