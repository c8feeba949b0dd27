"""``trackforce run``'s campaign lock (``CAMPAIGN/.run.lock``): a second run of
the campaign is refused while the first holds it, even after writes into the
campaign folder; the lock of a ``run`` killed with kill -9 is taken over, with
a message saying whose it was, whether or not its pid now belongs to another
process."""

from __future__ import annotations

import json
import os
import socket
from pathlib import Path

import pytest
from conftest import holder_killed_after

from schemas import atomic
from schemas.errors import ConfigError
from trackforce.stages.run import LOCK_FILE, campaign_lock


def test_a_second_run_is_refused_while_the_first_holds_the_lock_even_after_a_write_beside_it(
    tmp_path: Path,
) -> None:
    with campaign_lock(tmp_path):
        # what a run writes into the campaign folder (the dataset, report.html) cleans
        # the folder's stale temporaries and unheld locks first: not this one
        atomic.write_text(tmp_path / "report.html", "<html></html>")
        assert (tmp_path / LOCK_FILE).exists()
        with pytest.raises(ConfigError, match=rf"another `trackforce run` \(pid {os.getpid()} on "):
            with campaign_lock(tmp_path):
                pass
    assert not (tmp_path / LOCK_FILE).exists()


def test_the_lock_of_a_run_killed_with_kill_9_is_taken_over_with_a_message(tmp_path: Path) -> None:
    code = (
        "import sys, time\nfrom pathlib import Path\nfrom trackforce.stages.run import campaign_lock\n"
        f"with campaign_lock(Path({str(tmp_path)!r})):\n    print('in', flush=True)\n    time.sleep(60)\n"
    )
    with holder_killed_after(code) as proc:
        with pytest.raises(ConfigError, match=rf"another `trackforce run` \(pid {proc.pid} "):
            with campaign_lock(tmp_path):
                pass
    assert (tmp_path / LOCK_FILE).exists()  # kill -9: nobody removed it
    said: list[str] = []
    with campaign_lock(tmp_path, said.append):
        held = json.loads((tmp_path / LOCK_FILE).read_text())
        assert held["pid"] == os.getpid()
    assert len(said) == 1 and "taking over the lock" in said[0] and f"pid {proc.pid} " in said[0], said
    assert not (tmp_path / LOCK_FILE).exists()


def test_a_killed_runs_lock_is_taken_over_when_its_pid_was_reused(tmp_path: Path) -> None:
    # what a run killed long ago leaves, its pid since given to another live process (here: our parent)
    reused = os.getppid()
    held = {"pid": reused, "host": socket.gethostname(), "since": 1.0e9, "flock": True}
    (tmp_path / LOCK_FILE).write_text(json.dumps(held))
    said: list[str] = []
    with campaign_lock(tmp_path, said.append):
        pass
    assert len(said) == 1 and f"pid {reused} " in said[0], said


def test_a_lock_left_on_another_host_is_not_taken_over(tmp_path: Path) -> None:
    held = {"pid": 12345, "host": "another-host.example", "since": 1.0e9, "flock": True}
    (tmp_path / LOCK_FILE).write_text(json.dumps(held))
    with pytest.raises(ConfigError, match=rf"on another host: .*remove {LOCK_FILE} if it is gone"):
        with campaign_lock(tmp_path):
            pass
    assert json.loads((tmp_path / LOCK_FILE).read_text()) == held
