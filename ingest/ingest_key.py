"""What determines an ingest's output (:func:`ingest_key`), stored in ``run.json``,
and what differs, in words, when a run already exists with another key.

The same key again makes a re-ingest a no-op; a different one is refused
(unless forced) with :func:`what_changed`'s list.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from ingest.channel_map import ChannelMap
from ingest.recording import SourceInfo
from schemas.tables import SCHEMA_VERSION
from schemas.version import TRACKFORCE_VERSION

RUN_JSON = "run.json"


def ingest_key(
    source: SourceInfo | Sequence[SourceInfo],
    cmap: ChannelMap,
    reference_path: Path | None,
    write_mcap: bool,
) -> dict[str, Any]:
    """Everything that determines an ingest's output: the raw file(s) in their
    order, the channel map, the reference file, trackforce's version, the
    options.  The same key again is a no-op; stored in ``run.json`` as ``ingest_key``."""
    sources = [source] if isinstance(source, SourceInfo) else list(source)
    return {
        "sources": [s.to_dict() for s in sources],
        "channel_map_sha256": hashlib.sha256(cmap.text.encode("utf-8")).hexdigest(),
        "reference": None if reference_path is None else SourceInfo.of(reference_path).to_dict(),
        "trackforce_version": TRACKFORCE_VERSION,
        "schema_version": SCHEMA_VERSION,
        "options": {"mcap": write_mcap, "strict_units": cmap.strict_units},
    }


def stored_meta(run_dir: Path) -> dict[str, Any]:
    """The ``run.json`` of an existing run folder ({} if none or unreadable)."""
    try:
        meta = json.loads((run_dir / RUN_JSON).read_text())
    except (OSError, ValueError):
        return {}
    return meta if isinstance(meta, dict) else {}


def _short(sha: object) -> str:
    return str(sha)[:12] if sha else "none"


def what_changed(old_meta: dict[str, Any], key: dict[str, Any], cmap: ChannelMap) -> list[str]:
    """What differs between the stored run's key and ``key``, in words."""
    old = old_meta.get("ingest_key")
    if not isinstance(old, dict):
        return ["the run was written by a trackforce that kept no ingest key (re-ingest it with --force)"]
    changes = []
    if old.get("sources") != key["sources"]:

        def files(sources: list[dict[str, Any]]) -> str:
            return " + ".join(f"{s.get('name')} sha256 {_short(s.get('sha256'))}" for s in sources) or "none"

        what = "the raw file" if len(key["sources"]) == 1 else "the raw files"
        changes.append(f"{what} ({files(old.get('sources') or [{}])} -> {files(key['sources'])})")
    if old.get("channel_map_sha256") != key["channel_map_sha256"]:
        new_run = cmap.run.to_dict()
        old_run = {k: v for k, v in (old_meta.get("run") or {}).items() if k != "run_id"}
        keys = [k for k in dict.fromkeys([*old_run, *new_run]) if old_run.get(k) != new_run.get(k)]
        detail = ", ".join(f"[run] {k} {old_run.get(k)!r} -> {new_run.get(k)!r}" for k in keys)
        changes.append(
            "the channel map"
            + (f" ({detail})" if detail else "")
            + f" (sha256 {_short(old.get('channel_map_sha256'))} -> {_short(key['channel_map_sha256'])})"
        )
    if old.get("reference") != key["reference"]:
        o, n = old.get("reference") or {}, key["reference"] or {}
        changes.append(
            f"the reference ({o.get('name', 'none')} sha256 {_short(o.get('sha256'))} -> "
            f"{n.get('name', 'none')} sha256 {_short(n.get('sha256'))})"
        )
    for k in ("trackforce_version", "schema_version"):
        if old.get(k) != key[k]:
            changes.append(f"{k.replace('_', ' ')} {old.get(k)} -> {key[k]}")
    if old.get("options") != key["options"]:
        changes.append(f"the options ({old.get('options')} -> {key['options']})")
    return changes
