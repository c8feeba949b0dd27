"""ASAM MDF (4.x, and 3.x which asammdf also reads), read with asammdf.

Each channel group becomes a :class:`RawGroup` named by its acquisition name
(``acq_name``), else its comment, else ``group<i>``; its master channel is
the group's clock (seconds -> int64 ns, relative to the file's start time,
which is kept in the run's attributes).  Physical values are read (the
file's conversions applied); samples flagged by invalidation bits are
dropouts (NaN).  Array channels are split into ``NAME[i]`` columns.

Value-to-text, value-range-to-text and bit-field-to-text channels (status
words, enumerations) become text, which loses a value the table has no
entry for; so the raw values are kept too, in a ``NAME.raw`` column beside
the text, and the table itself in the run's attributes
(``mdf_text_tables``).
"""

from __future__ import annotations

import gc
import logging
import shutil
import struct
import sys
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from ingest.channel_map import ChannelMap
from ingest.readers.base import RawGroup, RawSource
from schemas.errors import InputFileError

name = "mdf4"
retypes = False  # column types come from the file, never inferred
# "MDF     " finalised files, "UnFinMF " files a logger did not close
MAGICS = (b"MDF     ", b"UnFinMF ")


def detect(head: bytes, path: Path) -> bool:
    return head[:8] in MAGICS


def _group_name(group, index: int, taken: set[str]) -> str:
    cg = group.channel_group
    base = (
        (getattr(cg, "acq_name", "") or "").strip()
        or (getattr(cg, "comment", "") or "").strip()
        or f"group{index}"
    )
    out = base
    while out in taken:
        out = f"{base}#{index}"
    return out


# conversion types whose physical value is text looked up from the raw value
# (MDF4: value-to-text, value-range-to-text, bit field; MDF3: TABX, RTABX)
_TEXT_CONVERSIONS_V4 = {7: "value to text", 8: "value range to text", 11: "bit field to text"}
_TEXT_CONVERSIONS_V3 = {11: "value to text", 12: "value range to text"}


def _text_conversion(channel) -> str | None:
    """The kind of text table ``channel``'s conversion is, None if it is none."""
    conv = getattr(channel, "conversion", None)
    if conv is None:
        return None
    table = _TEXT_CONVERSIONS_V4 if "v4" in type(conv).__module__ else _TEXT_CONVERSIONS_V3
    return table.get(int(getattr(conv, "conversion_type", -1)))


def _text(v: object) -> str:
    if isinstance(v, bytes):
        return v.decode("utf-8", "replace").rstrip("\x00")
    if v is None:
        return ""
    return str(v)  # a nested conversion block: its description


def _table_of(conv, kind: str) -> dict[str, object]:
    """A text conversion as JSON: raw value (or range) -> text, and the default."""
    refs = dict(getattr(conv, "referenced_blocks", {}) or {})
    rows: list[list[object]] = []
    i = 0
    while f"text_{i}" in refs or f"val_{i}" in conv or f"lower_{i}" in conv:
        text = _text(refs.get(f"text_{i}"))
        if kind == "value range to text" or f"lower_{i}" in conv:
            rows.append([float(conv[f"lower_{i}"]), float(conv[f"upper_{i}"]), text])
        elif f"val_{i}" in conv:
            rows.append([float(conv[f"val_{i}"]), text])
        else:
            break
        i += 1
    default = refs.get("default_addr", refs.get("default"))
    return {"conversion": kind, "table": rows, "default": _text(default)}


def _put(cols: dict[str, np.ndarray], units: dict[str, str], col: str, values: np.ndarray, unit: str) -> str:
    """Add a column under ``col`` (``col#1``, ... if taken); return the name used."""
    key = col
    j = 1
    while key in cols:
        key = f"{col}#{j}"
        j += 1
    cols[key] = values
    units[key] = unit
    return key


