"""The campaign manifest ``campaign.toml``: which runs make a campaign, from which files.

The whole manifest is validated before anything runs: an unknown key, a
file that does not exist, a duplicate or malformed run id, a calibration run
that is not listed are refused with the manifest's path and the line of the
offending entry (``campaign.toml: line 12: ...``).  Paths are relative to the
manifest's folder; absolute paths are allowed.

.. code-block:: toml

    [defaults]
    map = "channels.toml"          # optional: default channel map for every run
    params = "VEHICLE.toml"        # optional: vehicle parameters (else model defaults, or calibrate)
    model = "coach10"              # optional: vehicle model (default: the params file's, else coach10)
    band = "D1"                    # optional: EN 13848-1 band (default D1)
    limits = "track_limits.toml"   # optional: limit table for sections and defects (default: the example)

    [calibration]                  # optional: fit the model on these runs, estimate every run with it
    runs = ["2026-03-04_DD_1"]

    [[run]]
    id = "2026-03-04_DD_1"
    raw = ["raw/run1.tdms"]        # one or more files of the same run (a string for one); or URLs
                                   # (s3://..., gcs://...: trackforce/campaign/sources.py)
    map = "other_channels.toml"    # optional override of [defaults] map
    reference = "tg/run1.csv"      # optional (else the channel map's [reference] file)

``[[runs]]`` (the layout of earlier sample campaigns) is read as ``[[run]]``;
a manifest may not mix the two.
"""

from __future__ import annotations

import re
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from schemas.errors import ConfigError
from trackforce.campaign.sources import is_url, url_problem

MANIFEST = "campaign.toml"
RUN_ID_RE = re.compile(r"[0-9A-Za-z_.-]+")

_TOP_KEYS = {"defaults", "calibration", "run", "runs"}
_DEFAULT_KEYS = {"map", "params", "model", "band", "limits"}
_CALIBRATION_KEYS = {"runs"}
_RUN_KEYS = {"id", "raw", "map", "reference"}


@dataclass(frozen=True)
class RunEntry:
    """One run of the campaign: its id and its input files (absolute paths, or URLs)."""

    run_id: str
    raw: tuple[Path | str, ...]
    map: Path
    reference: Path | str | None
    line: int  # the manifest line of its [[run]] header, for messages


@dataclass(frozen=True)
class Manifest:
    """A validated campaign manifest."""

    path: Path
    runs: tuple[RunEntry, ...]
    params: Path | None = None
    model: str | None = None
    band: str = "D1"
    calibration: tuple[str, ...] = ()
    limits: Path | None = None

    @property
    def root(self) -> Path:
        """The folder the manifest's relative paths start from."""
        return self.path.parent

    def run(self, run_id: str) -> RunEntry:
        return next(r for r in self.runs if r.run_id == run_id)


class _Lines:
    """Where each table header and key of a TOML text is (1-based line numbers).

    ``tomllib`` gives values, not positions; this scan of the text is enough
    for messages (a key's first line; a table's header line)."""

    _HEADER = re.compile(r"^\s*(\[\[|\[)\s*([A-Za-z0-9_.\-]+)\s*\]\]?\s*(#.*)?$")
    _KEY = re.compile(r"^\s*([A-Za-z0-9_\-]+|\"[^\"]*\"|'[^']*')\s*=")

    def __init__(self, text: str) -> None:
        self.headers: dict[tuple[str, int], int] = {}
        self.keys: dict[tuple[str, int], dict[str, int]] = {(".", 0): {}}
        counts: dict[str, int] = {}
        current = (".", 0)
        for n, line in enumerate(text.splitlines(), start=1):
            m = self._HEADER.match(line)
            if m:
                name = m.group(2)
                index = counts.get(name, 0)
                if m.group(1) == "[[":
                    counts[name] = index + 1
                current = (name, index)
                self.headers.setdefault(current, n)
                self.keys.setdefault(current, {})
                continue
            k = self._KEY.match(line)
            if k:
                self.keys[current].setdefault(k.group(1).strip("\"'"), n)

    def of(self, table: str, index: int = 0, key: str | None = None) -> int | None:
        if key is not None:
            line = self.keys.get((table, index), {}).get(key)
            if line is not None:
                return line
            if table == ".":  # a top-level table: where its header is
                return self.headers.get((key, 0))
        return self.headers.get((table, index))


