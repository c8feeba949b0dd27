"""The commands that read a run without writing into it (``view``, ``view
--live``, ``calibrate``, ``export``, the campaign report) read it under the run's lock, the one ``ingest``
takes: a read overlapping an ``ingest --force`` of the same run waits for it
instead of mixing the old run's files with the new one's."""

from __future__ import annotations

import fcntl
import os
import shutil
import threading
import time
from collections.abc import Callable
from pathlib import Path

import pytest

from schemas import atomic

WAIT_S = 60.0


def _copy_run(campaign: Path, tmp_path: Path) -> Path:
    run = tmp_path / "camp" / "runs" / "a160"
    shutil.copytree(campaign / "runs" / "a160", run)
    return run


def _wait_for(cond: Callable[[], bool], what: str) -> None:
    deadline = time.monotonic() + WAIT_S
    while not cond():
        assert time.monotonic() < deadline, what
        time.sleep(0.02)


def _read_while_locked(run: Path, read: Callable[..., object]) -> tuple[list[str], list]:
    """Hold ``run``'s lock, start ``read(echo)`` in a thread: it must say that it
    waits and not end while the lock is held; then let it go.  Returns (what
    it said, [its result or its exception])."""
    said: list[str] = []
    out: list = []

    def echo(message: str, *, err: bool = False) -> None:  # typer.echo's shape
        said.append(message)

    def reader() -> None:
        try:
            out.append(read(echo))
        except BaseException as exc:  # handed to the test
            out.append(exc)

    with atomic.locked(run):
        t = threading.Thread(target=reader, daemon=True)
        t.start()
        _wait_for(lambda: bool(said) or not t.is_alive(), "the reader neither waited nor ended")
        assert t.is_alive() and not out, f"read the run while its lock was held: {said} {out}"
        assert any("being written by another process: waiting for it" in m for m in said), said
        time.sleep(0.3)
        assert t.is_alive() and not out  # still waiting
    t.join(WAIT_S)
    assert not t.is_alive()
    return said, out


def test_view_save_waits_for_the_runs_lock(campaign: Path, tmp_path: Path) -> None:
    from trackforce.stages.view import Target, view

    run = _copy_run(campaign, tmp_path)
    rrd = tmp_path / "x.rrd"
    _, out = _read_while_locked(run, lambda echo: view(run, Target(save=rrd), echo=echo))
    assert isinstance(out[0], str) and out[0].startswith(f"wrote {rrd}"), out
    assert rrd.stat().st_size > 0


def test_view_live_reads_the_run_under_its_lock(campaign: Path, tmp_path: Path) -> None:
    from trackforce.stages.view import LiveSource, live_source

    run = _copy_run(campaign, tmp_path)
    _, out = _read_while_locked(run, lambda echo: live_source(run, echo))
    assert isinstance(out[0], LiveSource) and out[0].inputs.time_ns.size > 0, out


def test_export_waits_for_a_runs_lock(campaign: Path, tmp_path: Path) -> None:
    from trackforce.stages.export import export_campaign

    run = _copy_run(campaign, tmp_path)
    out = tmp_path / "dataset"
    _, res = _read_while_locked(run, lambda echo: export_campaign(run.parents[1], out, echo=echo))
    assert not isinstance(res[0], BaseException), res
    assert res[0].runs == ["a160"] and (out / "dataset.json").is_file()


def test_campaign_report_waits_for_a_runs_lock(campaign: Path, tmp_path: Path) -> None:
    from trackforce.stages.report import report_campaign

    run = _copy_run(campaign, tmp_path)
    _, res = _read_while_locked(run, lambda echo: report_campaign(run.parents[1], echo=echo))
    assert res == [run.parents[1] / "report.html"] and res[0].is_file(), res


def _lock_held(run: Path) -> bool:
    """True if some holder has ``run``'s lock (a second open file of it cannot flock it)."""
    lock = run.parent / f".{run.name}.lock"
    try:
        fd = os.open(lock, os.O_RDWR)
    except FileNotFoundError:
        return False
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        return True
    else:
        fcntl.flock(fd, fcntl.LOCK_UN)
        return False
    finally:
        os.close(fd)


class _Read(Exception):
    """Raised after the run was read: the fit itself is not this test's subject."""


def test_calibrate_reads_each_run_under_its_lock(
    campaign: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import trackforce.stages.calibrate as cal

    run = _copy_run(campaign, tmp_path)
    real = cal.load_inputs
    held: list[bool] = []

    def load_inputs(run_dir: Path):  # the real read, noting whether the run's lock is held
        held.append(_lock_held(run_dir))
        real(run_dir)
        raise _Read

    monkeypatch.setattr(cal, "load_inputs", load_inputs)
    with pytest.raises(_Read):
        cal.calibrate_run(run, "halfcoach3")
    assert held == [True]