def _physical(sig, path: Path) -> dict[str, np.ndarray]:
    """One asammdf Signal -> column(s); invalid samples -> NaN."""
    samples = np.asarray(sig.samples)
    nm = sig.name
    if samples.dtype.names:  # structure / composed channel
        out: dict[str, np.ndarray] = {}
        for field in samples.dtype.names:
            sub = samples[field]
            if sub.ndim == 1:
                out[f"{nm}.{field}"] = sub
            else:
                for j in range(int(np.prod(sub.shape[1:]))):
                    out[f"{nm}.{field}[{j}]"] = sub.reshape(sub.shape[0], -1)[:, j]
        return {k: _plain(v) for k, v in out.items()}
    if samples.ndim > 1:
        flat = samples.reshape(samples.shape[0], -1)
        return {f"{nm}[{j}]": _plain(flat[:, j]) for j in range(flat.shape[1])}
    values = _plain(samples)
    inval = getattr(sig, "invalidation_bits", None)
    if inval is not None:
        mask = np.asarray(inval, dtype=bool)
        if mask.any():
            if values.dtype == object:  # text: an invalid sample is empty
                values = values.copy()
                values[mask] = None
            else:
                values = values.astype(np.float64)
                values[mask] = np.nan
    return {nm: values}


def _plain(v: np.ndarray) -> np.ndarray:
    if v.dtype.kind == "S":
        return np.asarray([x.decode("utf-8", "replace").rstrip("\x00") for x in v], dtype=object)
    if v.dtype.kind == "U":
        return v.astype(object)
    if v.dtype.kind == "b":
        return v.astype(np.int8)
    if v.dtype.kind == "O":
        return np.asarray(
            [x.decode("utf-8", "replace") if isinstance(x, bytes) else str(x) for x in v],
            dtype=object,
        )
    return v


def _open(mdf_class, path: Path):
    """Open with asammdf; a damaged file is one InputFileError.  (A half-built
    MDF object complains from its __del__; that noise is swallowed here.)"""
    hook = sys.unraisablehook
    sys.unraisablehook = lambda _unraisable: None
    problem = None
    try:
        try:
            return mdf_class(str(path))
        except Exception as exc:  # asammdf raises many kinds (struct.error, MdfException, ...) for bad bytes
            problem = f"{type(exc).__name__}: {exc}"
        # raised outside the except block, so that no traceback keeps the
        # half-built object (and its __del__) alive past the collection below
    finally:
        gc.collect()
        sys.unraisablehook = hook
    raise InputFileError(f"not a readable MDF file (truncated or damaged: {problem})", file=path)


UNFINALISED = b"UnFinMF "


def _u64(f: Any, at: int, size: int) -> int | None:
    if at < 0 or at + 8 > size:
        return None
    f.seek(at)
    return int(struct.unpack("<Q", f.read(8))[0])


def _data_blocks(path: Path) -> tuple[int, list[tuple[int, int]], bool] | None:
    """Of an MDF 4.x file, read without asammdf: (file size, [(address, declared
    length) of each data group's DT block], True if the first data group's
    description lies within the file).  None: not MDF 4, or not this simple layout."""
    size = path.stat().st_size
    with path.open("rb") as f:
        head = f.read(64)
        if len(head) < 64 or head[:8] not in MAGICS or not head[8:12].startswith(b"4."):
            return None
        dg = _u64(f, 64 + 24, size)  # HD: hd_dg_first
        if dg is None or dg == 0 or dg + 64 > size:
            return size, [], False
        blocks = []
        for _ in range(10_000):
            data = _u64(f, dg + 24 + 16, size)  # DG: dg_data
            if data and data + 24 <= size:
                f.seek(data)
                if f.read(4) == b"##DT":
                    blocks.append((data, _u64(f, data + 8, size) or 0))
            nxt = _u64(f, dg + 24, size)
            if not nxt or nxt + 64 > size:
                break
            dg = nxt
        return size, blocks, True


