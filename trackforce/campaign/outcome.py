"""What a campaign step reports back to the client: which :class:`Step`,
its :class:`Status` (done, skipped, failed, blocked) and a small
:class:`Outcome` (message, key, timings, a few figures), never arrays.
A step never raises: :func:`failed` turns what it raised into an outcome
(bad input or internal error), :func:`blocked` says a step it needs failed.
The steps themselves are :mod:`trackforce.campaign.steps`.
"""

from __future__ import annotations

import dataclasses
import functools
import time
import traceback
from collections.abc import Callable
from dataclasses import dataclass, field
from enum import StrEnum
from typing import Any

from schemas.errors import TrackforceError


class Step(StrEnum):
    INGEST = "ingest"
    CALIBRATE = "calibrate"
    ESTIMATE = "estimate"
    REPORT = "report"
    EXPORT = "export"  # the campaign's dataset (CAMPAIGN/dataset/)
    CAMPAIGN_REPORT = "campaign-report"  # CAMPAIGN/report.html


class Status(StrEnum):
    DONE = "done"  # computed now
    SKIPPED = "skipped"  # same key as last time, outputs present
    FAILED = "failed"  # refused input or internal error
    BLOCKED = "blocked"  # a step it needs failed


@dataclass(frozen=True)
class Outcome:
    """What one step of one run did (small: it travels back to the client)."""

    step: Step
    run_id: str | None  # None: a campaign step (calibrate)
    status: Status
    key: str | None = None
    message: str = ""
    kind: str | None = None  # failed: "input" (bad input, exit 2) | "internal" (a bug, exit 1)
    detail: str = ""  # failed, internal: the traceback
    seconds: float = 0.0
    info: dict[str, Any] = field(default_factory=dict)
    cpu_s: float = 0.0  # CPU time of the worker process during the step (benchmarks; less noisy than seconds)
    cause: str = ""  # blocked: the failure it goes back to ("ingest: <why>"), as far as it is known

    @property
    def ok(self) -> bool:
        return self.status in (Status.DONE, Status.SKIPPED)

    def why_not(self) -> str:
        """For a step that did not complete: the failure behind it, in one line
        (``"ingest failed: ..."``; a blocked step: the failure it waited on)."""
        if self.status == Status.FAILED:
            return f"{self.step.value} failed: {self.message}"
        if self.status == Status.BLOCKED:
            return self.cause or f"{self.step.value} blocked: {self.message}"
        return ""


def cpu_timed(fn: Callable[..., Outcome]) -> Callable[..., Outcome]:
    """``fn`` with the process CPU time it took recorded in its outcome's ``cpu_s``."""

    @functools.wraps(fn)
    def timed(*args: Any, **kwargs: Any) -> Outcome:
        c0 = time.process_time()
        o = fn(*args, **kwargs)
        return dataclasses.replace(o, cpu_s=time.process_time() - c0)

    return timed


def failed(step: Step, run_id: str | None, exc: BaseException, t0: float) -> Outcome:
    if isinstance(exc, TrackforceError):
        return Outcome(
            step,
            run_id,
            Status.FAILED,
            message=exc.one_line(),
            kind="input",
            seconds=time.perf_counter() - t0,
        )
    if isinstance(exc, OSError) and exc.filename:
        return Outcome(
            step,
            run_id,
            Status.FAILED,
            message=f"{exc.filename}: {exc.strerror or exc}",
            kind="input",
            seconds=time.perf_counter() - t0,
        )
    return Outcome(
        step,
        run_id,
        Status.FAILED,
        message=f"internal error: {type(exc).__name__}: {exc}",
        kind="internal",
        detail=traceback.format_exc(),
        seconds=time.perf_counter() - t0,
    )


def blocked(step: Step, run_id: str | None, why: str, upstream: Outcome | None = None) -> Outcome:
    """``step`` could not run because ``upstream`` (the step it needs) did not complete."""
    cause = upstream.why_not() if upstream is not None else ""
    return Outcome(step, run_id, Status.BLOCKED, message=why, cause=cause)


Key = tuple[str | None, Step]  # (run id or None for a campaign step, step)
RUN_STEPS = (Step.INGEST, Step.ESTIMATE, Step.REPORT)  # the steps of every run, in order
