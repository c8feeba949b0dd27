"""Odometry channels that live on another clock, put onto the force clock.

On board, speed and the tachometer usually come from the vehicle bus (another
MCAP topic, TDMS group, MDF4 channel group, or a CSV column with its own time
column), at 10-100 Hz or at the force rate but on another clock.  They are
still *the* ``speed`` / ``tacho`` / ``odometer`` of the run: after the
streamed write, this module adds them to ``recording.parquet`` on the force
clock, so that every stage finds them where it finds the forces.  The
originals stay, untouched, in their own table.

- ``speed``: linear interpolation in time; a dropout (NaN) stays a dropout.
- ``tacho``: the counter is unwrapped first (a counter that goes back by
  more than half its range wrapped: ``wrap`` in the map, or the range of its
  unsigned integer type), checked monotone, then interpolated linearly
  between counts (float, pulses).
- ``odometer``: linear interpolation, like speed.

A tacho on the force clock itself is checked monotone the same way; if its
counter wraps, ``tacho`` becomes the unwrapped count and the counter as read
is kept beside it as ``tacho_counter``.

Force samples outside the other table's time span are NaN (no extrapolation);
the coverage and the clock offset between the two tables (start and end) are
recorded in ``run.json`` (``resampled``), and zero overlap is refused.

A table on a clock of its own (a GNSS on GPS time) was put on the force clock
before it got here, by the map's ``clock_offset_s`` (:mod:`ingest.time_base`);
:func:`check_clocks` then checks every other table that holds a mapped
channel, GNSS included, against the forces' time span (``run.json`` ``clocks``).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from ingest.channel_map import ChannelMap
from ingest.run_sink import TableStats
from schemas.errors import InputFileError
from schemas.tables import field

ODOMETRY = ("speed", "tacho", "odometer")
_BATCH_ROWS = 1 << 20


def unwrap_counter(
    counts: np.ndarray, wrap: float | None, *, file: str, table: str
) -> tuple[np.ndarray, int]:
    """A cumulative pulse counter (shape (n,), NaN = no reading) -> monotone
    float64 counts and the number of wraps undone.

    A step back of more than half of ``wrap`` is a wrap (``wrap`` added from
    there on); any other step back is refused, naming the sample.
    """
    c = np.asarray(counts, dtype=np.float64)
    good = np.flatnonzero(np.isfinite(c))
    if good.size == 0:
        return c, 0
    v = c[good]
    d = np.diff(v)
    wraps = 0
    if wrap is not None:
        jumps = d < -wrap / 2
        wraps = int(jumps.sum())
        if wraps:
            v = v + wrap * np.concatenate([[0], np.cumsum(jumps)])
            d = np.diff(v)
    back = np.flatnonzero(d < 0)
    if back.size:
        i = int(back[0]) + 1
        hint = "" if wrap is not None else " (a counter that wraps? set wrap = N on the tacho channel)"
        raise InputFileError(
            f"tacho counter goes back at sample {int(good[i])} of table '{table}': "
            f"{v[i - 1]:.15g} then {v[i]:.15g}{hint}",
            file=file,
            channel="tacho",
        )
    out = np.full(c.shape, np.nan)
    out[good] = v
    return out, wraps


def _default_wrap(values: np.ndarray) -> float | None:
    if values.dtype.kind == "u":
        return float(np.iinfo(values.dtype).max) + 1.0
    return None


def _interp(t_main: np.ndarray, t_src: np.ndarray, v_src: np.ndarray, drop_nan: bool) -> np.ndarray:
    if drop_nan:  # a counter reading missing is not a counter stopped: interpolate across
        ok = np.isfinite(v_src)
        t_src, v_src = t_src[ok], v_src[ok]
    if t_src.size == 0:
        return np.full(t_main.shape, np.nan)
    # float64 seconds relative to the first source sample: ns resolution over ~100 days
    t0 = t_src[0]
    return np.interp(
        (t_main - t0).astype(np.float64), (t_src - t0).astype(np.float64), v_src, left=np.nan, right=np.nan
    )


def check_clocks(
    stats: dict[str, TableStats], cmap: ChannelMap, main: str, source_file: str
) -> tuple[dict[str, dict[str, Any]], list[str]]:
    """Every other table that holds a mapped channel (GNSS, a vehicle bus),
    against the force clock: the ``clock_offset_s`` the map applied, where it
    starts and ends against the forces, and how much of the forces' span it
    covers.  None at all is refused (another time origin: the map's
    ``clock_offset_s`` puts it right); under 90 % is a warning.  Returns the
    ``run.json`` ``clocks`` entries and the warnings."""
    ms = stats[main]
    span = max(ms.end_ns - ms.start_ns, 1)
    out: dict[str, dict[str, Any]] = {}
    warnings: list[str] = []
    for name, st in stats.items():
        mapped = [c for c, m in st.channels.items() if m.get("canonical") and c in cmap.channels]
        if name == main or not mapped or not st.rows:
            continue
        offsets = {cmap.channels[c].clock_offset_s for c in mapped}
        applied = next(iter(offsets)) or 0.0
        start, end = (st.start_ns - ms.start_ns) / 1e9, (st.end_ns - ms.end_ns) / 1e9
        covered = max(0, min(st.end_ns, ms.end_ns) - max(st.start_ns, ms.start_ns)) / span
        out[name] = {
            "channels": mapped,
            "time_source": st.time_source,
            "clock_offset_s": applied,
            "start_offset_s": start,
            "end_offset_s": end,
            "coverage": covered,
        }
        what = f"table '{name}' ({', '.join(mapped)})"
        hint = f"clock_offset_s = {applied + start:.9g}" if applied else f"clock_offset_s = {start:.9g}"
        if st.end_ns < ms.start_ns or st.start_ns > ms.end_ns:
            raise InputFileError(
                f"{what}, {st.start_ns / 1e9:.6f}..{st.end_ns / 1e9:.6f} s, does not overlap the forces "
                f"({ms.start_ns / 1e9:.6f}..{ms.end_ns / 1e9:.6f} s): clock offset {start:+.6g} s "
                f"at the start; the two need one clock: if it is another time origin, set {hint} "
                f"on {' and '.join(mapped)} (this clock minus the force clock)",
                file=source_file,
                channel=mapped[0],
            )
        if covered < 0.9 and not set(mapped) & set(ODOMETRY):  # odometry: onto_force_clock says it
            warnings.append(
                f"{what} covers {100 * covered:.1f} % of the forces' time span (starts {start:+.6g} s, "
                f"ends {end:+.6g} s against them, clock_offset_s {applied:g} applied): another clock? "
                "set clock_offset_s on its channels"
            )
    return out, warnings


def onto_force_clock(
    folder: Path, stats: dict[str, TableStats], cmap: ChannelMap, main: str, source_file: str
) -> tuple[dict[str, dict[str, Any]], list[str]]:
    """Add the odometry channels of other tables to ``folder/<main>.parquet``.

    ``stats``: the sink's per-table statistics (updated: the main table gains
    the channels).  Returns the ``run.json`` ``resampled`` entries and warnings.
    """
    wanted: dict[str, str] = {}  # channel -> table it lives in
    for name in ODOMETRY:
        if name not in cmap.channels or name in stats[main].channels:
            continue
        home = next((t for t, st in stats.items() if t != main and name in st.channels), None)
        if home is not None:
            wanted[name] = home
    main_path = folder / stats[main].file
    info: dict[str, dict[str, Any]] = {}
    warnings: list[str] = []
    replaced = _unwrap_main_tacho(main_path, stats[main], cmap, main, source_file, info)
    if not wanted and not replaced:
        return {}, []
    t_main = pq.read_table(main_path, columns=["time_ns"]).column("time_ns").to_numpy()
    added: dict[str, np.ndarray] = {}
    for name, home in wanted.items():
        st = stats[home]
        src = pq.read_table(folder / st.file, columns=["time_ns", name])
        t_src = src.column("time_ns").to_numpy()
        raw = src.column(name).to_numpy(zero_copy_only=False)
        entry: dict[str, Any] = {
            "from_table": home,
            "source_rows": int(t_src.size),
            "source_rate_hz": float((t_src.size - 1) / ((t_src[-1] - t_src[0]) / 1e9))
            if t_src.size > 1 and t_src[-1] > t_src[0]
            else None,
            # the other table's clock relative to the force clock: where it starts and ends
            "start_offset_s": (int(t_src[0]) - int(t_main[0])) / 1e9,
            "end_offset_s": (int(t_src[-1]) - int(t_main[-1])) / 1e9,
            "clock_offset_s": cmap.channels[name].clock_offset_s or 0.0,  # applied before (assemble)
        }
        if name == "tacho":
            spec = cmap.channels["tacho"]
            wrap = spec.wrap if spec.wrap is not None else _default_wrap(raw)
            counts, wraps = unwrap_counter(raw, wrap, file=source_file, table=home)
            entry |= {"method": "counter unwrapped, linear between counts", "wrap": wrap, "wraps": wraps}
            values = _interp(t_main, t_src, counts, drop_nan=True)
        else:
            entry["method"] = "linear"
            values = _interp(t_main, t_src, raw.astype(np.float64), drop_nan=False)
        inside = (t_main >= t_src[0]) & (t_main <= t_src[-1])
        covered = float(inside.mean())
        entry["coverage"] = covered
        if not inside.any():
            raise InputFileError(
                f"{name} (table '{home}', {t_src[0] / 1e9:.6g}..{t_src[-1] / 1e9:.6g} s) does not overlap "
                f"the forces ({t_main[0] / 1e9:.6g}..{t_main[-1] / 1e9:.6g} s): clock offset "
                f"{entry['start_offset_s']:.6g} s; the two tables need one clock",
                file=source_file,
                channel=name,
            )
        if covered < 1.0:
            warnings.append(
                f"{name} from table '{home}' covers {100 * covered:.1f} % of the force samples "
                f"(clock offset {entry['start_offset_s']:+.6g} s at the start, "
                f"{entry['end_offset_s']:+.6g} s at the end); the rest is NaN"
            )
        added[name] = values
        info[name] = entry
    mst = stats[main]
    fields = []
    for name, values in added.items():
        if name in mst.channels:  # an unmapped column of the same name
            raise InputFileError(
                f"the force table already has a column '{name}'; cannot add the mapped one from '{wanted[name]}'",
                file=source_file,
            )
        meta = stats[wanted[name]].channels[name]
        mst.channels[name] = meta | {"canonical": True, "resampled_from": wanted[name]}
        mst.nan_counts[name] = int(np.isnan(values).sum())
        fields.append(
            field(
                name,
                pa.float64(),
                meta["unit"],
                source_column=meta["source_column"],
                source_unit=meta["source_unit"],
                canonical="true",
                resampled_from=wanted[name],
            )
        )
    if replaced:  # the counter as the file has it, beside the unwrapped count
        raw_tacho = replaced.pop("tacho_counter")
        meta = mst.channels["tacho"]
        mst.channels["tacho_counter"] = meta | {"canonical": False}
        mst.nan_counts["tacho_counter"] = mst.nan_counts.get("tacho", 0)
        added["tacho_counter"] = raw_tacho
        fields.append(
            field(
                "tacho_counter",
                pa.from_numpy_dtype(raw_tacho.dtype),
                meta["unit"],
                source_column=meta["source_column"],
                source_unit=meta["source_unit"],
                canonical="false",
            )
        )
    _append_columns(main_path, added, fields, replaced)
    return info, warnings


def _unwrap_main_tacho(
    path: Path, st: TableStats, cmap: ChannelMap, main: str, source_file: str, info: dict[str, dict[str, Any]]
) -> dict[str, np.ndarray]:
    """A tacho on the force clock itself: checked monotone; if its counter
    wraps, the column becomes the unwrapped count and the counter as read is
    kept as ``tacho_counter``.  Returns {"tacho": unwrapped, "tacho_counter": raw} or {}."""
    if "tacho" not in st.channels or "tacho" not in cmap.channels:
        return {}
    raw = pq.read_table(path, columns=["tacho"]).column("tacho").to_numpy(zero_copy_only=False)
    spec = cmap.channels["tacho"]
    wrap = spec.wrap if spec.wrap is not None else _default_wrap(raw)
    counts, wraps = unwrap_counter(raw, wrap, file=source_file, table=main)
    if not wraps:
        return {}
    info["tacho"] = {"from_table": main, "method": "counter unwrapped", "wrap": wrap, "wraps": wraps}
    unwrapped = counts.astype(np.int64) if raw.dtype.kind in "iu" else counts  # exact: integers below 2^53
    return {"tacho": unwrapped, "tacho_counter": raw}


def _append_columns(
    path: Path,
    added: dict[str, np.ndarray],
    fields: list[pa.Field],
    replaced: dict[str, np.ndarray] | None = None,
) -> None:
    """Rewrite ``path`` with the ``added`` columns (and the ``replaced`` ones'
    new values), batch by batch (bounded memory)."""
    replaced = replaced or {}
    pf = pq.ParquetFile(path)
    schema = pf.schema_arrow
    for name, values in replaced.items():
        i = schema.get_field_index(name)
        schema = schema.set(i, schema.field(i).with_type(pa.from_numpy_dtype(values.dtype)))
    for f in fields:
        schema = schema.append(f)
    tmp = path.with_name(path.name + ".resampled")
    text = [f.name for f in schema if pa.types.is_string(f.type) or pa.types.is_large_string(f.type)]
    with pq.ParquetWriter(tmp, schema, compression="zstd", use_dictionary=text or False) as w:
        start = 0
        for batch in pf.iter_batches(batch_size=_BATCH_ROWS):
            n = batch.num_rows
            kept = [
                pa.array(replaced[f.name][start : start + n]) if f.name in replaced else col
                for f, col in zip(batch.schema, batch.columns, strict=True)
            ]
            cols = [*kept, *(pa.array(v[start : start + n]) for v in added.values())]
            w.write_table(pa.Table.from_arrays(cols, schema=schema), row_group_size=1 << 20)
            start += n
    pf.close()
    tmp.replace(path)