class _Checker:
    def __init__(self, path: Path, text: str) -> None:
        self.path = path
        self.lines = _Lines(text)

    def error(self, problem: str, table: str = ".", index: int = 0, key: str | None = None) -> ConfigError:
        line = self.lines.of(table, index, key)
        return ConfigError(problem, file=self.path, position=f"line {line}" if line else None)

    def keys(self, value: dict[str, Any], allowed: set[str], table: str, index: int = 0) -> None:
        where = "the top level" if table == "." else f"[[{table}]]" if table == "run" else f"[{table}]"
        for key in value:
            if key not in allowed:
                raise self.error(
                    f"unknown key '{key}' in {where} (known: {', '.join(sorted(allowed - {'runs'} if table == '.' else allowed))})",
                    table,
                    index,
                    key,
                )

    def string(self, value: Any, what: str, table: str, index: int, key: str) -> str:
        if not isinstance(value, str) or not value.strip():
            raise self.error(f"{what} must be a non-empty string, found {value!r}", table, index, key)
        return value

    def source(self, value: Any, what: str, table: str, index: int, key: str) -> Path | str:
        """A raw or reference file: a path, or a URL that fsspec can open (kept as text)."""
        text = self.string(value, what, table, index, key)
        if is_url(text):
            problem = url_problem(text)
            if problem:
                raise self.error(f"{what} {text!r} {problem}", table, index, key)
            return text
        return self.file(value, what, table, index, key)

    def file(self, value: Any, what: str, table: str, index: int, key: str) -> Path:
        text = self.string(value, what, table, index, key)
        path = Path(text).expanduser()
        path = path if path.is_absolute() else self.path.parent / path
        if not path.exists():
            raise self.error(f"{what} {text!r} not found ({path})", table, index, key)
        if path.is_dir():
            raise self.error(f"{what} {text!r} is a folder, not a file", table, index, key)
        return path


