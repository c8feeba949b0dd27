"""`trackforce run`: the manifest, step keys, and whole campaigns on a two-worker LocalCluster.

The campaign tests share one simulated six-run campaign (five formats, one
run whose MDF4 file is truncated on purpose) and one two-worker
``distributed.LocalCluster`` started in this process."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pyarrow.parquet as pq
import pytest

from samples.simulate import Format, SimConfig, simulate_run
from schemas import atomic
from schemas.errors import ConfigError
from trackforce.campaign.keys import STEPS_FILE, FileStamp, StepLog, step_key
from trackforce.campaign.manifest import load_manifest, parse_manifest
from trackforce.campaign.outcome import Outcome, Status, Step
from trackforce.campaign.progress import CampaignResult
from trackforce.stages.run import run_campaign

# ---------------------------------------------------------------- the manifest


def _manifest(tmp_path: Path, text: str) -> Path:
    (tmp_path / "raw").mkdir(exist_ok=True)
    for name in ("raw/a.csv", "raw/b.tdms", "map.toml", "other.toml", "tg.csv", "VEHICLE.toml"):
        (tmp_path / name).write_text("x")
    path = tmp_path / "campaign.toml"
    path.write_text(text)
    return path


GOOD = """\
[defaults]
map = "map.toml"

[calibration]
runs = ["r1"]

[[run]]
id = "r1"
raw = ["raw/a.csv"]
reference = "tg.csv"

