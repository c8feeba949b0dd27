"""Run every step of every run of a campaign on Dask.

The graph: per run ``ingest -> estimate -> report``; with a ``[calibration]``
table, ``calibrate`` waits for the ingest of its runs and every estimate
waits for it.  Runs are independent of each other, so they spread over the
workers; a task carries paths and parameters, and returns a small
:class:`~trackforce.campaign.outcome.Outcome`.

Engines (``scheduler``):

- ``local`` (default): a ``distributed.LocalCluster`` of worker processes on
  this machine, one thread each, each with a memory limit (a worker over it
  is restarted by its nanny and its task retried elsewhere), and a dashboard;
- ``processes``: Dask's plain multiprocessing scheduler: no cluster, no
  network port, no dashboard (batch machines that allow no local server);
- ``tcp://HOST:PORT`` (or any scheduler address): an existing cluster; its
  workers must see the campaign's paths (shared storage).

A ``distributed.Client`` may also be passed in directly (tests, notebooks).
"""

from __future__ import annotations

import contextlib
import os
import time
import uuid
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TextIO

from schemas.errors import ConfigError
from trackforce.campaign.manifest import Manifest
from trackforce.campaign.outcome import RUN_STEPS, Key, Outcome, Status, Step
from trackforce.campaign.progress import CampaignResult, Progress
from trackforce.campaign.steps import (
    CalibrationTask,
    CampaignTask,
    RunTask,
    Settings,
    calibrate_step,
    campaign_report_step,
    estimate_step,
    export_step,
    ingest_step,
    report_step,
)
from trackforce.threads import one_thread_env

Echo = Callable[[str], None]
DEFAULT_MEMORY_LIMIT = "2GiB"


@dataclass(frozen=True)
class Engine:
    """Where the tasks run, as the user asked for it."""

    scheduler: str = "local"
    workers: int | None = None  # local / processes: number of workers (default: cores, at most the runs)
    memory_limit: str = DEFAULT_MEMORY_LIMIT  # local: per worker
    dashboard_address: str | None = ":8787"

    def __post_init__(self) -> None:
        if self.scheduler not in ("local", "processes") and "://" not in self.scheduler:
            raise ConfigError(
                f"--scheduler {self.scheduler!r}: give local, processes or a scheduler address such as tcp://HOST:8786"
            )
        if self.workers is not None and self.workers < 1:
            raise ConfigError(f"--workers must be >= 1, found {self.workers}")
        if self.workers is not None and "://" in self.scheduler:
            raise ConfigError(
                "--workers sizes a local cluster; an existing cluster at --scheduler has its own workers"
            )


def _tasks(manifest: Manifest, out: Path, rehash: bool) -> dict[str, RunTask]:
    return {
        r.run_id: RunTask(
            r.run_id,
            tuple(str(p) for p in r.raw),
            str(r.map),
            str(r.reference) if r.reference else None,
            str(out),
            rehash,
        )
        for r in manifest.runs
    }


Submit = Callable[..., Any]


def build_graph(
    manifest: Manifest, out: Path, settings: Settings, submit: Submit, rehash: bool = False
) -> dict[Key, Any]:
    """Submit every step through ``submit(fn, *args, key=NAME)``; returns the handles by (run, step).

    The calibration runs' ingests and the calibration come first; then each
    run's steps are submitted together, in manifest order, so that a scheduler
    that favours earlier submissions finishes runs one by one rather than
    doing every ingest first (what a kill leaves undone is then whole runs)."""
    tasks = _tasks(manifest, out, rehash)
    token = uuid.uuid4().hex[:8]
    handles: dict[Key, Any] = {}

    def ingest(rid: str) -> Any:
        if (rid, Step.INGEST) not in handles:
            handles[(rid, Step.INGEST)] = submit(ingest_step, tasks[rid], key=f"ingest-{rid}-{token}")
        return handles[(rid, Step.INGEST)]

    cal = None
    if manifest.calibration:
        cal_task = CalibrationTask(manifest.calibration, str(out), settings)
        cal = submit(
            calibrate_step, cal_task, *[ingest(r) for r in manifest.calibration], key=f"calibrate-{token}"
        )
        handles[(None, Step.CALIBRATE)] = cal
    for rid, task in tasks.items():
        est = submit(estimate_step, task, settings, ingest(rid), cal, key=f"estimate-{rid}-{token}")
        handles[(rid, Step.ESTIMATE)] = est
        handles[(rid, Step.REPORT)] = submit(report_step, task, settings, est, key=f"report-{rid}-{token}")
    reports = [handles[(rid, Step.REPORT)] for rid in tasks]
    done = CampaignTask(str(out), settings)
    handles[(None, Step.EXPORT)] = submit(export_step, done, *reports, key=f"export-{token}")
    if settings.figures:
        handles[(None, Step.CAMPAIGN_REPORT)] = submit(
            campaign_report_step, done, *reports, key=f"campaign-report-{token}"
        )
    return handles


