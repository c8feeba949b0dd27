"""What ``trackforce run`` tells its user: the :class:`CampaignResult`
(every step's outcome, the exit code), the :class:`Progress` line while the
graph runs and the :func:`summary_table` at the end.  Building and running
the graph is :mod:`trackforce.campaign.runner`.
"""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass, field
from typing import TextIO

from trackforce.campaign.outcome import RUN_STEPS, Key, Outcome, Status, Step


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
                f"{rid} (calibration)" if info.get("calibration_run") else rid,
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