[[run]]
id = "r2"
raw = "raw/b.tdms"
map = "other.toml"
"""


def test_manifest_reads_runs_defaults_and_calibration(tmp_path: Path) -> None:
    m = load_manifest(_manifest(tmp_path, GOOD).parent)
    assert [r.run_id for r in m.runs] == ["r1", "r2"]
    assert m.runs[0].raw == (tmp_path / "raw/a.csv",) and m.runs[0].map == tmp_path / "map.toml"
    assert m.runs[0].reference == tmp_path / "tg.csv" and m.runs[1].reference is None
    assert m.runs[1].map == tmp_path / "other.toml" and m.runs[1].raw == (tmp_path / "raw/b.tdms",)
    assert m.calibration == ("r1",) and m.band == "D1" and m.params is None
    assert (m.runs[0].line, m.runs[1].line) == (7, 12)


@pytest.mark.parametrize(
    ("edit", "line", "words"),
    [
        (('reference = "tg.csv"', 'referense = "tg.csv"'), 10, ["unknown key 'referense'", "[[run]]"]),
        (('raw = "raw/b.tdms"', 'raw = "raw/missing.tdms"'), 14, ["raw file", "missing.tdms", "not found"]),
        (('id = "r2"', 'id = "r1"'), 13, ["duplicate run id 'r1'", "first at line 7"]),
        (('runs = ["r1"]', 'runs = ["r9"]'), 5, ["calibration run 'r9' is not a [[run]]"]),
        (('map = "map.toml"', 'map = "nomap.toml"'), 2, ["map 'nomap.toml' not found"]),
        (('id = "r2"', 'id = "../r2"'), 13, ["may only hold letters"]),
        (("[defaults]", "[defaults]\nmodel = 'coach99'"), 2, ["unknown model 'coach99'"]),
        (("[calibration]", "[calibraton]"), 4, ["unknown key 'calibraton'"]),
        (("[defaults]", "[defaults]\nlimits = 'nolimits.toml'"), 2, ["limits 'nolimits.toml' not found"]),
    ],
)
def test_bad_manifest_is_refused_naming_the_line(
    tmp_path: Path, edit: tuple[str, str], line: int, words: list[str]
) -> None:
    text = GOOD.replace(*edit, 1)
    assert text != GOOD
    path = _manifest(tmp_path, text)
    with pytest.raises(ConfigError) as err:
        load_manifest(path)
    msg = err.value.one_line()
    assert msg.startswith(f"{path}: line {line}: "), msg
    for w in words:
        assert w in msg, msg


def test_run_without_a_map_is_refused(tmp_path: Path) -> None:
    path = _manifest(tmp_path, '[[run]]\nid = "r1"\nraw = "raw/a.csv"\n')
    with pytest.raises(ConfigError, match="line 1: run 'r1' has no map"):
        load_manifest(path)


def test_legacy_runs_layout_is_read_and_not_mixed(tmp_path: Path) -> None:
    path = _manifest(tmp_path, '[[runs]]\nid = "r1"\nraw = "raw/a.csv"\nmap = "map.toml"\n')
    assert [r.run_id for r in load_manifest(path).runs] == ["r1"]
    text = path.read_text() + '\n[[run]]\nid = "r2"\nraw = "raw/a.csv"\nmap = "map.toml"\n'
    with pytest.raises(ConfigError, match=r"both \[\[run\]\] and \[\[runs\]\]"):
        parse_manifest(text, path)


def test_sample_campaign_manifest_is_valid() -> None:
    from samples import campaign_dir

    m = load_manifest(campaign_dir())
    assert [r.run_id for r in m.runs] == ["run160", "run200", "run100"]
    assert all(isinstance(r.raw[0], Path) and r.raw[0].is_file() and r.map.is_file() for r in m.runs)


# ---------------------------------------------------------------- step keys


def test_step_key_depends_on_every_input_and_the_version(monkeypatch: pytest.MonkeyPatch) -> None:
    base = step_key("estimate", ingest="k", params="p", model=None, band="D1")
    assert base == step_key("estimate", band="D1", model=None, params="p", ingest="k")
    assert base != step_key("estimate", ingest="k", params="q", model=None, band="D1")
    assert base != step_key("report", ingest="k", params="p", model=None, band="D1")
    import trackforce.campaign.keys as keys

    monkeypatch.setattr(keys, "TRACKFORCE_VERSION", "99.0")
    assert base != keys.step_key("estimate", ingest="k", params="p", model=None, band="D1")


def test_file_stamp_reuses_a_hash_only_for_the_same_size_and_mtime(tmp_path: Path) -> None:
    f = tmp_path / "raw.bin"
    f.write_bytes(b"abc")
    first = FileStamp.of(f)
    assert first.version == str(f.stat().st_mtime_ns) and first.size_bytes == 3
    fake = first.to_dict() | {"sha256": "cached"}
    assert FileStamp.of(f, [fake]).sha256 == "cached"
    assert FileStamp.of(f, [fake], rehash=True).sha256 == first.sha256
    f.write_bytes(b"abcd")
    assert FileStamp.of(f, [fake]).sha256 not in ("cached", first.sha256)


def test_step_log_is_written_atomically_and_an_unreadable_log_means_nothing_done(tmp_path: Path) -> None:
    log = StepLog(tmp_path)
    out = tmp_path / "out.txt"
    out.write_text("x")
    log.record("ingest", "k1", note=1)
    assert StepLog(tmp_path).done("ingest", "k1", [out])
    assert not StepLog(tmp_path).done("ingest", "k2", [out])
    assert not StepLog(tmp_path).done("ingest", "k1", [tmp_path / "absent"])
    assert [p.name for p in tmp_path.iterdir() if atomic.is_temporary(p)] == []
    (tmp_path / STEPS_FILE).write_text('{"steps": {"ingest": ')  # a torn write by something else
    assert not StepLog(tmp_path).done("ingest", "k1", [out])


# ---------------------------------------------------------------- whole campaigns

FORMATS: dict[str, Format] = {
    "r_csv": "csv",
    "r_eu": "csv-eu",
    "r_tdms": "tdms",
    "r_mdf4": "mdf4",
    "r_mcap": "mcap",
}


def _write_campaign(root: Path) -> Path:
    """Six runs: five formats at three speeds, and r_broken, a truncated MDF4 file."""
    speeds = [160.0, 120.0, 200.0, 100.0, 140.0]
    lines = ['[calibration]\nruns = ["r_csv"]\n']
    for (rid, fmt), speed in zip(FORMATS.items(), speeds, strict=True):
        d = root / rid
        res = simulate_run(d, SimConfig(speed_kmh=speed, length_km=0.5, seed=11, track_seed=5, format=fmt))
        raw = next(f for f in res.files if f.name.startswith("recording"))
        lines.append(f'[[run]]\nid = "{rid}"\nraw = "{rid}/{raw.name}"\nmap = "{rid}/channels.toml"\n')
    broken = root / "r_broken"
    broken.mkdir()
    data = (root / "r_mdf4" / "recording.mf4").read_bytes()
    (broken / "recording.mf4").write_bytes(data[: len(data) // 2])
    lines.append('[[run]]\nid = "r_broken"\nraw = "r_broken/recording.mf4"\nmap = "r_mdf4/channels.toml"\n')
    (root / "campaign.toml").write_text("\n".join(lines))
    return root


@pytest.fixture(scope="module")
def cluster():
    from distributed import Client, LocalCluster

    with (
        LocalCluster(
            n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None, memory_limit="2GiB"
        ) as c,
        Client(c) as client,
    ):
        yield client


@pytest.fixture(scope="module")
def campaign(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return _write_campaign(tmp_path_factory.mktemp("campaign"))


def _outcome(result: CampaignResult, run_id: str | None, step: Step) -> Outcome:
    """The outcome of one step, which the campaign must have recorded."""
    o = result.outcome(run_id, step)
    assert o is not None, (run_id, step, summary(result))
    return o


def _steps(result: CampaignResult, status: Status) -> set[tuple[str | None, str]]:
    return {(rid, s.value) for (rid, s), o in result.outcomes.items() if o.status == status}


def test_six_run_campaign_then_skip_then_redo_one_run(campaign: Path, cluster, capsys) -> None:
    first = run_campaign(campaign, client=cluster, figures=False)
    out = capsys.readouterr().out
    good = sorted(FORMATS)
    # the broken run fails alone, at ingest, for the reason ingest gives; the others complete
    assert first.exit_code == 2
    assert [(rid, o.step, o.status) for rid, o in first.failed_runs()] == [
        ("r_broken", Step.INGEST, Status.FAILED)
    ]
    assert "not a readable MDF file" in first.failed_runs()[0][1].message
    assert _outcome(first, "r_broken", Step.ESTIMATE).status == Status.BLOCKED
    assert _outcome(first, None, Step.CALIBRATE).status == Status.DONE
    expected = {(r, s) for r in good for s in ("ingest", "estimate", "report")} | {
        (None, "calibrate"),
        (None, "export"),
    }
    assert _steps(first, Status.DONE) == expected
    assert "FAILED: 1 of 6 run(s):" in out and "r_broken: ingest:" in out
    vehicle = campaign / "calibration" / "VEHICLE.toml"
    assert vehicle.is_file()
    for rid in good:
        run_dir = campaign / "runs" / rid
        metrics = json.loads((run_dir / "metrics.json").read_text())
        # calibrated on the campaign: measured r 0.905 (mdf4) .. 0.991 (csv)
        assert metrics["params_source"] == "VEHICLE.toml" and metrics["r"] > 0.88, (rid, metrics)
        assert pq.read_table(run_dir / "profile.parquet").num_rows > 1000
    assert not (campaign / "runs" / "r_broken").exists()
    assert not (campaign / ".run.lock").exists()
    # the campaign's dataset (trackforce export) holds the complete runs
    assert _dataset_run_ids(campaign) == good
    assert _outcome(first, None, Step.EXPORT).info["runs"] == 5

    # a second call: nothing to do, and it says so
    second = run_campaign(campaign, client=cluster, figures=False)
    out = capsys.readouterr().out
    assert _steps(second, Status.DONE) == set()
    assert _steps(second, Status.SKIPPED) == expected
    assert "17 skipped (ingest 5, calibrate 1, estimate 5, report 5, export 1: inputs unchanged)" in out
    assert second.exit_code == 2  # the broken run is still broken
    assert (
        _outcome(second, "r_tdms", Step.REPORT).info["r"] == _outcome(first, "r_tdms", Step.REPORT).info["r"]
    )

    # a third call after editing one run's channel map: that run alone is redone
    cmap = campaign / "r_tdms" / "channels.toml"
    cmap.write_text(cmap.read_text().replace("iws_offset_m = 9.5", "iws_offset_m = 9.0"))
    before = (campaign / "runs" / "r_eu" / "profile.parquet").stat().st_mtime_ns
    third = run_campaign(campaign, client=cluster, figures=False)
    assert _steps(third, Status.DONE) == {
        ("r_tdms", "ingest"),
        ("r_tdms", "estimate"),
        ("r_tdms", "report"),
        (None, "export"),  # the dataset holds every run: one of them changed
    }
    assert (campaign / "runs" / "r_eu" / "profile.parquet").stat().st_mtime_ns == before
    ingest_prov = json.loads((campaign / "runs" / "r_tdms" / "run.json").read_text())["run"]
    assert ingest_prov["iws_offset_m"] == 9.0


def _dataset_run_ids(campaign: Path) -> list[str]:
    import pyarrow.dataset as ds

    table = ds.dataset(campaign / "dataset" / "runs", format="parquet", partitioning="hive").to_table()
    return sorted(set(table.column("run_id").to_pylist()))


def _temporaries(root: Path) -> list[Path]:
    return [p for p in root.rglob("*") if atomic.is_temporary(p) or ".tmp-" in p.name]


def test_kill_mid_campaign_then_rerun_finishes_it(tmp_path: Path, cluster) -> None:
    root = tmp_path / "camp"
    root.mkdir()
    for i, speed in enumerate((160.0, 120.0, 200.0)):
        simulate_run(root / f"k{i}", SimConfig(speed_kmh=speed, length_km=0.5, seed=20 + i, track_seed=5))
    (root / "campaign.toml").write_text(
        "".join(
            f'[[run]]\nid = "k{i}"\nraw = "k{i}/recording.csv"\nmap = "k{i}/channels.toml"\n\n'
            for i in range(3)
        )
    )
    cmd = [
        str(Path(sys.executable).with_name("trackforce")),
        "run",
        str(root),
        "--workers",
        "1",
        "--no-figures",
    ]
    log_out, log_err = (tmp_path / "stdout.txt").open("w"), (tmp_path / "stderr.txt").open("w")
    proc = subprocess.Popen(cmd, stdout=log_out, stderr=log_err, start_new_session=True, cwd=tmp_path)
    try:
        deadline = time.monotonic() + 120
        # kill -9 the command and its workers once the first run is estimated, with others still to do
        while time.monotonic() < deadline:
            logs = [StepLog(root / "runs" / f"k{i}") for i in range(3)]
            if any(log.key("estimate") for log in logs):
                break
            assert proc.poll() is None, "the command ended before it could be killed"
            time.sleep(0.05)
        else:
            pytest.fail("no run was estimated in time")
    finally:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
        log_out.close()
        log_err.close()
    logs = [StepLog(root / "runs" / f"k{i}") for i in range(3)]
    assert not all(log.key("report") for log in logs), "killed too late: the campaign had finished"
    # what the command had said: the cluster and its dashboard, then a line per finished step
    said = (tmp_path / "stdout.txt").read_text()
    assert "local cluster: 1 worker process(es)" in said and "dashboard: http://" in said, said
    assert "[1/10] k0 ingest done" in (tmp_path / "stderr.txt").read_text()

    result = run_campaign(root, client=cluster, figures=False)
    assert result.exit_code == 0
    assert result.counts()[Status.SKIPPED] >= 1  # what was complete before the kill is kept
    for i in range(3):
        run_dir = root / "runs" / f"k{i}"
        assert pq.read_table(run_dir / "recording.parquet").num_rows > 0
        assert pq.read_table(run_dir / "profile.parquet").num_rows > 0
        # measured r 0.781, 0.805, 0.759 (0.5 km runs at 160, 120, 200 km/h)
        assert json.loads((run_dir / "metrics.json").read_text())["r"] > 0.74
    assert _temporaries(root) == []
    assert not (root / ".run.lock").exists()


def test_cli_run_refuses_a_bad_manifest_before_anything_runs(tmp_path: Path) -> None:
    from conftest import assert_cli_refuses

    _manifest(tmp_path, GOOD.replace('id = "r2"', 'id = "r1"'))
    assert_cli_refuses(["run", str(tmp_path)], "campaign.toml: line 13:", "duplicate run id")
    assert not (tmp_path / "runs").exists()
    assert_cli_refuses(["run", str(tmp_path), "--scheduler", "threads"], "--scheduler 'threads'")


def test_kill_9_of_a_worker_mid_campaign_is_redone_on_another(tmp_path: Path, cluster) -> None:
    import threading

    root = tmp_path / "camp"
    root.mkdir()
    for i in range(3):
        simulate_run(root / f"w{i}", SimConfig(speed_kmh=150.0, length_km=0.5, seed=30 + i, track_seed=5))
    (root / "campaign.toml").write_text(
        "".join(
            f'[[run]]\nid = "w{i}"\nraw = "w{i}/recording.csv"\nmap = "w{i}/channels.toml"\n\n'
            for i in range(3)
        )
    )
    pids = cluster.run(os.getpid)  # worker address -> pid
    killed: list[str] = []

    def kill_a_worker_in_the_middle_of_an_estimate() -> None:
        deadline = time.monotonic() + 90
        while time.monotonic() < deadline:
            for addr, keys in cluster.processing().items():
                if any(str(k).startswith("estimate-") for k in keys) and addr in pids:
                    os.kill(pids[addr], signal.SIGKILL)
                    killed.append(str(keys))
                    return
            time.sleep(0.01)

    killer = threading.Thread(target=kill_a_worker_in_the_middle_of_an_estimate)
    killer.start()
    result = run_campaign(root, client=cluster, figures=False)
    killer.join()
    assert killed, "no worker was killed"
    assert result.exit_code == 0, summary(result)
    for i in range(3):
        run_dir = root / "runs" / f"w{i}"
        assert pq.read_table(run_dir / "profile.parquet").num_rows > 0
        # measured r 0.753, 0.738, 0.711 (0.5 km runs at 150 km/h)
        assert json.loads((run_dir / "metrics.json").read_text())["r"] > 0.69
    rerun = run_campaign(root, client=cluster, figures=False)
    assert rerun.counts()[Status.DONE] == 0
    cluster.wait_for_workers(2, timeout=60)


def summary(result: CampaignResult) -> str:
    from trackforce.campaign.progress import summary_table

    return summary_table(result)


def test_progress_rewrites_one_line_on_a_terminal() -> None:
    import io

    from trackforce.campaign.progress import Progress

    class Terminal(io.StringIO):
        def isatty(self) -> bool:
            return True

    term = Terminal()
    result = CampaignResult(["a", "b"])
    bar = Progress(result, total=6, stream=term)
    for rid in ("a", "b"):
        for step in (Step.INGEST, Step.ESTIMATE, Step.REPORT):
            o = Outcome(step, rid, Status.FAILED if rid == "b" and step == Step.INGEST else Status.DONE)
            result.outcomes[(rid, step)] = o
            bar.update(o)
    text = term.getvalue()
    assert text.count("\r") == 6 and text.endswith("\n") and text.count("\n") == 1
    last = text.rsplit("\r", 1)[1]
    assert "steps 6/6" in last and "runs 2/2" in last and "failed 1" in last


def test_raw_and_reference_by_url_are_fetched_hashed_and_skipped_when_unchanged(
    tmp_path: Path, cluster
) -> None:
    """fsspec URLs (file:// here: the same code path as s3:// or gcs://) for the raw file and the reference."""
    src = tmp_path / "store"
    simulate_run(src, SimConfig(speed_kmh=160.0, length_km=0.5, seed=41, track_seed=5, format="tdms"))
    root = tmp_path / "camp"
    root.mkdir()
    shutil.copy(src / "channels.toml", root / "channels.toml")
    (root / "campaign.toml").write_text(
        f'[defaults]\nmap = "channels.toml"\n\n[[run]]\nid = "u1"\nraw = "{(src / "recording.tdms").as_uri()}"\n'
        f'reference = "{(src / "reference.csv").as_uri()}"\n'
    )
    m = load_manifest(root)
    assert m.runs[0].raw == ((src / "recording.tdms").as_uri(),)
    first = run_campaign(root, client=cluster, figures=True)
    assert first.exit_code == 0, summary(first)
    # with figures: the run's and the campaign's HTML reports
    assert (root / "runs" / "u1" / "report.html").is_file() and (root / "report.html").is_file()
    assert _outcome(first, None, Step.CAMPAIGN_REPORT).status == Status.DONE
    meta = json.loads((root / "runs" / "u1" / "run.json").read_text())
    assert meta["sources"][0]["sha256"] == FileStamp.of(src / "recording.tdms").sha256
    assert meta["reference"] is not None
    again = run_campaign(root, client=cluster, figures=True)
    assert (
        again.counts()[Status.DONE] == 0
        and _outcome(again, None, Step.CAMPAIGN_REPORT).status == Status.SKIPPED
    )
    bad = (root / "campaign.toml").read_text().replace("recording.tdms", "nothere.tdms")
    with pytest.raises(ConfigError, match="line 6: raw file 'file://.*nothere.tdms' not found"):
        parse_manifest(bad, root / "campaign.toml")


def test_processes_scheduler_runs_a_campaign_without_a_cluster(tmp_path: Path, capsys) -> None:
    root = tmp_path / "camp"
    root.mkdir()
    for i in range(2):
        simulate_run(root / f"p{i}", SimConfig(speed_kmh=160.0, length_km=0.4, seed=50 + i, track_seed=5))
    (root / "campaign.toml").write_text(
        "".join(
            f'[[run]]\nid = "p{i}"\nraw = "p{i}/recording.csv"\nmap = "p{i}/channels.toml"\n\n'
            for i in range(2)
        )
    )
    result = run_campaign(root, scheduler="processes", workers=2, figures=False)
    assert "dask multiprocessing scheduler: 2 worker process(es) (no dashboard)" in capsys.readouterr().out
    assert result.exit_code == 0, summary(result)
    assert _steps(result, Status.DONE) == {
        (f"p{i}", s) for i in range(2) for s in ("ingest", "estimate", "report")
    } | {(None, "export")}
    assert all((root / "runs" / f"p{i}" / "metrics.json").is_file() for i in range(2))


def test_scheduler_address_runs_on_an_existing_cluster(tmp_path: Path, cluster, capsys) -> None:
    root = tmp_path / "camp"
    simulate_run(root / "a", SimConfig(speed_kmh=160.0, length_km=0.4, seed=61, track_seed=5))
    (root / "campaign.toml").write_text(
        '[[run]]\nid = "a"\nraw = "a/recording.csv"\nmap = "a/channels.toml"\n'
    )
    address = cluster.scheduler.address
    assert address.startswith("tcp://")
    result = run_campaign(root, scheduler=address, figures=False)
    said = capsys.readouterr().out
    assert f"cluster {address}: 2 worker(s)" in said, said
    assert result.exit_code == 0 and (root / "runs" / "a" / "metrics.json").is_file()
    with pytest.raises(ConfigError, match="--workers sizes a local cluster"):
        run_campaign(root, scheduler=address, workers=3)


def test_a_run_cleans_only_its_own_leftovers(tmp_path: Path) -> None:
    """Another run's temporary may belong to a live writer on another host: it is left alone."""
    from trackforce.campaign.steps import _clean_leftovers

    runs = tmp_path / "runs"
    (runs / "a").mkdir(parents=True)
    dead = 2**22 + 12345  # no such process here
    mine = [runs / f".a.tmp-{dead}-x1", runs / "a" / f".profile.parquet.tmp-{dead}-y2"]
    theirs = [runs / f".a.b.tmp-{dead}-z3", runs / f".b.tmp-{dead}-w4"]
    for p in mine[:1] + theirs:
        p.mkdir()
    mine[1].write_text("half a file")
    _clean_leftovers(runs / "a")
    assert [p.exists() for p in mine] == [False, False]
    assert [p.exists() for p in theirs] == [True, True]


def test_two_steps_recording_in_one_folder_at_once_keep_both_keys(tmp_path: Path) -> None:
    """The campaign's export and its report run side by side and both record in
    CAMPAIGN/.steps.json: neither record loses the other's."""
    import threading

    a, b = StepLog(tmp_path), StepLog(tmp_path)  # both read the file before either writes
    barrier = threading.Barrier(2)

    def record(log: StepLog, step: str) -> None:
        barrier.wait()
        for i in range(30):
            log.record(f"{step}", f"key-{step}-{i}")

    threads = [threading.Thread(target=record, args=(log, s)) for log, s in ((a, "export"), (b, "report"))]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    final = StepLog(tmp_path)
    assert final.key("export") == "key-export-29" and final.key("report") == "key-report-29"
    assert [p.name for p in tmp_path.iterdir()] == [STEPS_FILE]  # no lock file left


def _env_threads() -> tuple[str | None, ...]:
    import os

    return tuple(os.environ.get(k) for k in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"))


def test_processes_scheduler_workers_get_one_numerical_thread(monkeypatch: pytest.MonkeyPatch) -> None:
    """As distributed's nanny does: 2 workers on 2 cores must not each start a BLAS/OpenMP
    pool of 2; a value the user set is kept, and the parent's environment is restored."""
    import multiprocessing as mp

    from trackforce.threads import one_thread_env

    for k in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
        monkeypatch.delenv(k, raising=False)
    monkeypatch.setenv("MKL_NUM_THREADS", "3")
    with one_thread_env(), mp.get_context("spawn").Pool(1) as pool:
        assert pool.apply(_env_threads) == ("1", "3", "1")
    assert _env_threads() == (None, "3", None)
