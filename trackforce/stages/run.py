"""``trackforce run CAMPAIGN``: every step of every run of a campaign, on Dask, resumable,
then the campaign's dataset (``CAMPAIGN/dataset/``, as ``trackforce export``) and its
HTML report (``CAMPAIGN/report.html``, as ``trackforce report CAMPAIGN``).

Reads and validates ``CAMPAIGN/campaign.toml`` (nothing runs if it is
refused), takes the campaign's lock (two ``run`` commands never write one
campaign at once), runs the graph (:mod:`trackforce.campaign.runner`) and
prints the summary table.  The exit code is 0 when every run is complete,
2 when some run was refused for bad input, 1 after an internal error.
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import os
import socket
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any, TextIO

from schemas import atomic
from schemas.errors import ConfigError
from trackforce.campaign.manifest import Manifest, load_manifest
from trackforce.campaign.outcome import Status
from trackforce.campaign.progress import CampaignResult, summary_table
from trackforce.campaign.runner import Engine, run_campaign_graph
from trackforce.campaign.steps import Settings

LOCK_FILE = ".run.lock"


def _holder(fd: int) -> dict[str, Any]:
    """What the lock file open at ``fd`` says of its holder ({} if nothing readable)."""
    try:
        os.lseek(fd, 0, os.SEEK_SET)
        held = json.loads(os.read(fd, 4096) or b"{}")
    except (OSError, ValueError):
        return {}
    return held if isinstance(held, dict) else {}


def _who(held: dict[str, Any]) -> str:
    since = held.get("since")
    when = (
        f", since {time.strftime('%Y-%m-%d %H:%M:%S', time.localtime(since))}"
        if isinstance(since, float)
        else ""
    )
    return f"pid {held.get('pid')} on {held.get('host')}{when}"


@contextlib.contextmanager
def campaign_lock(out: Path, echo: Callable[[str], None] | None = None) -> Iterator[None]:
    """``OUT/.run.lock`` held for the command's life, so two ``trackforce run``
    never write one campaign at once: a ``flock`` (the kernel releases it when
    its holder dies, kill -9 included), and in the file who holds it (pid,
    host, since when) for the message that refuses a second command.

    A lock file whose flock is free but that names a holder was left by a
    killed ``run`` of this host: it is taken over, and ``echo`` says whose it
    was (a reused pid does not matter: the flock says the holder is gone).
    Left alone, with a message saying to remove it if that run is gone: one
    written on another host (shared storage whose file system may not carry
    flocks between hosts: a free flock proves nothing there), and one of an
    earlier trackforce (no flock) whose pid is alive here.  Held, it is left
    by :func:`schemas.atomic.clean_stale` (which removes only the lock files
    it can flock), so a write into the campaign folder never removes it.
    """
    path = out / LOCK_FILE
    host = socket.gethostname()
    while True:
        fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW | os.O_CLOEXEC, 0o644)
        try:
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                raise ConfigError(
                    f"another `trackforce run` ({_who(_holder(fd))}) is writing this campaign; "
                    "wait for it to finish",
                    file=out,
                ) from None
            if not atomic.same_file(fd, path):  # its holder removed it as we opened it: take the new one
                os.close(fd)
                continue
            held = _holder(fd)
            if held.get("pid") is not None:  # a holder that never removed the file: killed?
                same_host = held.get("host") == host
                old_alive = (
                    not held.get("flock")
                    and isinstance(held.get("pid"), int)
                    and atomic.pid_alive(held["pid"])
                )
                if not same_host or old_alive:
                    why = "on another host" if not same_host else "by an earlier trackforce, its pid alive"
                    raise ConfigError(
                        f"a `trackforce run` ({_who(held)}) left {LOCK_FILE} here {why}: it may still be "
                        f"writing this campaign; wait for it, or remove {LOCK_FILE} if it is gone",
                        file=out,
                    )
                if echo is not None:
                    echo(
                        f"{path}: taking over the lock of a `trackforce run` that is gone ({_who(held)}; "
                        "killed?): its unfinished steps are redone"
                    )
        except BaseException:
            os.close(fd)
            raise
        break
    try:
        me = {"pid": os.getpid(), "host": host, "since": time.time(), "flock": True}
        os.ftruncate(fd, 0)
        os.pwrite(fd, json.dumps(me).encode(), 0)
        yield
    finally:
        if atomic.same_file(fd, path):
            with contextlib.suppress(FileNotFoundError):
                path.unlink()
        os.close(fd)


def _preflight(manifest: Manifest, out: Path) -> None:
    """Checks that would fail every run: the parameter file, the output folder."""
    if manifest.params is not None:
        from trackforce.vehicle import load_vehicle

        load_vehicle(manifest.params, manifest.model)
    if out.exists() and not out.is_dir():
        raise ConfigError("exists and is not a folder", file=out)


def run_campaign(
    campaign: Path,
    *,
    scheduler: str = "local",
    workers: int | None = None,
    out: Path | None = None,
    memory_limit: str | None = None,
    figures: bool = True,
    rehash: bool = False,
    client: Any = None,
    echo: Callable[[str], None] = print,
    progress_stream: TextIO | None = None,
) -> CampaignResult:
    """Ingest, (calibrate,) estimate and report every run of ``campaign``.

    ``out``: where ``runs/<id>/`` go (default: the campaign folder itself);
    ``client``: an existing ``distributed.Client`` to run on (else ``scheduler``).

    Examples
    --------
    >>> result = run_campaign(Path("my_campaign"), workers=2)  # doctest: +SKIP
    >>> result.exit_code  # doctest: +SKIP
    0
    """
    engine = Engine(scheduler, workers, **({"memory_limit": memory_limit} if memory_limit else {}))
    manifest = load_manifest(campaign)
    out = (out or manifest.root).resolve()
    _preflight(manifest, out)
    out.mkdir(parents=True, exist_ok=True)
    settings = Settings(
        str(manifest.params) if manifest.params else None,
        manifest.model,
        manifest.band,
        figures=figures,
        limits=str(manifest.limits) if manifest.limits else None,
    )
    cal = f"; calibration on {', '.join(manifest.calibration)}" if manifest.calibration else ""
    echo(f"campaign {manifest.path}: {len(manifest.runs)} run(s){cal} -> {out}")
    with campaign_lock(out, echo):
        result = run_campaign_graph(
            manifest,
            out,
            settings,
            engine,
            client=client,
            rehash=rehash,
            echo=echo,
            progress_stream=progress_stream,
        )
    echo(summary_table(result))
    for o in result.outcomes.values():
        if o.status == Status.FAILED and o.detail:
            echo(f"--- {o.run_id or 'campaign'} {o.step.value}: internal error ---\n{o.detail.rstrip()}")
    return result