@contextlib.contextmanager
def _client(engine: Engine, n_runs: int, echo: Echo) -> Iterator[Any]:
    """A distributed Client for ``engine`` (local cluster started and stopped here)."""
    from distributed import Client, LocalCluster

    if "://" in engine.scheduler:
        try:
            client = Client(engine.scheduler, timeout="10s")
        except OSError as exc:
            raise ConfigError(f"cannot reach the Dask scheduler at {engine.scheduler}: {exc}") from None
        with client:
            info = client.scheduler_info()
            echo(
                f"cluster {engine.scheduler}: {len(info.get('workers', {}))} worker(s); dashboard: {client.dashboard_link}"
            )
            yield client
        return
    n = engine.workers or max(1, min(os.cpu_count() or 1, n_runs))
    with (
        LocalCluster(
            n_workers=n,
            threads_per_worker=1,
            processes=True,
            memory_limit=engine.memory_limit,
            dashboard_address=engine.dashboard_address,
            silence_logs=40,
        ) as cluster,
        Client(cluster) as client,
    ):
        echo(
            f"local cluster: {n} worker process(es) x 1 thread, memory limit {engine.memory_limit} per worker; "
            f"dashboard: {client.dashboard_link}"
        )
        yield client


def _wait_distributed(
    client: Any, handles: dict[Key, Any], on_outcome: Callable[[Key, Outcome], None]
) -> None:
    from distributed import as_completed

    by_future = {fut.key: k for k, fut in handles.items()}
    for fut in as_completed(list(handles.values())):
        k = by_future[fut.key]
        if fut.status == "finished":
            on_outcome(k, fut.result())
            continue
        exc = fut.exception()
        # the task never returned: its worker died (kill -9, out of memory) more often than allowed
        on_outcome(
            k,
            Outcome(
                k[1],
                k[0],
                Status.FAILED,
                message=f"its worker was lost ({type(exc).__name__}: {exc})",
                kind="internal",
            ),
        )


def _wait_processes(
    handles: dict[Key, Any], workers: int, on_outcome: Callable[[Key, Outcome], None]
) -> None:
    import dask
    from dask.callbacks import Callback

    by_name = {h.key: k for k, h in handles.items()}
    seen: set[Key] = set()

    class _Report(Callback):
        def _posttask(self, key: Any, result: Any, dsk: Any, state: Any, worker_id: Any) -> None:
            if key in by_name and isinstance(result, Outcome):
                seen.add(by_name[key])
                on_outcome(by_name[key], result)

    from concurrent.futures.process import BrokenProcessPool

    try:
        with _Report(), one_thread_env():
            dask.compute(list(handles.values()), scheduler="processes", num_workers=workers)
    except BrokenProcessPool as exc:  # a worker process died (kill -9, out of memory): the pool is gone
        for k in handles:
            if k not in seen:
                on_outcome(
                    k,
                    Outcome(
                        k[1], k[0], Status.FAILED, message=f"a worker process died ({exc})", kind="internal"
                    ),
                )


def run_campaign_graph(
    manifest: Manifest,
    out: Path,
    settings: Settings,
    engine: Engine,
    *,
    client: Any = None,
    rehash: bool = False,
    echo: Echo = print,
    progress_stream: TextIO | None = None,
) -> CampaignResult:
    """Run every step of ``manifest`` into ``out`` on ``engine`` (or on ``client``).

    Returns the :class:`CampaignResult`; never raises for a failed run."""
    t0 = time.perf_counter()
    result = CampaignResult([r.run_id for r in manifest.runs], calibrates=bool(manifest.calibration))
    total = (
        len(manifest.runs) * len(RUN_STEPS) + (1 if manifest.calibration else 0) + 1 + int(settings.figures)
    )
    bar = Progress(result, total, progress_stream)

    def on_outcome(k: Key, o: Outcome) -> None:
        result.outcomes[k] = o
        bar.update(o)

    if client is None and engine.scheduler == "processes":
        import dask

        n = engine.workers or max(1, min(os.cpu_count() or 1, len(manifest.runs)))
        echo(f"dask multiprocessing scheduler: {n} worker process(es) (no dashboard)")
        handles = build_graph(
            manifest,
            out,
            settings,
            lambda fn, *a, key: dask.delayed(fn, pure=False)(*a, dask_key_name=key),
            rehash,
        )
        _wait_processes(handles, n, on_outcome)
        result.engine = f"processes x {n}"
    elif client is not None:
        echo(
            f"cluster: {len(client.scheduler_info().get('workers', {}))} worker(s); dashboard: {client.dashboard_link}"
        )
        handles = build_graph(
            manifest, out, settings, lambda fn, *a, key: client.submit(fn, *a, key=key, pure=False), rehash
        )
        _wait_distributed(client, handles, on_outcome)
        result.engine = "client"
    else:
        with _client(engine, len(manifest.runs), echo) as c:
            handles = build_graph(
                manifest, out, settings, lambda fn, *a, key: c.submit(fn, *a, key=key, pure=False), rehash
            )
            _wait_distributed(c, handles, on_outcome)
        result.engine = engine.scheduler
    result.seconds = time.perf_counter() - t0
    return result
