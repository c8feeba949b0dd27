"""Run every step of every run of a campaign on Dask.

The graph: per run ``ingest -> estimate -> report``; with a ``[calibration]``
table, ``calibrate`` waits for the ingest of its runs and every estimate
waits for it.  Runs are independent of each other, so they spread over the
workers; a task carries paths and parameters, and returns a small
:class:`~trackforce.campaign.steps.Outcome`.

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
import sys
import time
import uuid
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TextIO

from schemas.errors import ConfigError
from trackforce.campaign.manifest import Manifest
from trackforce.campaign.steps import (
    CalibrationTask,
    CampaignTask,
    Outcome,
    RunTask,
    Settings,
    Status,
    Step,
    calibrate_step,
    campaign_report_step,
    estimate_step,
    export_step,
    ingest_step,
    report_step,
)

Echo = Callable[[str], None]
Key = tuple[str | None, Step]  # (run id or None for a campaign step, step)

RUN_STEPS = (Step.INGEST, Step.ESTIMATE, Step.REPORT)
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


@dataclass
class CampaignResult:
    """Every step's outcome, in manifest order, and how the campaign ends."""

    run_ids: list[str]
    outcomes: dict[Key, Outcome] = field(default_factory=dict)
    calibrates: bool = False
    seconds: float = 0.0
    engine: str = ""

    def outcome(self, run_id: str | None, step: Step) -> Outcome | None:
        return self.outcomes.get((run_id, step))

    def failed_runs(self) -> list[tuple[str, Outcome]]:
        """(run id, the outcome that failed or blocked it first), for every run not completed."""
        bad = []
        for rid in self.run_ids:
            steps = [self.outcomes.get((rid, s)) for s in RUN_STEPS]
            first = next((o for o in steps if o is not None and o.status == Status.FAILED), None)
            first = first or next((o for o in steps if o is not None and not o.ok), None)
            if first is not None:
                if first.status == Status.BLOCKED and self.calibrates:
                    cal = self.outcomes.get((None, Step.CALIBRATE))
                    if cal is not None and not cal.ok and first.step == Step.ESTIMATE:
                        first = cal
                bad.append((rid, first))
        return bad

    @property
    def exit_code(self) -> int:
        """0 all done; 2 some run refused for bad input; 1 some internal error."""
        failed = [o for o in self.outcomes.values() if o.status == Status.FAILED]
        if any(o.kind == "internal" for o in failed):
            return 1
        return 2 if failed or self.failed_runs() else 0

    def counts(self) -> dict[Status, int]:
        out = dict.fromkeys(Status, 0)
        for o in self.outcomes.values():
            out[o.status] += 1
        return out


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


class Progress:
    """Progress over runs and steps: one line rewritten in place on a terminal,
    one line per finished step otherwise (logs, CI)."""

    def __init__(self, result: CampaignResult, total: int, stream: TextIO | None = None) -> None:
        self.result = result
        self.total = total
        self.stream = stream or sys.stderr
        self.tty = self.stream.isatty()
        self.t0 = time.perf_counter()

    def update(self, o: Outcome) -> None:
        r = self.result
        done = len(r.outcomes)
        runs_done = sum(all((rid, s) in r.outcomes for s in RUN_STEPS) for rid in r.run_ids)
        failed = len(r.failed_runs())
        step = "report" if o.step == Step.CAMPAIGN_REPORT else o.step.value
        what = f"{o.run_id or 'campaign'} {step} {o.status.value}"
        if self.tty:
            width = 24
            fill = int(width * done / max(self.total, 1))
            line = (
                f"\r[{'#' * fill}{'.' * (width - fill)}] steps {done}/{self.total}  runs {runs_done}/{len(r.run_ids)}"
                f"  failed {failed}  {time.perf_counter() - self.t0:5.0f} s  {what:<40.40}"
            )
            self.stream.write(line)
            if done == self.total:
                self.stream.write("\n")
        else:
            why = f": {o.message}" if o.message and o.status != Status.DONE else ""
            self.stream.write(f"[{done}/{self.total}] {what} ({o.seconds:.1f} s){why}\n")
        self.stream.flush()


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


