"""An MDF4 data logger, as a DAQ writes one while it records: the file's
description (HD, one DG with record ids, a CG per rate, their CNs) first,
then the records appended to one growing DT block as they are acquired, in
time order, both rates interleaved (an *unsorted* MDF4, record id first).
Until it is closed the file says so: identification ``UnFinMF `` with the
unfinalised flags "update cycle counters" and "update the last DT length"
(ASAM MDF 4.1, the ID block); closing writes the counts and the length and
turns it into ``MDF     ``.  A logger killed mid-write (power loss, kill -9)
leaves an unfinalised file that holds every record written before the cut,
the last possibly cut short: the case ``ingest --best-effort`` recovers
(docs/ingest.md "Damaged files").  ``samples.writers.write_mdf4`` (asammdf's
``save``) writes the data first and the description last, so a cut there
leaves nothing to read.

    python -m samples.mdf4_logger OUT_DIR [--length-km 1] [--seed 3] [--pause-after-s S]

writes ``OUT_DIR/recording.mf4`` with its ``channels.toml`` and
``reference.csv``; ``--pause-after-s S``: after S s of records (and half of
the next one) the logger flushes, prints ``paused at S s`` and waits to be
killed, never closing the file.
"""

from __future__ import annotations

import argparse
import struct
import sys
import time
from datetime import UTC, datetime
from pathlib import Path

import numpy as np

from samples.writers import COLUMN, channel_map, write_reference

UNFINALISED_FLAGS = 0x1 | 0x4  # update the CG cycle counters, update the last DT block's length
IWS_ID, GPS_ID = 1, 2
# (name, unit, numpy dtype, MDF data type: 0 unsigned LE, 2 signed LE, 4 float LE)
IWS_CHANNELS = [
    ("t", "s", "<f8"),
    *((c, "kN", "<f4") for c in COLUMN.values()),
    ("V", "km/h", "<f4"),
    ("PULSES", "pulses", "<i4"),
    ("TEMP", "degC", "<f4"),
]
GPS_CHANNELS = [("t", "s", "<f8"), ("LAT", "deg", "<f8"), ("LON", "deg", "<f8")]
_MDF_TYPE = {"f": 4, "i": 2, "u": 0}


class _Blocks:
    """Blocks laid out one after the other from offset 64 (after the ID block)."""

    def __init__(self) -> None:
        self.parts: list[bytes] = []
        self.end = 64

    def reserve(self, size: int) -> int:
        at = self.end
        self.end += (size + 7) // 8 * 8
        return at

    def put(self, at: int, data: bytes) -> None:
        assert at == 64 + sum(len(p) for p in self.parts), "blocks are written in address order"
        self.parts.append(data + b"\0" * ((-len(data)) % 8))


def _block(kind: bytes, links: list[int], data: bytes) -> bytes:
    return (
        b"##"
        + kind
        + b"\0" * 4
        + struct.pack("<QQ", 24 + 8 * len(links) + len(data), len(links))
        + (struct.pack(f"<{len(links)}Q", *links) + data)
    )


def _text(kind: bytes, s: str) -> bytes:
    return _block(kind, [], s.encode() + b"\0")


def _identification(finalised: bool) -> bytes:
    return struct.pack(
        "<8s8s8s4sH30s2H",
        b"MDF     " if finalised else b"UnFinMF ",
        b"4.10    ",
        b"tflogger",
        b"\0" * 4,
        410,
        b"\0" * 30,
        0 if finalised else UNFINALISED_FLAGS,
        0,
    )


def _layout(start_ns: int) -> tuple[bytes, dict[int, int], int, int]:
    """The file's description up to the DT block's header: (bytes from offset 0,
    {record id: address of its CG}, the DT block's address, its data's address)."""
    b = _Blocks()
    hd, dg = b.reserve(104), b.reserve(64)
    texts: list[tuple[int, bytes]] = []

    def text(kind: bytes, s: str) -> int:
        data = _text(kind, s)
        at = b.reserve(len(data))
        texts.append((at, data))
        return at

    groups = [(IWS_ID, "IWS", "instrumented wheelset, leading bogie", IWS_CHANNELS)]
    groups.append((GPS_ID, "GPS", "GNSS receiver", GPS_CHANNELS))
    plan = []
    for rid, acq, comment, chans in groups:
        cg = b.reserve(104)
        acq_at, cmt_at = text(b"TX", acq), text(b"TX", comment)
        cns = []
        for name, unit, dtype in chans:
            cns.append((b.reserve(160), text(b"TX", name), text(b"TX", unit), dtype))
        plan.append((rid, cg, acq_at, cmt_at, cns))
    dt = b.end
    blocks: dict[int, bytes] = dict(texts)
    blocks[hd] = _block(
        b"HD", [dg, 0, 0, 0, 0, 0], struct.pack("<Qhh4B2d", start_ns, 0, 0, 0, 0, 0, 0, 0.0, 0.0)
    )
    blocks[dg] = _block(b"DG", [0, plan[0][1], dt, 0], struct.pack("<B7x", 1))
    cgs = {}
    for k, (rid, cg, acq_at, cmt_at, cns) in enumerate(plan):
        size = sum(np.dtype(d).itemsize for *_x, d in cns)
        nxt = plan[k + 1][1] if k + 1 < len(plan) else 0
        blocks[cg] = _block(
            b"CG", [nxt, cns[0][0], acq_at, 0, 0, cmt_at], struct.pack("<QQHH4xII", rid, 0, 0, 0, size, 0)
        )
        cgs[rid] = cg
        offset = 0
        for j, (cn, name_at, unit_at, dtype) in enumerate(cns):
            dt_ = np.dtype(dtype)
            master = j == 0
            cn_next = cns[j + 1][0] if j + 1 < len(cns) else 0
            blocks[cn] = _block(
                b"CN",
                [cn_next, 0, name_at, 0, 0, 0, unit_at, 0],
                struct.pack(
                    "<4B4I2BH6d",
                    2 if master else 0,
                    1 if master else 0,
                    _MDF_TYPE[dt_.kind],
                    0,
                    offset,
                    8 * dt_.itemsize,
                    0,
                    0,
                    0,
                    0,
                    0,
                    *([0.0] * 6),
                ),
            )
            offset += dt_.itemsize
    for at in sorted(blocks):
        b.put(at, blocks[at])
    head = _identification(False) + b"".join(b.parts)
    assert len(head) == dt
    return head, cgs, dt, dt + 24