def parse_manifest(text: str, path: Path) -> Manifest:
    """Validate a manifest's ``text`` (its relative paths resolved from ``path``'s folder)."""
    check = _Checker(path, text)
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"not valid TOML: {exc}", file=path) from None
    check.keys(doc, _TOP_KEYS, ".")
    if "run" in doc and "runs" in doc:
        raise check.error("uses both [[run]] and [[runs]]: write every run as [[run]]", "runs")
    table = "run" if "run" in doc else "runs"
    entries = doc.get(table, [])
    if not isinstance(entries, list) or not all(isinstance(e, dict) for e in entries):
        raise check.error(f"'{table}' must be an array of tables, written [[run]]", table)
    if not entries:
        raise ConfigError("lists no run: add a [[run]] table per run", file=path)

    defaults = doc.get("defaults", {})
    if not isinstance(defaults, dict):
        raise check.error("'defaults' must be a table, written [defaults]", "defaults")
    check.keys(defaults, _DEFAULT_KEYS, "defaults")
    default_map = check.file(defaults["map"], "map", "defaults", 0, "map") if "map" in defaults else None
    params = (
        check.file(defaults["params"], "params", "defaults", 0, "params") if "params" in defaults else None
    )
    model = None
    if "model" in defaults:
        from estimator.models import MODELS

        model = check.string(defaults["model"], "model", "defaults", 0, "model")
        if model not in MODELS:
            raise check.error(
                f"unknown model {model!r} (available: {', '.join(MODELS)})", "defaults", 0, "model"
            )
    limits = (
        check.file(defaults["limits"], "limits", "defaults", 0, "limits") if "limits" in defaults else None
    )
    band = "D1"
    if "band" in defaults:
        from estimator.bands import Band

        band = check.string(defaults["band"], "band", "defaults", 0, "band").upper()
        if band not in {b.value for b in Band}:
            raise check.error(
                f"unknown band {defaults['band']!r} (known: {', '.join(b.value for b in Band)})",
                "defaults",
                0,
                "band",
            )

    runs: list[RunEntry] = []
    seen: dict[str, int] = {}
    for i, entry in enumerate(entries):
        check.keys(entry, _RUN_KEYS, table, i)
        if "id" not in entry:
            raise check.error("a run has no id", table, i)
        run_id = check.string(entry["id"], "id", table, i, "id")
        if not RUN_ID_RE.fullmatch(run_id) or run_id.startswith("."):
            raise check.error(
                f"run id {run_id!r} may only hold letters, digits, '_', '-', '.' (not first)", table, i, "id"
            )
        if run_id in seen:
            raise check.error(f"duplicate run id {run_id!r} (first at line {seen[run_id]})", table, i, "id")
        seen[run_id] = check.lines.of(table, i) or 0
        if "raw" not in entry:
            raise check.error(f"run {run_id!r} has no raw file", table, i)
        raw_value = entry["raw"]
        raw_list = [raw_value] if isinstance(raw_value, str) else raw_value
        if not isinstance(raw_list, list) or not raw_list:
            raise check.error(
                f"run {run_id!r}: raw must be a file name or a non-empty list of them", table, i, "raw"
            )
        raw = tuple(check.source(r, "raw file", table, i, "raw") for r in raw_list)
        if len(set(raw)) != len(raw):
            raise check.error(f"run {run_id!r} lists the same raw file twice", table, i, "raw")
        if "map" in entry:
            cmap = check.file(entry["map"], "map", table, i, "map")
        elif default_map is not None:
            cmap = default_map
        else:
            raise check.error(f"run {run_id!r} has no map and [defaults] gives none", table, i)
        reference = (
            check.source(entry["reference"], "reference", table, i, "reference")
            if "reference" in entry
            else None
        )
        runs.append(RunEntry(run_id, raw, cmap, reference, check.lines.of(table, i) or 0))

    calibration: tuple[str, ...] = ()
    if "calibration" in doc:
        cal = doc["calibration"]
        if not isinstance(cal, dict):
            raise check.error("'calibration' must be a table, written [calibration]", "calibration")
        check.keys(cal, _CALIBRATION_KEYS, "calibration")
        ids = cal.get("runs")
        if not isinstance(ids, list) or not ids or not all(isinstance(x, str) for x in ids):
            raise check.error(
                "[calibration] runs must be a non-empty list of run ids", "calibration", 0, "runs"
            )
        for x in ids:
            if x not in seen:
                raise check.error(
                    f"calibration run {x!r} is not a [[run]] of this campaign", "calibration", 0, "runs"
                )
        if len(set(ids)) != len(ids):
            raise check.error("[calibration] runs lists a run twice", "calibration", 0, "runs")
        calibration = tuple(ids)
    return Manifest(path, tuple(runs), params, model, band, calibration, limits)


def load_manifest(campaign: Path) -> Manifest:
    """The validated manifest of a campaign folder (or of a ``campaign.toml`` given directly).

    Examples
    --------
    >>> m = load_manifest(Path("samples/campaign"))  # doctest: +SKIP
    >>> [r.run_id for r in m.runs]  # doctest: +SKIP
    ['run160', 'run200', 'run100']
    """
    path = campaign if campaign.is_file() else campaign / MANIFEST
    if not path.is_file():
        raise ConfigError(
            f"no {MANIFEST} here: a campaign folder holds a manifest listing its runs"
            if campaign.is_dir()
            else "not found",
            file=campaign,
        )
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError as exc:
        raise ConfigError(f"not UTF-8 text: {exc}", file=path) from None
    return parse_manifest(text, path.resolve())
