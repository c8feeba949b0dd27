"""Faults for every writing command (#13 items 7-9): a full disk and kill -9.

- A full disk (a small tmpfs filled up, where we are root and may mount one;
  else ``ulimit -f 0``, the file-size limit) is exit 3 (the system refused,
  ``trackforce.cli.EXIT_REFUSED``, for the file-size limit too) with one line
  naming the file, never a hang or a traceback, and leaves no temporary and no
  partial output: outputs that existed are untouched, new ones absent.
- kill -9 while a temporary is being written never leaves a partial file
  under an output's name; the temporaries it leaves are removed by the next
  run of a command writing there, which then completes.

Each command runs as a real process (``trackforce`` of this venv) on a small
simulated run.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import resource
import shutil
import signal
import subprocess
import sys
import time
import tomllib
from pathlib import Path

import pyarrow.parquet as pq
import pytest

from samples.simulate import SimConfig, simulate_run
from schemas.atomic import FAULT_PAUSE_ENV
from trackforce.cli import EXIT_REFUSED

TRACKFORCE = str(Path(sys.executable).parent / "trackforce")
TEMP = re.compile(r"^\..+\.(?:tmp|old)-\d+-[A-Za-z0-9_]+(\.\w+)?$")

# command -> (arguments in the work folder W, outputs it writes there)
COMMANDS: dict[str, tuple[list[str], list[str]]] = {
    "simulate": (
        ["simulate", "out", "--length-km", "0.2", "--seed", "2"],
        ["out/recording.csv", "out/channels.toml", "out/reference.csv", "out/truth.json"],
    ),
    "ingest": (
        ["ingest", "sim/recording.csv", "--map", "sim/channels.toml", "--out", "camp", "--quiet"],
        [
            "camp/runs/recording/run.json",
            "camp/runs/recording/recording.parquet",
            "camp/runs/recording/recording.mcap",
            "camp/runs/recording/reference.parquet",
        ],
    ),
    "estimate": (["estimate", "run", "--model", "halfcoach3"], ["run/profile.parquet"]),
    "calibrate": (["calibrate", "run", "--model", "halfcoach3", "--out", "vehicle.toml"], ["vehicle.toml"]),
    "report": (["report", "run"], ["run/metrics.json", "run/figures/profile.png"]),
    "view": (["view", "run", "--save", "replay.rrd"], ["replay.rrd"]),
}


# the default run keeps the quick ones; every command, both ways, runs in `make test-slow`
SLOW_FULL_DISK = {"calibrate"}  # a whole fit before the write that fails (~10-25 s on 2 busy cores)
SLOW_KILL = {"calibrate", "simulate", "report"}


def _commands(slow: set[str]) -> list:
    return [pytest.param(c, marks=pytest.mark.slow) if c in slow else c for c in COMMANDS]


@pytest.fixture(scope="module")
def inputs(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """sim/ (a simulated CSV run) and run/ (it ingested and estimated)."""
    base = tmp_path_factory.mktemp("fault_inputs")
    simulate_run(base / "sim", SimConfig(length_km=0.3, seed=4, format="csv"))
    for args in (
        ["ingest", "sim/recording.csv", "--map", "sim/channels.toml", "--out", "camp", "--quiet"],
        ["estimate", "camp/runs/recording", "--model", "halfcoach3"],
    ):
        subprocess.run([TRACKFORCE, *args], cwd=base, check=True, capture_output=True)
    shutil.copytree(base / "camp" / "runs" / "recording", base / "run")
    return base


def _stage(inputs: Path, work: Path) -> None:
    shutil.copytree(inputs / "sim", work / "sim")
    shutil.copytree(inputs / "run", work / "run")


def _files(work: Path) -> dict[str, str]:
    """Every file under ``work`` -> sha256 (the filler excluded)."""
    return {
        str(p.relative_to(work)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(work.rglob("*"))
        if p.is_file() and p.name != "filler"
    }


def _leftover(name: str) -> bool:
    """A temporary (or a file in one) or a lock file: what a killed writer leaves."""
    parts = Path(name).parts
    return any(TEMP.match(part) for part in parts) or (
        parts[-1].startswith(".") and parts[-1].endswith(".lock")
    )


def _temporaries(work: Path) -> list[str]:
    return sorted(str(p.relative_to(work)) for p in work.rglob(".*") if _leftover(p.name))


def _complete(path: Path) -> None:
    """Raise if ``path`` is not a whole file of its kind."""
    data = path.read_bytes()
    assert data, path
    if path.suffix == ".parquet":
        pq.read_table(path)
    elif path.suffix == ".json":
        json.loads(data)
    elif path.suffix == ".toml":
        tomllib.loads(data.decode())
    elif path.suffix == ".png":
        assert data.startswith(b"\x89PNG") and data.endswith(b"IEND\xaeB`\x82"), path
    elif path.suffix == ".rrd":
        from rerun.chunk import RrdReader

        assert sum(1 for _ in RrdReader(path).stream()) > 0
    elif path.suffix == ".mcap":
        from mcap.reader import make_reader

        with path.open("rb") as f:
            assert sum(1 for _ in make_reader(f).iter_messages()) > 0
    elif path.suffix == ".csv":
        assert data.endswith(b"\n"), path


# --- full disk ----------------------------------------------------------------


def _can_mount() -> bool:
    return hasattr(os, "geteuid") and os.geteuid() == 0 and shutil.which("mount") is not None


class _Disk:
    """A work folder whose disk is full: a tmpfs filled to the last byte, or
    (``ulimit``) a process that may not write a single byte to any file."""

    def __init__(self, work: Path, how: str) -> None:
        self.work, self.how = work, how
        self.mounted = False

    def __enter__(self) -> _Disk:
        self.work.mkdir()
        if self.how == "tmpfs":
            res = subprocess.run(
                ["mount", "-t", "tmpfs", "-o", "size=24m", "tmpfs", str(self.work)], capture_output=True
            )
            if res.returncode != 0:
                pytest.skip(f"cannot mount a tmpfs here: {res.stderr.decode().strip()}")
            self.mounted = True
        return self

    def fill(self) -> None:
        if self.how != "tmpfs":
            return
        fd = os.open(self.work / "filler", os.O_WRONLY | os.O_CREAT, 0o600)
        try:
            for size in (1 << 16, 1):  # big blocks, then the last bytes
                try:
                    while os.write(fd, b"\0" * size):
                        pass
                except OSError:
                    pass
        finally:
            os.close(fd)

    def run(self, args: list[str]) -> subprocess.CompletedProcess[str]:
        def limit() -> None:
            if self.how == "ulimit":
                resource.setrlimit(resource.RLIMIT_FSIZE, (0, 0))

        return subprocess.run(
            [TRACKFORCE, *args], cwd=self.work, capture_output=True, text=True, timeout=300, preexec_fn=limit
        )

    def __exit__(self, *exc: object) -> None:
        if self.mounted:
            subprocess.run(["umount", "-l", str(self.work)], check=False)


FULL_DISK = [
    pytest.param("tmpfs", marks=pytest.mark.skipif(not _can_mount(), reason="needs root to mount a tmpfs")),
    pytest.param("ulimit", marks=pytest.mark.slow) if _can_mount() else pytest.param("ulimit"),
]


@pytest.mark.parametrize("how", FULL_DISK)
@pytest.mark.parametrize("command", _commands(SLOW_FULL_DISK))
def test_full_disk_is_one_line_exit_3_no_temporary_no_partial_output(
    inputs: Path, tmp_path: Path, command: str, how: str
) -> None:
    args, outputs = COMMANDS[command]
    with _Disk(tmp_path / "w", how) as disk:
        _stage(inputs, disk.work)
        before = _files(disk.work)
        disk.fill()
        t0 = time.monotonic()
        res = disk.run(args)
        took = time.monotonic() - t0
        # a full disk or a file-size limit: the system refused, not the input (3)
        assert res.returncode == EXIT_REFUSED, (res.returncode, res.stderr)
        errors = [x for x in res.stderr.splitlines() if x.strip()]
        assert len(errors) == 1 and "Traceback" not in res.stderr, res.stderr
        assert ("No space left on device" if how == "tmpfs" else "File too large") in errors[0], errors[0]
        assert any(Path(o).name in errors[0] or Path(o).parent.name in errors[0] for o in outputs), errors[0]
        assert took < 120, f"{command} took {took:.0f} s to fail"
        assert _temporaries(disk.work) == []
        assert _files(disk.work) == before  # nothing new, nothing changed, nothing half-written


# --- kill -9 ------------------------------------------------------------------


def _kill_while_writing(work: Path, args: list[str]) -> tuple[bool, int]:
    """Start the command and kill -9 it as soon as a temporary of ours shows up
    in ``work``: (whether one did before it finished, its exit status)."""
    # every finished temporary is held 2 s before its rename (schemas.atomic's
    # fault hook), so the kill lands mid-write even for a write of microseconds
    env = os.environ | {FAULT_PAUSE_ENV: "2"}
    proc = subprocess.Popen(
        [TRACKFORCE, *args], cwd=work, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, env=env
    )
    seen = False
    try:
        while proc.poll() is None:
            if any(TEMP.match(p.name) for p in work.rglob(".*")):
                proc.send_signal(signal.SIGKILL)
                seen = True
                break
            time.sleep(0.0005)
        return seen, proc.wait(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        assert proc.stderr is not None
        proc.stderr.close()


@pytest.mark.parametrize("command", _commands(SLOW_KILL))
def test_kill_9_mid_write_leaves_no_partial_output_and_the_next_run_cleans_up(
    inputs: Path, tmp_path: Path, command: str
) -> None:
    args, outputs = COMMANDS[command]
    work = tmp_path / "w"
    work.mkdir()
    _stage(inputs, work)
    before = _files(work)
    for _attempt in range(5):  # a quick write may be renamed before the signal lands: kill again
        seen, status = _kill_while_writing(work, args)
        assert seen and status == -signal.SIGKILL, "the kill must land while a temporary exists"
        if _temporaries(work):
            break
    assert _temporaries(work), "a kill -9 mid-write leaves its temporary (nothing can remove it then)"
    after = _files(work)
    for name, sha in after.items():  # every output is whole: the old one, or a complete new one
        if before.get(name) != sha and not _leftover(name):
            _complete(work / name)
    res = subprocess.run([TRACKFORCE, *args], cwd=work, capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr
    assert _temporaries(work) == []  # the dead process's leftovers are gone
    for o in outputs:
        _complete(work / o)


def _run_two(work: Path, a: list[str], b: list[str]) -> list[subprocess.CompletedProcess[str]]:
    procs = [
        subprocess.Popen(
            [TRACKFORCE, *x], cwd=work, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
        )
        for x in (a, b)
    ]
    return [subprocess.CompletedProcess(p.args, p.wait(timeout=300), *p.communicate()) for p in procs]


def test_two_view_saves_to_one_file_leave_one_whole_replay(inputs: Path, tmp_path: Path) -> None:
    work = tmp_path / "w"
    work.mkdir()
    _stage(inputs, work)
    shutil.copytree(inputs / "run", work / "run2")
    results = _run_two(work, ["view", "run", "--save", "x.rrd"], ["view", "run2", "--save", "x.rrd"])
    assert [r.returncode for r in results] == [0, 0], [r.stderr for r in results]
    _complete(work / "x.rrd")
    assert _temporaries(work) == []


def test_two_reports_on_one_run_leave_whole_figures(inputs: Path, tmp_path: Path) -> None:
    work = tmp_path / "w"
    work.mkdir()
    _stage(inputs, work)
    results = _run_two(work, ["report", "run"], ["report", "run"])
    assert [r.returncode for r in results] == [0, 0], [r.stderr for r in results]
    for p in (work / "run" / "figures").iterdir():
        _complete(p)
    _complete(work / "run" / "metrics.json")
    assert _temporaries(work) == []


def _ingest_step_map(run: Path) -> str:
    """The channel map's sha256 that the run's profile was estimated from (its provenance)."""
    from schemas.tables import META_PROVENANCE, read_json_meta

    prov = read_json_meta(pq.read_schema(run / "profile.parquet"), META_PROVENANCE) or []
    return next(str(s["parameters"]["channel_map"]["sha256"]) for s in prov if s.get("step") == "ingest")


@pytest.mark.parametrize("second", ["estimate", pytest.param("report", marks=pytest.mark.slow)])
def test_estimate_or_report_during_an_ingest_force_of_the_run_waits_for_it(
    inputs: Path, tmp_path: Path, second: str
) -> None:
    """Two commands writing one run: an ``estimate`` (or ``report``) started while
    ``ingest --force`` replaces the run waits for it, so what it writes lands in
    the new run folder and is of the new recording, never of the old one."""
    work = tmp_path / "w"
    work.mkdir()
    _stage(inputs, work)
    ingest = ["ingest", "sim/recording.csv", "--out", "camp", "--quiet", "--force"]
    base = (work / "sim" / "channels.toml").read_text()
    subprocess.run([TRACKFORCE, *ingest, "--map", "sim/channels.toml"], cwd=work, check=True)
    run = work / "camp" / "runs" / "recording"
    subprocess.run([TRACKFORCE, "estimate", str(run), "--model", "halfcoach3"], cwd=work, check=True)
    # the same recording under a changed map: another ingest, told apart by the map's sha256
    (work / "sim" / "map2.toml").write_text(base.replace("[run]", '[run]\noperator = "second ingest"', 1))
    # every temporary of the ingest held 6 s before its rename: long enough for the second command to
    # start (import and all) on a loaded machine while the ingest still holds the run (3 s was not)
    env = os.environ | {FAULT_PAUSE_ENV: "6"}
    proc = subprocess.Popen(
        [TRACKFORCE, *ingest, "--map", "sim/map2.toml"], cwd=work, env=env, stderr=subprocess.PIPE, text=True
    )
    try:
        deadline = time.monotonic() + 60
        while not any(TEMP.match(p.name) for p in (work / "camp" / "runs").iterdir()):
            assert proc.poll() is None and time.monotonic() < deadline, "the ingest never wrote"
            time.sleep(0.005)
        args = (
            ["estimate", str(run), "--model", "halfcoach3"] if second == "estimate" else ["report", str(run)]
        )
        res = subprocess.run([TRACKFORCE, *args], cwd=work, capture_output=True, text=True, timeout=300)
    finally:
        assert proc.wait(timeout=300) == 0, proc.communicate()[1]
    new_map = json.loads((run / "run.json").read_text())["channel_map"]["sha256"]
    if second == "estimate":
        assert res.returncode == 0, res.stderr
        assert "being written by another process: waiting for it" in res.stderr, res.stderr
        assert _ingest_step_map(run) == new_map  # of the new recording, in the new folder
    else:  # the new run has no profile yet: the report says so instead of reporting the old one
        assert res.returncode == 2 and "no profile.parquet" in res.stderr, (res.returncode, res.stderr)
        assert not (run / "metrics.json").exists()
    assert _temporaries(work) == []


def test_view_save_never_follows_a_symlink_planted_at_a_guessable_temporary(
    inputs: Path, tmp_path: Path
) -> None:
    from typer.testing import CliRunner

    from trackforce.cli import app

    victim = tmp_path / "victim.txt"
    victim.write_text("precious")
    out = tmp_path / "out"
    out.mkdir()
    for guess in (".x.rrd.tmp", f".x.rrd.tmp-{os.getpid()}", ".x.rrd.tmp.rrd"):
        (out / guess).symlink_to(victim)
    res = CliRunner().invoke(app, ["view", str(inputs / "run"), "--save", str(out / "x.rrd")])
    assert res.exit_code == 0, res.output
    assert victim.read_text() == "precious"
    _complete(out / "x.rrd")


# --- a campaign's replay (several runs merged into one .rrd) on a full disk ------------


def _campaign(inputs: Path, work: Path) -> None:
    for run_id in ("a", "b"):
        run = work / "camp" / "runs" / run_id
        shutil.copytree(inputs / "run", run)
        meta = json.loads((run / "run.json").read_text())
        (run / "run.json").write_text(json.dumps(meta | {"run_id": run_id}))  # two runs, two ids


@pytest.fixture(scope="module")
def campaign_replay_bytes(inputs: Path, tmp_path_factory: pytest.TempPathFactory) -> int:
    """The size of the two-run replay, written where there is room."""
    work = tmp_path_factory.mktemp("replay_size")
    _campaign(inputs, work)
    subprocess.run([TRACKFORCE, "view", "camp", "--save", "r.rrd"], cwd=work, check=True, capture_output=True)
    return (work / "r.rrd").stat().st_size


@pytest.mark.parametrize(
    ("how", "room"),
    [
        pytest.param("tmpfs", 0.0, marks=pytest.mark.skipif(not _can_mount(), reason="needs root")),
        # room for the two recordings but not for the merged file: rerun's own merge is refused
        pytest.param("tmpfs", 1.3, marks=pytest.mark.skipif(not _can_mount(), reason="needs root")),
        pytest.param("ulimit", 0.0),
        pytest.param("ulimit", 0.7),  # each recording fits under the limit, the merged file does not
    ],
)
def test_a_campaign_replay_on_a_full_disk_is_exit_3_naming_the_file(
    inputs: Path, tmp_path: Path, campaign_replay_bytes: int, how: str, room: float
) -> None:
    size = campaign_replay_bytes
    with _Disk(tmp_path / "w", how) as disk:
        _campaign(inputs, disk.work)
        before = _files(disk.work)
        limit = 0
        if how == "tmpfs":
            disk.fill()
            if room:  # free what the recordings need, not what the merged file needs as well
                filler = disk.work / "filler"
                with filler.open("r+b") as f:
                    f.truncate(max(0, filler.stat().st_size - int(room * size)))
        else:
            limit = int(room * size)

        def rlimit() -> None:
            if how == "ulimit":
                resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))

        res = subprocess.run(
            [TRACKFORCE, "view", "camp", "--save", "replay.rrd"],
            cwd=disk.work,
            capture_output=True,
            text=True,
            timeout=300,
            preexec_fn=rlimit,
        )
        assert res.returncode == EXIT_REFUSED, (res.returncode, res.stderr)
        errors = [x for x in res.stderr.splitlines() if x.strip()]
        assert len(errors) == 1 and "Traceback" not in res.stderr, res.stderr
        assert ("No space left on device" if how == "tmpfs" else "File too large") in errors[0], errors[0]
        assert errors[0].startswith("error: replay.rrd: "), errors[0]  # the output, not a temporary
        assert _temporaries(disk.work) == []
        assert _files(disk.work) == before


# --- stale temporaries on shared storage ---------------------------------------------


def test_ingest_removes_a_dead_writers_run_temporary_and_leaves_another_hosts(
    inputs: Path, tmp_path: Path
) -> None:
    """kill -9 left a run temporary here; another host (the campaign on NFS) is writing one
    right now: the next ingest removes the first, leaves the second and says so."""
    from schemas import atomic

    work = tmp_path / "w"
    work.mkdir()
    _stage(inputs, work)
    runs = work / "camp" / "runs"
    runs.mkdir(parents=True)
    dead = subprocess.run(
        [sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True
    )
    host, digest = atomic._host()
    boot = atomic._boot_id()
    ours = runs / f".recording.tmp-{int(dead.stdout)}-{host}_{digest}_{boot}_4242_k1lled"
    theirs = runs / f".other.tmp-{int(dead.stdout)}-node7_0badf0_{boot}_4242_al1ve"
    for p in (ours, theirs):
        p.mkdir()
        (p / "recording.parquet").write_bytes(b"half")
    args = ["ingest", "sim/recording.csv", "--map", "sim/channels.toml", "--out", "camp"]
    res = subprocess.run([TRACKFORCE, *args], cwd=work, capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr
    assert not ours.exists() and theirs.exists()
    assert "left 1 temporary" in res.stderr and "another host (node7)" in res.stderr, res.stderr
    assert (runs / "recording" / "run.json").exists()
