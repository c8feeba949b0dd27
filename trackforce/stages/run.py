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
import json
import os
import socket
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any, TextIO

from schemas.errors import ConfigError
from trackforce.campaign.manifest import Manifest, load_manifest
from trackforce.campaign.outcome import Status
from trackforce.campaign.progress import CampaignResult, summary_table
from trackforce.campaign.runner import Engine, run_campaign_graph
from trackforce.campaign.steps import Settings

LOCK_FILE = ".run.lock"


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


@contextlib.contextmanager
def campaign_lock(out: Path) -> Iterator[None]:
    """``OUT/.run.lock`` held for the command's life; a lock left by a dead
    process of this host (kill -9) is taken over."""
    path = out / LOCK_FILE
    me = {"pid": os.getpid(), "host": socket.gethostname()}
    for _ in range(2):
        try:
            fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
        except FileExistsError:
            try:
                held = json.loads(path.read_text())
            except (OSError, ValueError):
                held = {}
            if (
                held.get("host") == me["host"]
                and isinstance(held.get("pid"), int)
                and not _pid_alive(held["pid"])
            ):
                path.unlink(missing_ok=True)
                continue
            raise ConfigError(
                f"another `trackforce run` (pid {held.get('pid')} on {held.get('host')}) is writing this campaign; "
                f"wait for it, or remove {LOCK_FILE} if it is gone",
                file=out,
            ) from None
        with os.fdopen(fd, "w") as f:
            json.dump(me, f)
        break
    try:
        yield
    finally:
        path.unlink(missing_ok=True)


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
    with campaign_lock(out):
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
