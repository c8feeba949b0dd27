"""Provenance entries: each processing step appends what it did."""

from __future__ import annotations

import datetime as _dt
from typing import Any

from schemas.version import TRACKFORCE_VERSION


def step(name: str, **parameters: Any) -> dict[str, Any]:
    """One provenance record: step name, version, UTC time, parameters."""
    return {
        "step": name,
        "trackforce_version": TRACKFORCE_VERSION,
        "at": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
        "parameters": parameters,
    }