def _unfinalised_copy(path: Path, folder: Path) -> Path | None:
    """A copy of a cut MDF 4 file in ``folder`` marked unfinalised (cycle counters to
    update), its data blocks that run past the end shortened to it, so that asammdf
    counts the whole records the file holds, as for a file its logger did not close;
    None where the cut took the file's description (nothing can be read)."""
    layout = _data_blocks(path)
    if layout is None or not layout[2]:
        return None
    size, blocks, _ = layout
    past = [(at, n) for at, n in blocks if at + n > size]
    if not past:
        return None
    out = folder / path.name
    shutil.copyfile(path, out)
    with out.open("r+b") as f:
        for at, _n in past:
            f.seek(at + 8)
            f.write(struct.pack("<Q", size - at))
        f.seek(0)
        f.write(UNFINALISED)
        f.seek(60)  # id_unfin_flags
        f.write(struct.pack("<H", 0x1))  # update the CG cycle counters
    return out


def _cycle_counts(mdf: Any) -> list[int]:
    out = []
    for g in mdf.groups:
        try:
            out.append(int(g.channel_group.cycles_nr))
        except (AttributeError, TypeError, ValueError):
            out.append(0)
    return out


def _declared_counts(path: Path) -> list[int] | None:
    """Each channel group's cycle count as the file's CG blocks state it, in the file's
    order (that of asammdf's groups); None where the blocks cannot be followed."""
    size = path.stat().st_size
    out: list[int] = []
    with path.open("rb") as f:
        dg = _u64(f, 64 + 24, size)
        for _ in range(10_000):
            if not dg or dg + 64 > size:
                return out
            cg = _u64(f, dg + 24 + 8, size)  # dg_cg_first
            for _ in range(10_000):
                if not cg or cg + 104 > size:
                    break
                n = _u64(f, cg + 24 + 48 + 8, size)  # cg_cycle_count
                if n is None:
                    return None
                out.append(n)
                cg = _u64(f, cg + 24, size)
            dg = _u64(f, dg + 24, size)
    return None


def _cut_loss(
    plans: list[tuple[int, str, Any, int]],
    whole: dict[int, tuple[np.ndarray, dict[str, np.ndarray], dict[str, str]]],
    declared: list[int] | None,
    path: Path,
) -> str:
    """What a cut file (``declared``: its own counts) or an unfinalised one (None) lost,
    per channel group: the records read, to what time, and the records and seconds lost
    where the file says how many it had."""
    parts = []
    for gi, gname, _picks, n in plans:
        master = whole[gi][0]
        step = float(np.median(np.diff(master))) if master.size > 1 else float("nan")
        part = f"channel group '{gname}' {n} records read (to {master[-1]:.3f} s)" if master.size else gname
        if declared is not None and gi < len(declared) and declared[gi] > n:
            lost = declared[gi] - n
            part += f", {lost} of its {declared[gi]} lost" + (
                f" ({lost * step:.3f} s)" if np.isfinite(step) else ""
            )
        parts.append(part)
    if declared is None:
        return (
            "unfinalised file (its logger did not close it: stopped or killed mid-write; a last "
            "record cut short, if any, is dropped): "
            + "; ".join(parts)
            + "; what it recorded after is not in the file"
        )
    return f"file truncated at byte {path.stat().st_size}: " + "; ".join(parts)


def _records_held(group: Any) -> int | None:
    """Whole records the group's data blocks hold (uncompressed size / record
    size); None where that cannot be told (several groups share the blocks)."""
    try:
        if int(group.data_group.record_id_len):
            return None
        cg = group.channel_group
        size = int(cg.samples_byte_nr) + int(cg.invalidation_bytes_nr)
        if size <= 0:
            return None
        return sum(int(b.original_size) for b in group.get_data_blocks()) // size
    except (AttributeError, TypeError, ValueError):
        return None