# what distributed's nanny sets in every worker it starts (distributed.nanny.pre-spawn-environ):
# one numerical thread per worker process, so N workers do not run N x cores threads
ONE_THREAD_ENV = {"OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1"}


@contextlib.contextmanager
def _one_thread_per_worker() -> Iterator[None]:
    """:data:`ONE_THREAD_ENV` for the worker processes started in the body (a
    variable the user set is kept), the environment restored after."""
    saved = {k: os.environ.get(k) for k in ONE_THREAD_ENV}
    for k, v in ONE_THREAD_ENV.items():
        os.environ.setdefault(k, v)
    try:
        yield
    finally:
        for k, old in saved.items():
            if old is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = old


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
        with _Report(), _one_thread_per_worker():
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


def summary_table(result: CampaignResult) -> str:
    """The end-of-campaign table: every run, each step's status, the headline metrics,
    then the failed runs and why."""
    head = ["run", "ingest", "estimate", "report", "R", "RMSE mm", "s"]
    rows = [head]
    for rid in result.run_ids:
        steps = [result.outcome(rid, s) for s in RUN_STEPS]
        rep = steps[-1]
        info = rep.info if rep is not None else {}
        r = info.get("r")
        rmse = info.get("rmse_mm")
        rows.append(
            [
                rid,
                *[o.status.value if o is not None else "-" for o in steps],
                f"{r:.3f}" if isinstance(r, float) else "-",
                f"{rmse:.3f}" if isinstance(rmse, float) else "-",
                f"{sum(o.seconds for o in steps if o is not None):.1f}",
            ]
        )
    widths = [max(len(row[i]) for row in rows) for i in range(len(head))]
    lines = [
        "  ".join(
            c.ljust(w) if i == 0 else c.rjust(w) for i, (c, w) in enumerate(zip(row, widths, strict=True))
        )
        for row in rows
    ]
    lines.insert(1, "  ".join("-" * w for w in widths))
    cal = result.outcome(None, Step.CALIBRATE)
    if cal is not None:
        fit = cal.info
        extra = (
            f" ({fit.get('model')}: R {fit['r_start']:.3f} -> {fit['r_fit']:.3f})"
            if "r_start" in fit and "r_fit" in fit
            else ""
        )
        lines.append(f"calibrate: {cal.status.value}{extra}{': ' + cal.message if not cal.ok else ''}")
    for step in (Step.EXPORT, Step.CAMPAIGN_REPORT):
        o = result.outcome(None, step)
        if o is not None:
            where = o.info.get("dataset") or o.info.get("report") or ""
            lines.append(
                f"{step.value.replace('-', ' ')}: {o.status.value}"
                + (f" -> {where}" if where else "")
                + (f": {o.message}" if o.message and not o.ok else "")
            )
    counts = result.counts()
    skipped = {
        s: sum(1 for (_, st), o in result.outcomes.items() if st == s and o.status == Status.SKIPPED)
        for s in Step
    }
    said = ", ".join(f"{s.value} {n}" for s, n in skipped.items() if n)
    lines.append(
        f"{len(result.outcomes)} steps: {counts[Status.DONE]} done, {counts[Status.SKIPPED]} skipped"
        f"{' (' + said + ': inputs unchanged)' if said else ''}, {counts[Status.FAILED]} failed, "
        f"{counts[Status.BLOCKED]} blocked; {result.seconds:.1f} s"
    )
    failed = result.failed_runs()
    if failed:
        lines.append(f"FAILED: {len(failed)} of {len(result.run_ids)} run(s):")
        for rid, o in failed:
            lines.append(f"  {rid}: {o.step.value}: {o.message}")
    return "\n".join(lines)