def _records(data) -> list[tuple[float, bytes]]:
    """Every record as (time [s], record id + values), both rates, in time order."""
    iws = np.zeros(data.t_s.size, dtype=[("id", "u1")] + [(n, d) for n, _u, d in IWS_CHANNELS])
    iws["id"], iws["t"] = IWS_ID, data.t_s
    for k, col in COLUMN.items():
        iws[col] = data.forces_kn[k]
    iws["V"], iws["PULSES"], iws["TEMP"] = data.v_kmh, data.pulses, data.temp_c
    gps = np.zeros(data.gnss_t_s.size, dtype=[("id", "u1")] + [(n, d) for n, _u, d in GPS_CHANNELS])
    gps["id"], gps["t"], gps["LAT"], gps["LON"] = GPS_ID, data.gnss_t_s, data.lat_deg, data.lon_deg
    out = [(float(r["t"]), r.tobytes()) for r in iws] + [(float(r["t"]), r.tobytes()) for r in gps]
    out.sort(key=lambda x: x[0])  # stable: a GPS fix after the IWS sample of its time
    return out


def log(path: Path, data, pause_after_s: float | None = None, block_s: float = 0.1) -> None:
    """Log ``data`` (:class:`samples.simulate.SimData`) to ``path`` as a DAQ does,
    ``block_s`` of records per write; ``pause_after_s``: see the module's docstring."""
    start = datetime.fromisoformat(data.config.date + "T08:00:00").replace(tzinfo=UTC)
    head, cgs, dt, data_at = _layout(int(start.timestamp()) * 1_000_000_000)
    records = _records(data)
    with open(path, "wb") as f:
        f.write(head + b"##DT" + b"\0" * 4 + struct.pack("<QQ", 24, 0))  # length: not known yet
        f.flush()
        counts = {IWS_ID: 0, GPS_ID: 0}
        i, t_block = 0, block_s
        while i < len(records):
            j = i
            while j < len(records) and records[j][0] < t_block:
                j += 1
            if pause_after_s is not None and t_block > pause_after_s:
                f.write(records[i][1][: len(records[i][1]) // 2])  # the cut falls mid-record
                f.flush()
                print(f"paused at {pause_after_s:g} s", flush=True)
                while True:
                    time.sleep(60)
            f.write(b"".join(r for _t, r in records[i:j]))
            for _t, r in records[i:j]:
                counts[r[0]] += 1
            i, t_block = j, t_block + block_s
        end = f.tell()
        # closing: the DT length, the cycle counters, then the identification
        f.seek(dt + 8)
        f.write(struct.pack("<Q", end - dt))
        for rid, cg in cgs.items():
            f.seek(cg + 24 + 6 * 8 + 8)  # cg_cycle_count, after the links and cg_record_id
            f.write(struct.pack("<Q", counts[rid]))
        f.seek(0)
        f.write(_identification(True))
    assert data_at < end


def main(argv: list[str] | None = None) -> int:
    from samples.simulate import SimConfig, synthesise_run

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("out_dir", type=Path)
    ap.add_argument("--length-km", type=float, default=1.0)
    ap.add_argument("--seed", type=int, default=3)
    ap.add_argument("--speed-kmh", type=float, default=160.0)
    ap.add_argument("--pause-after-s", type=float, default=None)
    args = ap.parse_args(argv)
    cfg = SimConfig(speed_kmh=args.speed_kmh, length_km=args.length_km, seed=args.seed, format="mdf4")
    data = synthesise_run(cfg)
    args.out_dir.mkdir(parents=True, exist_ok=True)
    (args.out_dir / "channels.toml").write_text(channel_map(data, "recording.mf4", "reference.csv"))
    write_reference(args.out_dir / "reference.csv", data)
    log(args.out_dir / "recording.mf4", data, args.pause_after_s)
    return 0


if __name__ == "__main__":
    sys.exit(main())
