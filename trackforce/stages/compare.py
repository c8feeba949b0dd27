"""``trackforce compare DATASET_A DATASET_B``: what changed between two
exported datasets (say, last year's campaign and this year's) over the same
line and track.

- **Sections** join on ``(line, track, chainage_start_m)`` (sections are
  aligned to multiples of 200 m, so two campaigns share them).  Where a
  dataset holds several runs over a section, its SD is their mean.
  ``sd_change_mm = sd_b - sd_a``.
- **Defects**: within each dataset the defects of all runs are grouped when
  their peaks lie within ``match_m`` of each other (the same defect seen by
  several runs), with the mean chainage and amplitude.  A group of B with no
  group of A within ``match_m`` is **new**; one whose amplitude grew by at
  least ``grown_mm`` is **grown**; a group of A that B lacks is **gone**.
  Only groups of at least ``min_amplitude_mm`` in B (in A for gone) are
  listed: below that a band-passed level crosses the detection threshold
  here and there, from one run to the next, without a defect.
- Only measured defects are compared (``status`` confirmed or unconfirmed):
  a ``masked`` candidate is not a measurement.  A defect of A that no run of
  B assessed (its peak inside an unassessed stretch of every run of B over
  it, or no run of B there) is **unassessed**, not gone.

The same comparison as SQL (DuckDB) is in ``docs/export.md``.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.dataset as ds

from schemas import atomic
from schemas.dataset import PARTITION_KEYS
from schemas.errors import ConfigError, InputFileError
from schemas.limits import Severity
from trackforce.stages.common import Echo, writable_file
from trackforce.stages.export_dataset import DATASET_FILE

__all__ = ["DatasetComparison", "DefectChange", "SectionChange", "compare_datasets", "read_table"]


def read_table(dataset: Path, table: str) -> pa.Table:
    """One table of an exported dataset, partition keys as string columns."""
    if not (dataset / DATASET_FILE).is_file():
        raise InputFileError(f"not a trackforce dataset (no {DATASET_FILE})", file=dataset)
    folder = dataset / table
    if not folder.is_dir():
        raise InputFileError(f"the dataset has no {table}/ table", file=dataset)
    part = ds.partitioning(pa.schema([(k, pa.string()) for k in PARTITION_KEYS]), flavor="hive")
    try:
        return ds.dataset(folder, format="parquet", partitioning=part).to_table()
    except (pa.ArrowInvalid, OSError) as exc:
        raise InputFileError(f"cannot read {table}/: {exc}", file=dataset) from None


#: the widest a line or track name is shown in the text summary
NAME_WIDTH = 40


def _name(text: str, width: int) -> str:
    """``text`` left-aligned in ``width`` characters, ending in '...' where cut."""
    return f"{text:<{width}}" if len(text) <= width else text[: width - 3] + "..."


@dataclass(frozen=True)
class SectionChange:
    line: str
    track: str
    chainage_start_m: float
    chainage_end_m: float
    sd_a_mm: float | None
    sd_b_mm: float | None
    sd_change_mm: float | None
    runs_a: int
    runs_b: int


@dataclass(frozen=True)
class DefectChange:
    change: str  # new | grown | gone | unassessed (B did not assess it)
    line: str
    track: str
    chainage_m: float
    amplitude_a_mm: float | None
    amplitude_b_mm: float | None
    growth_mm: float | None
    severity_b: str | None
    runs_b: int


@dataclass(frozen=True)
class DatasetComparison:
    sections: list[SectionChange]
    defects: list[DefectChange]
    match_m: float
    grown_mm: float
    min_amplitude_mm: float

    def to_dict(self) -> dict[str, Any]:
        return {
            "match_m": self.match_m,
            "grown_mm": self.grown_mm,
            "min_amplitude_mm": self.min_amplitude_mm,
            "sections": [asdict(s) for s in self.sections],
            "defects": [asdict(d) for d in self.defects],
        }

    def text(self, top: int = 10) -> str:
        """A short human summary: the largest SD changes and every defect change.
        Line and track names are shown whole (columns as wide as the longest,
        up to :data:`NAME_WIDTH`, beyond which a name ends in '...'), never cut
        silently: "unknown" shown as "unknow" reads as another track."""
        both = [s for s in self.sections if s.sd_change_mm is not None]
        shown = sorted(both, key=lambda s: -abs(s.sd_change_mm or 0.0))[:top]
        rows: list[SectionChange | DefectChange] = [*shown, *self.defects]
        lw = min(NAME_WIDTH, max([4, *(len(r.line) for r in rows)]))
        tw = min(NAME_WIDTH, max([5, *(len(r.track) for r in rows)]))
        out = [f"{len(both)} section(s) in both datasets; largest SD changes (B - A):"]
        out.append(
            f"  {'line':<{lw}} {'track':<{tw}} {'section [m]':<19} {'SD A':>7} {'SD B':>7} {'change':>7}"
        )
        for s in shown:
            out.append(
                f"  {_name(s.line, lw)} {_name(s.track, tw)} {s.chainage_start_m:>9.0f}-{s.chainage_end_m:<9.0f} "
                f"{s.sd_a_mm:>7.3f} {s.sd_b_mm:>7.3f} {s.sd_change_mm:>+7.3f}"
            )
        out.append(
            f"defects (>= {self.min_amplitude_mm:g} mm, matched within +/-{self.match_m:g} m, "
            f"grown by >= {self.grown_mm:g} mm): "
            + ", ".join(
                f"{k} {sum(d.change == k for d in self.defects)}"
                for k in ("new", "grown", "gone", "unassessed")
            )
        )
        for d in self.defects:
            a = "-" if d.amplitude_a_mm is None else f"{d.amplitude_a_mm:.2f}"
            b = "-" if d.amplitude_b_mm is None else f"{d.amplitude_b_mm:.2f}"
            out.append(
                f"  {d.change:<6} {_name(d.line, lw)} {_name(d.track, tw)} {d.chainage_m:>10.1f} m  "
                f"A {a:>6} mm  B {b:>6} mm  {d.severity_b or ''}"
            )
        return "\n".join(out)


def _mean_sd(t: pa.Table) -> dict[tuple[str, str, float], tuple[float, int, float]]:
    """(line, track, start) -> (mean SD over runs, runs with an SD, end)."""
    acc: dict[tuple[str, str, float], list[float]] = {}
    ends: dict[tuple[str, str, float], float] = {}
    for line, track, start, end, sd in zip(
        *(t.column(c).to_pylist() for c in ("line", "track", "chainage_start_m", "chainage_end_m", "sd_mm")),
        strict=True,
    ):
        key = (line, track, float(start))
        ends[key] = float(end)
        acc.setdefault(key, [])
        if sd is not None:
            acc[key].append(float(sd))
    return {k: (float(np.mean(v)) if v else math.nan, len(v), ends[k]) for k, v in acc.items()}


@dataclass(frozen=True)
class _Group:
    line: str
    track: str
    chainage_m: float
    amplitude_mm: float
    severity: str
    runs: int


def _measured(t: pa.Table) -> pa.Table:
    """The defects that are measurements (not ``masked`` candidates)."""
    if "status" not in t.column_names:
        return t
    keep = np.array([s != "masked" for s in t.column("status").to_pylist()], dtype=bool)
    return t.filter(pa.array(keep))


def _assessed_by(runs: pa.Table, unassessed: pa.Table | None) -> Any:
    """A test ``(line, track, chainage_m) -> bool``: did some run of the dataset assess that point?"""
    spans: dict[tuple[str, str], list[tuple[str, float, float]]] = {}
    for line, track, rid, lo, hi in zip(
        *(
            runs.column(c).to_pylist()
            for c in ("line", "track", "run_id", "chainage_min_m", "chainage_max_m")
        ),
        strict=True,
    ):
        if lo is not None and hi is not None:
            spans.setdefault((line, track), []).append((rid, float(lo), float(hi)))
    holes: dict[str, list[tuple[float, float]]] = {}
    cols = ("run_id", "chainage_start_m", "chainage_end_m")
    for rid, lo, hi in zip(
        *((unassessed.column(c).to_pylist() for c in cols) if unassessed else ([], [], [])), strict=True
    ):
        holes.setdefault(rid, []).append((float(lo), float(hi)))

    def assessed(line: str, track: str, x: float) -> bool:
        return any(
            lo <= x <= hi and not any(a <= x < b for a, b in holes.get(rid, []))
            for rid, lo, hi in spans.get((line, track), [])
        )

    return assessed


def _groups(t: pa.Table, match_m: float) -> list[_Group]:
    """Defects of all runs grouped by peak chainage (single linkage within ``match_m``)."""
    rows = sorted(
        zip(
            *(
                t.column(c).to_pylist()
                for c in ("line", "track", "chainage_m", "amplitude_mm", "severity", "run_id")
            ),
            strict=True,
        ),
        key=lambda r: (r[0], r[1], r[2]),
    )
    out: list[_Group] = []
    cur: list[tuple[Any, ...]] = []

    def flush() -> None:
        if cur:
            sev = max((Severity(r[4]) for r in cur), key=lambda s: s.rank)
            out.append(
                _Group(
                    cur[0][0],
                    cur[0][1],
                    float(np.mean([r[2] for r in cur])),
                    float(np.mean([r[3] for r in cur])),
                    sev.value,
                    len({r[5] for r in cur}),
                )
            )

    for r in rows:
        if cur and (r[0], r[1]) == (cur[-1][0], cur[-1][1]) and r[2] - cur[-1][2] <= match_m:
            cur.append(r)
        else:
            flush()
            cur = [r]
    flush()
    return out


def _nearest(g: _Group, others: list[_Group], match_m: float) -> _Group | None:
    best = None
    for o in others:
        if (o.line, o.track) == (g.line, g.track) and abs(o.chainage_m - g.chainage_m) <= match_m:
            if best is None or abs(o.chainage_m - g.chainage_m) < abs(best.chainage_m - g.chainage_m):
                best = o
    return best


def compare_datasets(
    a: Path,
    b: Path,
    *,
    match_m: float = 3.0,
    grown_mm: float = 0.5,
    min_amplitude_mm: float = 3.0,
) -> DatasetComparison:
    """Section SD changes and new / grown / gone defects from dataset ``a`` to ``b``."""
    for name, v in (("match_m", match_m), ("grown_mm", grown_mm), ("min_amplitude_mm", min_amplitude_mm)):
        if not (math.isfinite(v) and v >= 0):
            raise ConfigError(f"{name} = {v!r} must be a finite number >= 0")
    sa, sb = _mean_sd(read_table(a, "sections")), _mean_sd(read_table(b, "sections"))
    sections = []
    for key in sorted(set(sa) | set(sb)):
        va, na, end = sa.get(key, (math.nan, 0, math.nan))
        vb, nb, end_b = sb.get(key, (math.nan, 0, math.nan))
        fa, fb = (None if math.isnan(va) else va), (None if math.isnan(vb) else vb)
        sections.append(
            SectionChange(
                key[0],
                key[1],
                key[2],
                end if math.isfinite(end) else end_b,
                fa,
                fb,
                None if fa is None or fb is None else fb - fa,
                na,
                nb,
            )
        )
    ga = _groups(_measured(read_table(a, "defects")), match_m)
    gb = _groups(_measured(read_table(b, "defects")), match_m)
    # a version-1 dataset has no unassessed table: it cannot say, every run counts as assessing its span
    holes_b = read_table(b, "unassessed") if (b / "unassessed").is_dir() else None
    assessed_b = _assessed_by(read_table(b, "runs"), holes_b)
    changes = []
    for g in gb:
        if g.amplitude_mm < min_amplitude_mm:
            continue
        old = _nearest(g, ga, match_m)
        if old is None:
            changes.append(
                DefectChange(
                    "new", g.line, g.track, g.chainage_m, None, g.amplitude_mm, None, g.severity, g.runs
                )
            )
        elif g.amplitude_mm - old.amplitude_mm >= grown_mm:
            changes.append(
                DefectChange(
                    "grown",
                    g.line,
                    g.track,
                    g.chainage_m,
                    old.amplitude_mm,
                    g.amplitude_mm,
                    g.amplitude_mm - old.amplitude_mm,
                    g.severity,
                    g.runs,
                )
            )
    for g in ga:
        if g.amplitude_mm >= min_amplitude_mm and _nearest(g, gb, match_m) is None:
            kind = "gone" if assessed_b(g.line, g.track, g.chainage_m) else "unassessed"
            changes.append(
                DefectChange(kind, g.line, g.track, g.chainage_m, g.amplitude_mm, None, None, None, 0)
            )
    changes.sort(key=lambda d: (d.line, d.track, d.chainage_m))
    return DatasetComparison(sections, changes, match_m, grown_mm, min_amplitude_mm)


def write_comparison(result: DatasetComparison, out: Path) -> Path:
    """The comparison as JSON (atomic)."""
    return atomic.write_text(out, json.dumps(result.to_dict(), indent=2))


def compare(
    a: Path,
    b: Path,
    match_m: float,
    grown_mm: float,
    min_amplitude_mm: float,
    out: Path | None,
    echo: Echo,
) -> DatasetComparison:
    """The command: the summary on stdout, the whole comparison as JSON in ``out``."""
    if out is not None:
        writable_file(out, "--out")
    result = compare_datasets(a, b, match_m=match_m, grown_mm=grown_mm, min_amplitude_mm=min_amplitude_mm)
    echo(result.text())
    if out is not None:
        echo(f"wrote {write_comparison(result, out)}")
    return result
