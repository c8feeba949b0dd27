"""The one atomic writer (schemas/atomic.py): unique temporaries, no symlink
following, cleanup on failure, stale temporaries of dead processes removed."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import holder_killed_after

from schemas import atomic


def _leftovers(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir() if p.name.startswith("."))


def test_atomic_file_renames_on_success_and_leaves_no_temporary(tmp_path: Path) -> None:
    out = tmp_path / "a.json"
    atomic.write_text(out, "{}")
    assert out.read_text() == "{}"
    assert _leftovers(tmp_path) == []


def test_atomic_file_failure_keeps_old_content_and_removes_temporary(tmp_path: Path) -> None:
    out = tmp_path / "a.json"
    out.write_text("old")
    with pytest.raises(RuntimeError), atomic.atomic_file(out) as tmp:
        tmp.write_text("half")
        raise RuntimeError("disk full")
    assert out.read_text() == "old"
    assert _leftovers(tmp_path) == []


def test_planted_symlink_at_a_guessable_name_is_not_followed(tmp_path: Path) -> None:
    victim = tmp_path / "victim.txt"
    victim.write_text("precious")
    out_dir = tmp_path / "out"
    out_dir.mkdir()
    for guess in (".x.rrd.tmp", f".x.rrd.tmp-{os.getpid()}", ".x.rrd.tmp.png"):
        (out_dir / guess).symlink_to(victim)
    atomic.write_bytes(out_dir / "x.rrd", b"data")
    assert victim.read_text() == "precious"
    assert (out_dir / "x.rrd").read_bytes() == b"data"


def test_symlink_at_the_target_is_replaced_not_followed(tmp_path: Path) -> None:
    victim = tmp_path / "victim.txt"
    victim.write_text("precious")
    link = tmp_path / "out.txt"
    link.symlink_to(victim)
    atomic.write_text(link, "new")
    assert victim.read_text() == "precious"
    assert not link.is_symlink() and link.read_text() == "new"


def test_two_writers_get_distinct_temporaries(tmp_path: Path) -> None:
    out = tmp_path / "x.bin"
    with atomic.atomic_file(out) as a, atomic.atomic_file(out) as b:
        assert a != b
        a.write_bytes(b"a")
        b.write_bytes(b"b")
    assert out.read_bytes() == b"a"  # the last rename wins, whole
    assert _leftovers(tmp_path) == []


def test_atomic_dir_replace_swaps_whole_folder(tmp_path: Path) -> None:
    target = tmp_path / "run"
    target.mkdir()
    (target / "old.txt").write_text("old")
    with atomic.atomic_dir(target, replace=True) as tmp:
        (tmp / "new.txt").write_text("new")
    assert sorted(p.name for p in target.iterdir()) == ["new.txt"]
    assert _leftovers(tmp_path) == []


def test_atomic_dir_refuses_existing_without_replace_and_cleans_up(tmp_path: Path) -> None:
    target = tmp_path / "run"
    target.mkdir()
    with pytest.raises(FileExistsError), atomic.atomic_dir(target) as tmp:
        (tmp / "new.txt").write_text("new")
    assert list(target.iterdir()) == []
    assert _leftovers(tmp_path) == []


def _dead_pid() -> int:
    dead = subprocess.run(
        [sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True
    )
    return int(dead.stdout)


def _name(
    target: str,
    pid: int,
    *,
    host: tuple[str, str] | None = None,
    boot: str | None = None,
    start: int | None = None,
    rest: str = "abc123",
) -> str:
    """A temporary's name as atomic writes it, with the writer's identity given."""
    h, digest = host or atomic._host()
    b = boot or atomic._boot_id()
    st = start if start is not None else (atomic._start_time(pid) or 0)
    return f".{target}.tmp-{pid}-{h}_{digest}_{b}_{st}_{rest}"


def test_clean_stale_removes_dead_process_temporaries_only(tmp_path: Path) -> None:
    dead_pid = _dead_pid()
    stale_file = tmp_path / _name("a.parquet", dead_pid, start=12345)
    stale_file.write_text("x")
    stale_dir = tmp_path / _name("run1", dead_pid, start=12345, rest="zz9")
    stale_dir.mkdir()
    (stale_dir / "f").write_text("x")
    live = tmp_path / _name("b.parquet", os.getpid())
    live.write_text("x")
    keep = tmp_path / ".gitignore"
    keep.write_text("x")
    removed = atomic.clean_stale(tmp_path)
    assert sorted(p.name for p in removed) == sorted([stale_file.name, stale_dir.name])
    assert live.exists() and keep.exists()


def test_clean_stale_trusts_no_pid_of_another_host_and_says_so(tmp_path: Path) -> None:
    """Shared storage (NFS, a cluster): a PID means nothing here if another host wrote it."""
    dead_pid = _dead_pid()
    own_host, _ = atomic._host()
    theirs = tmp_path / _name("a.parquet", dead_pid, host=("node7", "0badf0"), start=99)
    same_short_name = tmp_path / _name("b.parquet", dead_pid, host=(own_host, "0badf0"), start=99)
    earlier_version = tmp_path / f".c.parquet.tmp-{dead_pid}-abc123"  # no host in the name
    for p in (theirs, same_short_name, earlier_version):
        p.write_text("half")
    report = atomic.stale_report(tmp_path)
    assert report.removed == []
    assert {p.name: why for p, why in report.left} == {
        theirs.name: "written on another host (node7) or PID namespace: shared storage, its writer may be alive there",
        same_short_name.name: f"written on another host ({own_host}) or PID namespace: shared storage, its writer may be alive there",
        earlier_version.name: "no host in its name (written by an earlier trackforce): it may be another host's",
    }
    line = report.describe()
    assert line.startswith("left 3 temporaries in ") and "node7" in line and "\n" not in line
    assert all(p.exists() for p in (theirs, same_short_name, earlier_version))


def test_clean_stale_knows_a_reused_pid_and_an_earlier_boot(tmp_path: Path) -> None:
    """A live PID is not a live writer: the process must also have started when the writer did."""
    me = os.getpid()
    start = atomic._start_time(me)
    assert start, "this test needs /proc/PID/stat"
    reused = tmp_path / _name("a.json", me, start=start - 1)  # my PID, but a process that started earlier
    rebooted = tmp_path / _name("b.json", me, boot="ffffff" if atomic._boot_id() != "ffffff" else "eeeeee")
    mine = tmp_path / _name("c.json", me)  # this very process: alive
    for p in (reused, rebooted, mine):
        p.write_text("x")
    report = atomic.stale_report(tmp_path)
    assert sorted(p.name for p in report.removed) == sorted([reused.name, rebooted.name])
    assert [(p.name, why) for p, why in report.left] == [(mine.name, f"its writer (PID {me}) is running")]


def test_a_temporary_carries_its_writers_host_boot_and_start(tmp_path: Path) -> None:
    import socket

    with atomic.atomic_file(tmp_path / "a.json") as tmp:
        m = atomic._WRITER_RE.match(tmp.name)
        assert m is not None, tmp.name
        assert int(m.group("pid")) == os.getpid() and int(m.group("start")) == atomic._start_time(os.getpid())
        assert m.group("host") == (re.sub(r"[^A-Za-z0-9]", "", socket.gethostname())[:24] or "host")
        assert atomic.why_alive(tmp.name) is not None  # ours, while we write it
        tmp.write_text("{}")
    assert atomic.why_alive(tmp.name) is not None  # still this process


def test_full_disk_leaves_no_temporary(tmp_path: Path) -> None:
    """A write that fails for lack of space (simulated by ulimit -f in a child) leaves nothing."""
    code = (
        "import resource, signal, sys\n"
        "signal.signal(signal.SIGXFSZ, signal.SIG_IGN)\n"
        "resource.setrlimit(resource.RLIMIT_FSIZE, (4096, 4096))\n"
        "from pathlib import Path\n"
        "from schemas import atomic\n"
        "try:\n"
        f"    atomic.write_bytes(Path({str(tmp_path / 'big.bin')!r}), b'x' * 100000)\n"
        "except OSError as e:\n"
        "    print('OSError', e.errno); sys.exit(3)\n"
    )
    res = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, cwd=Path(__file__).parents[1]
    )
    assert res.returncode == 3, res.stderr
    assert list(tmp_path.iterdir()) == []


def test_outputs_get_the_umask_permissions_not_the_temporarys_private_ones(tmp_path: Path) -> None:
    old = os.umask(0o022)
    try:
        atomic.write_text(tmp_path / "a.json", "{}")
        with atomic.atomic_dir(tmp_path / "run") as tmp:
            (tmp / "f").write_text("x")
    finally:
        os.umask(old)
    assert (tmp_path / "a.json").stat().st_mode & 0o777 == 0o644
    assert (tmp_path / "run").stat().st_mode & 0o777 == 0o755


def test_an_oserror_while_writing_names_the_target_not_the_temporary(tmp_path: Path) -> None:
    import errno

    out = tmp_path / "x.rrd"
    with pytest.raises(OSError) as info, atomic.atomic_file(out):
        raise OSError(errno.ENOSPC, "No space left on device")
    assert info.value.errno == errno.ENOSPC and info.value.filename == str(out)
    assert _leftovers(tmp_path) == []


def test_clean_stale_knows_temporaries_with_a_suffix(tmp_path: Path) -> None:
    dead = subprocess.run(
        [sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True
    )
    stale = tmp_path / (
        _name("profile.png", int(dead.stdout), start=7, rest="k2j_9x") + ".png"
    )  # suffix=".png"
    stale.write_bytes(b"half")
    assert atomic.clean_stale(tmp_path) == [stale]


def test_every_write_first_removes_dead_writers_temporaries(tmp_path: Path) -> None:
    dead = subprocess.run(
        [sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True
    )
    stale = tmp_path / _name("a.json", int(dead.stdout), start=7)
    stale.write_text("half")
    atomic.write_text(tmp_path / "b.json", "{}")
    assert not stale.exists()


def test_locked_makes_a_second_holder_wait_and_removes_its_file(tmp_path: Path) -> None:
    import threading

    target = tmp_path / "run"
    order: list[str] = []
    waited: list[bool] = []
    inside = threading.Event()

    def second() -> None:
        inside.wait()
        with atomic.locked(target, on_wait=lambda: waited.append(True)):
            order.append("second")

    t = threading.Thread(target=second)
    with atomic.locked(target):
        t.start()
        inside.set()
        t.join(0.3)  # it cannot get in while we hold the lock
        assert t.is_alive()
        order.append("first")
    t.join(10)
    assert order == ["first", "second"] and waited == [True]
    assert _leftovers(tmp_path) == []


def test_a_lock_left_by_a_killed_holder_is_free_and_cleaned(tmp_path: Path) -> None:
    target = tmp_path / "run"
    code = (
        "import os, sys, time\nfrom pathlib import Path\nfrom schemas import atomic\n"
        f"with atomic.locked(Path({str(target)!r})):\n    print('in', flush=True)\n    time.sleep(60)\n"
    )
    with holder_killed_after(code):
        assert atomic.clean_stale(tmp_path) == []  # held: left alone
    assert (tmp_path / ".run.lock").exists()  # kill -9: nobody removed it, but nobody holds it
    with atomic.locked(target):  # free at once
        pass
    (tmp_path / ".run.lock").write_text("")  # as a killed holder leaves it
    assert atomic.clean_stale(tmp_path) == [tmp_path / ".run.lock"]


def test_atomic_dir_replace_swaps_in_one_step_where_the_system_can(tmp_path: Path) -> None:
    target = tmp_path / "dataset"
    target.mkdir()
    (target / "old.txt").write_text("old")
    with atomic.atomic_dir(target, replace=True) as tmp:
        (tmp / "new.txt").write_text("new")
        assert (target / "old.txt").exists()  # the old folder is whole until the swap
    assert sorted(p.name for p in target.iterdir()) == ["new.txt"]
    assert _leftovers(tmp_path) == []
    if sys.platform.startswith("linux"):
        a, b = tmp_path / "a", tmp_path / "b"
        a.mkdir()
        b.mkdir()
        (a / "x").touch()
        assert atomic._exchange(a, b)
        assert (b / "x").exists() and not (a / "x").exists()


def test_a_temporary_of_another_pid_namespace_is_left_alone(tmp_path: Path) -> None:
    """Two containers of one host share its name, its boot and a volume, not their PIDs:
    a writer in another PID namespace (unshare -p, where root may) is not judged by ours."""
    import shutil

    if shutil.which("unshare") is None or os.geteuid() != 0:
        pytest.skip("needs unshare and root")
    code = (
        "import sys; from pathlib import Path; from schemas import atomic\n"
        "with atomic.atomic_file(Path(sys.argv[1])) as tmp:\n"
        "    print(tmp.name, flush=True); import os; os._exit(0)\n"  # a kill -9: the temporary stays
    )
    res = subprocess.run(
        ["unshare", "-pf", "--mount-proc", sys.executable, "-c", code, str(tmp_path / "a.json")],
        capture_output=True,
        text=True,
        cwd=Path(__file__).parents[1],
    )
    if res.returncode != 0:
        pytest.skip(f"unshare refused here: {res.stderr.strip()[:200]}")
    left = tmp_path / res.stdout.strip()
    assert left.exists()
    report = atomic.stale_report(tmp_path)
    assert report.removed == [] and [p for p, _ in report.left] == [left]
    assert "PID namespace" in report.left[0][1]