def iter_read(
    path: Path, cmap: ChannelMap, chunk_rows: int | None = None
) -> Iterator[tuple[RawSource, float]]:
    """Yield (chunk, fraction done): every channel group's records in ``K``
    aligned slices (one if ``chunk_rows`` is None)."""
    from asammdf import MDF

    if path.stat().st_size == 0:
        raise InputFileError("file is empty", file=path)
    logging.getLogger("asammdf").setLevel(logging.CRITICAL)  # it logs and then raises; we report once
    losses: list[str] = []
    with path.open("rb") as f:
        head = f.read(64)
    declared: list[int] | None = None  # the cut file's own record counts, where it was repaired
    try:
        mdf = _open(MDF, path)
    except InputFileError:
        layout = _data_blocks(path)
        if layout is not None and not layout[2]:
            raise InputFileError(
                "not a readable MDF file (truncated: its channel descriptions, written after the "
                f"data as asammdf's save does, lie past the cut at byte {layout[0]}: nothing in it "
                "can be read)",
                file=path,
            ) from None
        with tempfile.TemporaryDirectory(prefix=".trackforce-mdf-") as tmp:
            copy = _unfinalised_copy(path, Path(tmp))
            if copy is None:
                raise
            mdf = _open(MDF, copy)  # asammdf works on its own copy of an unfinalised file
        declared = _declared_counts(path)
    warnings: list[str] = []
    try:
        plans = []  # (group index, name, picks, cycles)
        text_tables: dict[str, dict[str, object]] = {}
        taken: set[str] = set()
        for gi, group in enumerate(mdf.groups):
            master_index = mdf.masters_db.get(gi)
            gname = _group_name(group, gi, taken)
            try:
                n = int(group.channel_group.cycles_nr)
            except (AttributeError, TypeError, ValueError):
                n = 0
            picks = [(ch.name, gi, ci) for ci, ch in enumerate(group.channels) if ci != master_index]
            held = _records_held(group)
            if held is not None and held > n and picks:
                losses.append(
                    f"channel group '{gname}': its header counts {n} records but its data blocks hold "
                    f"{held} ({held - n} would not be read)"
                )
            elif held is not None and held < n and picks:
                losses.append(
                    f"channel group '{gname}': its header counts {n} records but its data blocks hold "
                    f"only {held} ({n - held} missing: truncated file?)"
                )
                n = held  # never decode past the data: that would be invented samples
            if n == 0 or not picks:
                continue
            taken.add(gname)
            plans.append((gi, gname, picks, n))
        if not plans:
            raise InputFileError("MDF file holds no channel data", file=path)
        start = mdf.header.start_time
        attrs = {
            "mdf_version": str(mdf.version),
            "mdf_start_time": start.isoformat() if start is not None else None,
            "mdf_comment": str(getattr(mdf.header, "comment", "") or ""),
        }
        biggest = max(p[3] for p in plans)
        k_chunks = 1 if chunk_rows is None else max(1, -(-biggest // chunk_rows))
        # each group is decoded once, whole, in its native dtypes (asammdf
        # re-inflates every compressed data block for each record_offset
        # read); the chunks below are slices of it
        whole: dict[int, tuple[np.ndarray, dict[str, np.ndarray], dict[str, str]]] = {}
        master_unit: dict[int, str] = {}  # as the file states it; s by the MDF4 standard
        for gi, gname, picks, _n in plans:
            try:
                # one select for the master too: each call inflates the group's data again
                master_index = mdf.masters_db.get(gi)
                if master_index is None:
                    master = np.asarray(mdf.get_master(gi), dtype=np.float64)
                    signals = mdf.select(picks, raw=False, validate=False)
                else:
                    mname = mdf.groups[gi].channels[master_index].name
                    *signals, msig = mdf.select(
                        [*picks, (mname, gi, master_index)], raw=False, validate=False
                    )
                    master = np.asarray(msig.samples, dtype=np.float64)
                    master_unit[gi] = str(msig.unit or "s").strip() or "s"
                    del msig
            except Exception as exc:  # noqa: BLE001 - asammdf has no error hierarchy
                raise InputFileError(
                    f"channel group '{gname}': data not readable (truncated or damaged file?): {type(exc).__name__}: {exc}",
                    file=path,
                ) from None
            # text-table channels: their raw values too (one more decode of the
            # group, only for groups that have such channels)
            texts = [
                (k, pick)
                for k, pick in enumerate(picks)
                if _text_conversion(mdf.groups[gi].channels[pick[2]])
            ]
            raws = {}
            if texts:
                try:
                    raw_sigs = mdf.select([pick for _k, pick in texts], raw=True, validate=False)
                except Exception as exc:  # noqa: BLE001 - asammdf has no error hierarchy
                    raise InputFileError(
                        f"channel group '{gname}': raw values not readable (truncated or damaged file?): {type(exc).__name__}: {exc}",
                        file=path,
                    ) from None
                raws = {k: rs for (k, _pick), rs in zip(texts, raw_sigs, strict=True)}
            cols_g: dict[str, np.ndarray] = {}
            units_g: dict[str, str] = {}

            for k, sig in enumerate(signals):
                keys = [
                    _put(cols_g, units_g, col, values, str(sig.unit or ""))
                    for col, values in _physical(sig, path).items()
                ]
                if k in raws:
                    channel = mdf.groups[gi].channels[picks[k][2]]
                    raw_keys = [
                        _put(cols_g, units_g, f"{key}.raw", values, "")
                        for key, values in zip(keys, _physical(raws[k], path).values(), strict=True)
                    ]
                    text_tables[f"{gname}/{sig.name}"] = {
                        "columns": keys,
                        "raw_columns": raw_keys,
                        **_table_of(channel.conversion, _text_conversion(channel) or ""),
                    }
            del signals, raws
            whole[gi] = (master, cols_g, units_g)
        if text_tables:
            attrs["mdf_text_tables"] = text_tables
        if declared is not None or head[:8] == UNFINALISED:
            losses.append(_cut_loss(plans, whole, declared, path))
        for k in range(k_chunks):
            groups: dict[str, RawGroup] = {}
            for gi, gname, _picks, n in plans:
                a, b = n * k // k_chunks, n * (k + 1) // k_chunks
                if b == a:
                    continue
                master_g, cols_g, units = whole[gi]
                master = master_g[a:b]
                columns = {c: v[a:b] for c, v in cols_g.items()}
                lengths = {len(v) for v in columns.values()} | {len(master)}
                if len(lengths) > 1:
                    raise InputFileError(
                        f"channel group '{gname}' has channels of unequal length {sorted(lengths)} (damaged file?)",
                        file=path,
                    )
                if len(master) != b - a:
                    raise InputFileError(
                        f"channel group '{gname}': header says {n} records, records {a}..{b} hold {len(master)} (truncated?)",
                        file=path,
                    )
                if master.size and not np.isfinite(master).all():
                    raise InputFileError(
                        f"channel group '{gname}': master channel has non-finite values", file=path
                    )
                if master.size and float(np.abs(master).max()) >= 9.2e9:  # int64 ns: +-292 years
                    i = int(np.argmax(np.abs(master)))
                    raise InputFileError(
                        f"channel group '{gname}': master channel time {float(master[i]):.6g} s at record "
                        f"{a + i} is beyond the range of int64 nanoseconds (292 years)",
                        file=path,
                    )
                groups[gname] = RawGroup(
                    name=gname,
                    columns=columns,
                    clock_ns=np.rint(master * 1e9).astype(np.int64),
                    units=units,
                    clock_unit=master_unit.get(gi, "s"),
                )
            yield (
                RawSource(
                    path=path, format=name, groups=groups, warnings=warnings, attributes=attrs, losses=losses
                ),
                (k + 1) / k_chunks,
            )
    finally:
        mdf.close()


def read(path: Path, cmap: ChannelMap) -> RawSource:
    """The whole file as one RawSource."""
    return next(iter_read(path, cmap, None))[0]
