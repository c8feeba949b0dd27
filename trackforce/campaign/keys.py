"""Step keys: what makes ``trackforce run`` resumable.

Each step of a campaign (ingest, calibrate, estimate, report of a run) is
keyed by a sha256 of everything its output depends on: the sha256 of its
source files, the bytes of the channel map and of the parameter file, its
parameters, the key of the step before it and the trackforce version.  When
a step's output is complete its key is recorded in a small JSON log,
written atomically *after* the output itself:

- ``RUN/.steps.json`` for the steps of one run (only that run's chain of
  tasks writes it, one step after the other);
- ``CAMPAIGN/.steps.json`` for the campaign's own steps (calibrate, export,
  campaign report; the last two may record at once: :meth:`StepLog.record`
  merges under the file's lock).

A step whose key is recorded and whose outputs exist is skipped; a step
killed half-way (kill -9) left its output under a temporary name and no
key, so it is redone.  Hashing a large raw file costs a full read: a
source whose size and modification time (ns; for a URL, its ETag or
modification time) are those recorded with its sha256 is not read again
(``rehash=True`` reads every source again).
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from schemas import atomic
from schemas.version import TRACKFORCE_VERSION
from trackforce.campaign.sources import is_url, url_stat

STEPS_FILE = ".steps.json"


def sha256_file(path: Path) -> str:
    h = hashlib.sha256()
    with path.open("rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


@dataclass(frozen=True)
class FileStamp:
    """A source's content hash and the stat it was taken at (``version``: the
    modification time in ns of a local file; the ETag or modification time a
    store gives for a URL)."""

    path: str
    size_bytes: int
    version: str
    sha256: str

    @staticmethod
    def stat(source: str) -> tuple[int, str]:
        if is_url(source):
            return url_stat(source)
        st = Path(source).stat()
        return st.st_size, str(st.st_mtime_ns)

    @staticmethod
    def of(
        source: str | Path,
        known: Iterable[dict[str, Any]] = (),
        rehash: bool = False,
        local: Callable[[str], Path] | None = None,
    ) -> FileStamp:
        """The stamp of ``source`` (a path or a URL); its sha256 reused from ``known``
        stamps of the same source, size and version unless ``rehash``, else read
        from ``local(source)`` (the local copy of a URL) or the file itself."""
        name = str(source)
        size, version = FileStamp.stat(name)
        if not rehash:
            for k in known:
                if (k.get("path"), k.get("size_bytes"), k.get("version")) == (name, size, version):
                    return FileStamp(name, size, version, str(k["sha256"]))
        path = local(name) if local is not None and is_url(name) else Path(name)
        return FileStamp(name, size, version, sha256_file(path))

    def to_dict(self) -> dict[str, Any]:
        return {
            "path": self.path,
            "size_bytes": self.size_bytes,
            "version": self.version,
            "sha256": self.sha256,
        }


def step_key(step: str, **inputs: Any) -> str:
    """sha256 of a step's name, its inputs (JSON-serialisable) and the trackforce version."""
    doc = {"step": step, "trackforce_version": TRACKFORCE_VERSION, "inputs": inputs}
    return hashlib.sha256(json.dumps(doc, sort_keys=True, default=str).encode()).hexdigest()


class StepLog:
    """The recorded keys of the steps done in one folder (``FOLDER/.steps.json``)."""

    def __init__(self, folder: Path) -> None:
        self.path = folder / STEPS_FILE
        try:
            doc = json.loads(self.path.read_text())
            self.steps: dict[str, dict[str, Any]] = doc.get("steps", {}) if isinstance(doc, dict) else {}
        except (OSError, ValueError):  # none yet, or unreadable: nothing counts as done
            self.steps = {}

    def key(self, step: str) -> str | None:
        entry = self.steps.get(step)
        return entry.get("key") if isinstance(entry, dict) else None

    def info(self, step: str) -> dict[str, Any]:
        entry = self.steps.get(step)
        return entry if isinstance(entry, dict) else {}

    def done(self, step: str, key: str, outputs: Iterable[Path] = ()) -> bool:
        """True if ``step`` was completed with ``key`` and its ``outputs`` all exist."""
        return self.key(step) == key and all(p.exists() for p in outputs)

    def record(self, step: str, key: str, **info: Any) -> None:
        """Record ``step`` as done with ``key`` (atomically; after its outputs are in place).

        Two steps of one folder may record at once (the campaign's export and
        its report run side by side): under the folder's lock the file is read
        again and only ``step``'s entry replaced, so neither loses the other's."""
        entry = {"key": key, "trackforce_version": TRACKFORCE_VERSION, **info}
        self._update(lambda steps: steps.__setitem__(step, entry))

    def forget(self, *steps: str) -> None:
        """Drop ``steps`` (their outputs are about to be replaced)."""
        if any(s in self.steps for s in steps):
            self._update(lambda current: [current.pop(s, None) for s in steps])

    def _update(self, change: Callable[[dict[str, dict[str, Any]]], object]) -> None:
        if not self.path.parent.is_dir():
            change(self.steps)
            return
        with atomic.locked(self.path):
            self.steps = StepLog(self.path.parent).steps
            change(self.steps)
            atomic.write_text(self.path, json.dumps({"steps": self.steps}, indent=2, sort_keys=True))
