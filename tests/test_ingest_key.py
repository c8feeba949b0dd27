"""Re-ingest is keyed on everything that determines the output (#13 item 4)
and one source ingested twice at the same moment is written once (item 12)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import assert_cli_refuses
from typer.testing import CliRunner

from samples.simulate import SimConfig, simulate_run
from trackforce.cli import app


@pytest.fixture(scope="module")
def sim(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("sim_key")
    simulate_run(out, SimConfig(length_km=0.3, seed=5, format="csv"))
    return out


def _args(sim: Path, camp: Path, *extra: str, map_path: Path | None = None) -> list[str]:
    return [
        "ingest",
        str(sim / "recording.csv"),
        "--map",
        str(map_path or sim / "channels.toml"),
        "--out",
        str(camp),
        "--quiet",
        *extra,
    ]


def _ingest(args: list[str]) -> str:
    res = CliRunner().invoke(app, [a for a in args if a != "--quiet"])
    assert res.exit_code == 0, res.output
    return res.output


def test_the_same_key_again_is_a_no_op_and_run_json_holds_the_key(sim: Path, tmp_path: Path) -> None:
    camp = tmp_path / "camp"
    _ingest(_args(sim, camp))
    run_json = camp / "runs" / "recording" / "run.json"
    before = run_json.stat().st_mtime_ns
    assert "already ingested" in _ingest(_args(sim, camp))
    assert run_json.stat().st_mtime_ns == before
    key = json.loads(run_json.read_text())["ingest_key"]
    assert set(key) == {
        "sources",
        "channel_map_sha256",
        "reference",
        "trackforce_version",
        "schema_version",
        "options",
    }
    assert key["reference"]["name"] == "reference.csv"  # the map's [reference] file


def test_an_edited_map_is_refused_saying_which_run_value_changed(sim: Path, tmp_path: Path) -> None:
    camp = tmp_path / "camp"
    _ingest(_args(sim, camp))
    text = (sim / "channels.toml").read_text()
    edited = tmp_path / "channels.toml"
    line = next(x for x in text.splitlines() if x.startswith("start_chainage_m"))
    moved = float(line.split("=")[1]) + 10.0  # a corrected start, still over the reference
    edited.write_text(text.replace(line, f"start_chainage_m = {moved}"))
    (tmp_path / "reference.csv").write_bytes((sim / "reference.csv").read_bytes())
    args = _args(sim, camp, map_path=edited)
    assert_cli_refuses(args, "already exists", "channel map", "start_chainage_m", str(moved), "--force")
    _ingest([*args, "--force"])
    meta = json.loads((camp / "runs" / "recording" / "run.json").read_text())
    assert meta["run"]["start_chainage_m"] == moved
    assert "already ingested" in _ingest(args)  # the new key is now the stored one


def test_a_new_reference_is_refused_saying_so(sim: Path, tmp_path: Path) -> None:
    camp = tmp_path / "camp"
    _ingest(_args(sim, camp))
    other = tmp_path / "tg_v2.csv"
    other.write_text((sim / "reference.csv").read_text() + "\n")
    assert_cli_refuses(_args(sim, camp, "--reference", str(other)), "the reference", "tg_v2.csv")


def test_another_raw_file_under_the_same_run_id_is_refused(sim: Path, tmp_path: Path) -> None:
    camp = tmp_path / "camp"
    _ingest(_args(sim, camp))
    raw2 = tmp_path / "recording.csv"
    lines = (sim / "recording.csv").read_text().splitlines()
    raw2.write_text("\n".join(lines[:-5]) + "\n")  # five samples fewer
    args = _args(sim, camp)
    args[1] = str(raw2)
    assert_cli_refuses(args, "the raw file", "sha256")


def test_a_run_without_a_key_is_refused_not_silently_kept(sim: Path, tmp_path: Path) -> None:
    camp = tmp_path / "camp"
    _ingest(_args(sim, camp))
    run_json = camp / "runs" / "recording" / "run.json"
    meta = json.loads(run_json.read_text())
    del meta["ingest_key"]  # as an older trackforce wrote it
    run_json.write_text(json.dumps(meta))
    assert_cli_refuses(_args(sim, camp), "kept no ingest key", "--force")


def test_the_same_source_ingested_twice_at_the_same_moment_is_written_once(sim: Path, tmp_path: Path) -> None:
    camp = tmp_path / "camp"
    procs = [
        subprocess.Popen(
            [str(Path(sys.executable).parent / "trackforce"), *_args(sim, camp)[:-1]],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            cwd=Path(__file__).parents[1],
        )
        for _ in range(3)
    ]
    outs = [(p.wait(timeout=120), *p.communicate()) for p in procs]
    assert [rc for rc, _o, _e in outs] == [0, 0, 0], outs
    said = [o for _rc, o, _e in outs]
    assert sum("ingested recording.csv ->" in o for o in said) == 1, said
    assert sum("already ingested" in o for o in said) == 2, said
    runs = camp / "runs"
    assert sorted(p.name for p in runs.iterdir()) == ["recording"]  # no temporary, no lock left
