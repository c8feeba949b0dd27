"""Replay write speed: a 30 km run as an .rrd, as a ratio against a bare
``send_columns`` of the same arrays in the same process.

    .venv/bin/python bench/bench_replay.py

The run is built from arrays of the sizes a 30 km run at 160 km/h has
(0.25 m grid: 120 000 profile rows; forces at 1 kHz for 675 s: 675 000
samples of four channels), so that the figure is the replay's own cost:

- replay: the forces decimated to 100 Hz with the anti-alias filter
  (``estimator.decimate``), then ``viz.replay`` writing everything it shows
  (eight profile-grid series, the five force series on two timelines, mask,
  sections, defects, events, map, the per-metre chainage label, document).
- bare: one ``RecordingStream.save`` and one ``send_columns`` per series of
  the same eight profile series and the five decimated force series.
Peak resident memory of the process is printed too (the series go out in
pieces of ``viz.replay.send.PIECE_ROWS`` rows).  Nothing is asserted.
"""

from __future__ import annotations

import resource
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import rerun as rr

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from estimator.decimate import decimate_for_display  # noqa: E402
from viz.replay import blueprint, send, sinks  # noqa: E402
from viz.replay.content import (  # noqa: E402
    DefectList,
    ForceTrack,
    GnssTrack,
    MaskSpan,
    ProfileSeries,
    ReplayRun,
    SectionFigures,
)


def arrays(seed: int = 1) -> tuple[dict[str, np.ndarray], np.ndarray, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    n = 120_000
    x = 12_000.0 + 0.25 * np.arange(n)
    grid = {
        k: rng.normal(size=n)
        for k in ("measured", "estimated", "residual", "masked", "speed", "sd", "a", "b")
    }
    m = 675_000  # 1 kHz for 675 s
    t = (np.arange(m) * 1e6).astype(np.int64)
    forces = 55e3 + 3e3 * rng.normal(size=(4, m))
    return grid, x, np.vstack([forces, forces.sum(axis=0)]), t


def replay_run(grid: dict[str, np.ndarray], x: np.ndarray, forces: np.ndarray, t: np.ndarray) -> ReplayRun:
    dec = decimate_for_display(forces, 1000.0, 100.0)
    fx = 12_000.0 + 30_000.0 * np.arange(forces.shape[1]) / forces.shape[1]
    valid = np.abs(grid["masked"]) < 2.5
    starts = np.arange(12_000.0, 42_000.0, 200.0)
    k = 150
    return ReplayRun(
        run_id="b30",
        band="D1",
        profile=ProfileSeries(
            chainage_m=x,
            estimate_mm=np.where(valid, grid["estimated"], np.nan),
            valid=valid,
            speed_kmh=160 + grid["speed"],
            time_ns=(np.arange(x.size) * 5.6e6).astype(np.int64),
            reference_mm=grid["measured"],
            residual_mm=grid["residual"],
        ),
        mask=[MaskSpan(12_000.0 + 200 * i, 12_000.0 + 200 * i + 5, "bench") for i in range(100)],
        forces=ForceTrack(
            t[dec.index],
            fx[dec.index],
            {name: dec.values[i] for i, name in enumerate(("Q_fR", "Q_fL", "Q_rR", "Q_rL"))},
            dec.values[4],
            "100 Hz, anti-aliased",
        ),
        gnss=GnssTrack(
            t[::100],
            fx[::100],
            43.0 + 0.2 * np.arange(t[::100].size) / t[::100].size,
            11.0 + 0.1 * np.arange(t[::100].size) / t[::100].size,
        ),
        sections=SectionFigures(
            starts,
            starts + 200.0,
            np.abs(grid["sd"][: starts.size]),
            np.abs(grid["a"][: starts.size]),
            ["A"] * starts.size,
            200.0,
        ),
        defects=DefectList(
            np.linspace(12_100.0, 41_900.0, k),
            -3.0 * np.ones(k),
            3.0 * np.ones(k),
            ["alert"] * k,
            "EXAMPLE values",
        ),
        document_md="# bench\n",
    )


def bare(path: Path, grid: dict[str, np.ndarray], x: np.ndarray, forces: np.ndarray, t: np.ndarray) -> None:
    dec = decimate_for_display(forces, 1000.0, 100.0)  # the same decimated arrays (its cost is in both)
    fx = 12_000.0 + 30_000.0 * np.arange(forces.shape[1]) / forces.shape[1]
    rec = rr.RecordingStream("bench", recording_id="bare", send_properties=False)
    rec.save(path)
    idx = np.rint(x * 1000).astype(np.int64)
    for name, v in grid.items():
        rec.send_columns(
            f"s/{name}",
            indexes=[rr.TimeColumn("chainage_mm", sequence=idx)],
            columns=rr.Scalars.columns(scalars=v),
        )
    fidx = np.rint(fx[dec.index] * 1000).astype(np.int64)
    for i in range(dec.values.shape[0]):
        rec.send_columns(
            f"f/{i}",
            indexes=[
                rr.TimeColumn("chainage_mm", sequence=fidx),
                rr.TimeColumn("time", duration=t[dec.index].astype("timedelta64[ns]")),
            ],
            columns=rr.Scalars.columns(scalars=dec.values[i]),
        )
    rec.flush()
    rec.disconnect()


def main() -> None:
    grid, x, forces, t = arrays()
    rss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    with tempfile.TemporaryDirectory() as d:
        best_bare = best_ours = np.inf
        for _ in range(3):
            t0 = time.perf_counter()
            bare(Path(d) / "bare.rrd", grid, x, forces, t)
            best_bare = min(best_bare, time.perf_counter() - t0)
            t0 = time.perf_counter()
            run = replay_run(grid, x, forces, t)
            with sinks.rrd_file(Path(d) / "replay.rrd", ["b30"], blueprint.blueprint()) as streams:
                send.send_run(streams["b30"], run)
            best_ours = min(best_ours, time.perf_counter() - t0)
        size = (Path(d) / "replay.rrd").stat().st_size / 1e6
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print("30 km run (120 000 profile rows, 675 000 force samples x 4 at 1 kHz, shown at 100 Hz):")
    print(f"  bare send_columns of the same arrays: {best_bare:.2f} s")
    print(f"  trackforce replay (decimation + everything shown): {best_ours:.2f} s  ({size:.1f} MB)")
    print(f"  ratio replay / bare: {best_ours / best_bare:.2f}   (target: replay <= 2 s)")
    print(f"  peak RSS: {rss:.0f} MB (arrays alone: {rss0:.0f} MB)")


if __name__ == "__main__":
    main()
