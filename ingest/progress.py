"""Progress of a long ingest: a one-line bar redrawn in place on a terminal,
plain lines (every 10 %) when the output is a file or a pipe.  Nothing is
shown for files that take less than ``delay_s`` to read."""

from __future__ import annotations

import sys
import time
from typing import TextIO


class ProgressReporter:
    """Callable ``(fraction, what)`` for :func:`ingest.run_folder.ingest_run`.

    Examples
    --------
    >>> p = ProgressReporter("rec.csv", stream=sys.stdout, tty=False, delay_s=0)
    >>> p(0.5, "100 samples")
    rec.csv: 50% (100 samples)
    """

    def __init__(
        self,
        label: str,
        *,
        stream: TextIO | None = None,
        tty: bool | None = None,
        delay_s: float = 1.0,
        width: int = 30,
    ) -> None:
        self.label = label
        self.stream = stream if stream is not None else sys.stderr
        self.tty = self.stream.isatty() if tty is None else tty
        self.delay_s = delay_s
        self.width = width
        self.t0 = time.monotonic()
        self.last_step = -1
        self.drawn = False

    def __call__(self, fraction: float, what: str = "") -> None:
        if time.monotonic() - self.t0 < self.delay_s and fraction < 1.0:
            return
        if self.delay_s and not self.drawn and fraction >= 1.0 and time.monotonic() - self.t0 < self.delay_s:
            return
        pct = int(100 * min(max(fraction, 0.0), 1.0))
        extra = f" ({what})" if what else ""
        if self.tty:
            filled = int(self.width * pct / 100)
            bar = "#" * filled + "-" * (self.width - filled)
            self.stream.write(f"\r{self.label}: [{bar}] {pct:3d}%{extra}")
            self.stream.flush()
            self.drawn = True
        else:
            step = pct // 10
            if step > self.last_step:
                self.last_step = step
                self.stream.write(f"{self.label}: {pct}%{extra}\n")
                self.stream.flush()
                self.drawn = True

    def close(self) -> None:
        if self.tty and self.drawn:
            self.stream.write("\n")
            self.stream.flush()
