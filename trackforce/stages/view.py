"""``trackforce view``: a run (or every estimated run of a campaign) as a
Rerun replay along the line, or a run as a plottable MCAP for Foxglove.

The stage reads the run folder, asks the estimator for what is derived
(display decimation of the forces, sections, defects, spectra; the
streaming estimate for ``--live``), and hands plain arrays to ``viz``,
which only draws them.  What one run's replay holds is built in
:mod:`trackforce.stages.view_content`; this module is the command: where
the replay goes (save, spawn, serve, connect) and the live replay.
"""

from __future__ import annotations

import ipaddress
import signal
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from estimator.bands import parse_band
from estimator.inputs import sample_rate_hz
from estimator.profile import EstimateConfig
from ingest.channel_map import FORCE_CHANNELS
from ingest.run_reader import load_gnss, load_run
from schemas import atomic
from schemas.errors import ConfigError, InputFileError
from schemas.limits import load_limits
from trackforce.stages.common import PROFILE_FILE, load_profile, run_inputs
from trackforce.stages.view_content import FORCE_DISPLAY_HZ, build_replay, run_folders
from viz.replay.content import ForceTrack, GnssTrack

SERVE_POLL_S = 0.5


@dataclass(frozen=True)
class Target:
    """Where ``trackforce view`` sends the replay: exactly one of the four."""

    save: Path | None = None
    spawn: bool = False
    serve: bool = False
    connect: str | None = None
    grpc_port: int = 9876
    web_port: int = 9090
    host: str = "127.0.0.1"  # --serve listens here only (0.0.0.0 / :: every interface)

    def __post_init__(self) -> None:
        if sum([self.save is not None, self.spawn, self.serve, self.connect is not None]) != 1:
            raise ConfigError("choose exactly one of --save FILE, --spawn, --serve, --connect URL")
        try:
            ipaddress.ip_address(self.host)
        except ValueError:
            raise ConfigError(
                f"--host {self.host!r} is not an IP address: 127.0.0.1 (this machine only, the default), "
                "0.0.0.0 or :: (every interface), or one of this machine's addresses"
            ) from None


# --------------------------------------------------------------------------- the command


def _wait_for_ctrl_c(echo: Callable[[str], None], stop: Callable[[], bool] | None) -> None:
    """Block until Ctrl-C (SIGINT) or SIGTERM, or until ``stop()`` says so (tests)."""
    stopping = []

    def _stop(signum: int, frame: object) -> None:
        stopping.append(signum)

    old = signal.signal(signal.SIGTERM, _stop)
    try:
        while not stopping and not (stop is not None and stop()):
            time.sleep(SERVE_POLL_S)
    except KeyboardInterrupt:
        pass
    finally:
        signal.signal(signal.SIGTERM, old)
    echo("stopped serving")


def _file_stamp(path: Path) -> tuple[int, int, int] | None:
    """(inode, mtime ns, size) of ``path``, None if absent: an atomic write changes the inode."""
    try:
        st = path.stat()
    except FileNotFoundError:
        return None
    return (st.st_ino, st.st_mtime_ns, st.st_size)


def view(
    path: Path,
    target: Target,
    *,
    limits_path: Path | None = None,
    echo: Callable[[str], None] = print,
    stop: Callable[[], bool] | None = None,
) -> str:
    """``trackforce view PATH``: one run or a campaign, to ``target``; returns the last message."""
    from viz.replay import blueprint, send, sinks

    before = _file_stamp(target.save) if target.save is not None else None
    limits = load_limits(limits_path)
    folders = run_folders(path)
    runs = [build_replay(d, limits) for d in folders]
    ids = [r.run_id for r in runs]
    if len(set(ids)) < len(ids):  # one recording per run id: two would be merged into one
        twice = next(i for i in ids if ids.count(i) > 1)
        where = [str(d.name) for d, i in zip(folders, ids, strict=True) if i == twice]
        raise InputFileError(
            f"run folders {', '.join(where)} carry the same run id '{twice}' (copied folders?): "
            "re-ingest one with another --run-id",
            file=path,
        )
    bp = blueprint.blueprint(runs[0].band)
    if target.save is not None:
        if target.save.suffix == ".mcap" and len(runs) != 1:
            raise ConfigError("a plottable MCAP holds one run: give a run folder, not a campaign", file=path)
        # two commands saving one file take turns (a lock beside it), and the second says
        # that it replaced the first's file: both cannot claim the same name
        with atomic.locked(
            target.save, on_wait=lambda: echo(f"waiting: another trackforce is writing {target.save}")
        ):
            replaced = _file_stamp(target.save) != before
            if target.save.suffix == ".mcap":
                from viz import foxglove_mcap

                counts = foxglove_mcap.write_profile_mcap(target.save, runs[0])
                what = f"{', '.join(f'{t}: {n}' for t, n in counts.items())} messages"
            else:
                with sinks.rrd_file(target.save, ids, bp) as streams:
                    for r in runs:
                        send.send_run(streams[r.run_id], r)
                what = f"{len(runs)} recording{'s' if len(runs) > 1 else ''}"
        if replaced:
            what += "; it replaces the file another trackforce wrote there while this one ran"
        return f"wrote {target.save} ({what})"
    if target.spawn:
        live = sinks.spawn(ids, bp)
    elif target.serve:
        live = sinks.serve(ids, bp, grpc_port=target.grpc_port, web_port=target.web_port, host=target.host)
    else:
        assert target.connect is not None
        live = sinks.connect(ids, bp, target.connect)
    for r in runs:
        send.send_run(live.streams[r.run_id], r)
    live.flush()
    live.set_cursor(runs[-1].first_valid_chainage_m())
    for n in live.notes:
        echo(n)
    if target.serve:
        echo(f"serving {len(runs)} recording(s): open {live.web_url}")
        echo(f"(or a native viewer: rerun --connect {live.grpc_url}); Ctrl-C to stop")
        _wait_for_ctrl_c(echo, stop)
        live.close()
        return "done"
    live.close()
    return f"sent {len(runs)} recording(s) to {'a spawned viewer' if target.spawn else target.connect}"


def view_run(run_dir: Path, save: Path) -> str:
    """The replay of one run into ``save`` (.rrd, or .mcap for Foxglove), with the example limit table."""
    return view(run_dir, Target(save=save))


# --------------------------------------------------------------------------- live


def _streaming_setup(run_dir: Path) -> tuple[Any, Any, Any]:
    """(run inputs, parameters, config) of the streaming estimate, with the model,
    band and parameters the run was estimated with (or the defaults)."""
    from dataclasses import replace

    from estimator.models import get_model
    from trackforce.vehicle import load_vehicle

    run = load_run(run_dir)
    x = run_inputs(run)
    par: dict[str, Any] = {}
    if (run_dir / PROFILE_FILE).exists():
        par = load_profile(run_dir).estimate_step
    if par.get("model") and par.get("params"):
        name = str(par["model"])
        params = get_model(name).params_type.from_mapping(par["params"], where=str(run_dir / PROFILE_FILE))
    else:
        name, params = load_vehicle(None)
    config = EstimateConfig(model=name, band=parse_band(par.get("band", "D1")))
    if config.wheel_circumference_m is None and x.circumference_m is not None:
        config = replace(config, wheel_circumference_m=x.circumference_m)
    # line_hz "auto": the streaming estimator tracks the lines itself, all along
    # the run, as `estimate --streaming` does
    return x, params, config


def view_live(
    path: Path,
    target: Target,
    *,
    speed: float = 1.0,
    chunk_s: float = 0.5,
    echo: Callable[[str], None] = print,
    stop: Callable[[], bool] | None = None,
) -> str:
    """``trackforce view RUN --live``: the raw channels fed chunk by chunk through
    the streaming estimator, at ``speed`` times real time, into a viewer."""
    from estimator.decimate import StreamingDecimator
    from estimator.streaming import StreamingEstimator
    from viz.replay import blueprint, live, sinks
    from viz.replay.content import LiveChunk

    if target.save is not None:
        raise ConfigError("--live streams to a viewer: use it with --spawn, --serve or --connect URL")
    if not speed > 0:
        raise ConfigError(f"--speed {speed!r} must be > 0 (times real time)")
    folders = run_folders(path)
    if len(folders) != 1:
        raise ConfigError("--live replays one run: give a run folder", file=path)
    run_dir = folders[0]
    x, params, config = _streaming_setup(run_dir)
    fs = sample_rate_hz(x.time_ns)
    est = StreamingEstimator(params, x.geometry, config, fs)
    dec = StreamingDecimator(5, fs, FORCE_DISPLAY_HZ)
    g = x.geometry
    force_chainage = g.chainage(x.distance_m + g.iws_offset_m)
    ref_x = ref_v = np.zeros(0)
    if (run_dir / PROFILE_FILE).exists():
        p = load_profile(run_dir)
        ok = np.isfinite(p.reference_mm)
        ref_x, ref_v = p.chainage_m[ok], p.reference_mm[ok]
    run = load_run(run_dir)
    gt = load_gnss(run)
    run_id = run.run_id
    doc = (
        f"# {run_id}: live replay\n\nThe raw channels, chunk by chunk ({chunk_s:g} s), through the streaming "
        f"(causal) estimator at {speed:g}x real time. The estimate appears **{est.delay_m:.1f} m behind the "
        f"vehicle** (the causal band-pass's delay; measured as the run goes), up to {est.lookahead_bound_s:.2f} s "
        "later after a short force dropout (its fill waits for the samples after it), and is logged, on the "
        f"`time` timeline, when it became known. Model {config.model}, band {config.band.value}; forces {FORCE_DISPLAY_HZ:g} Hz, anti-aliased "
        "(causal low-pass). The measured level is the optical TG output of the same run.\n"
    )
    bp = blueprint.blueprint(config.band.value, live=True)
    if target.spawn:
        conn = sinks.spawn([run_id], bp)
    elif target.serve:
        conn = sinks.serve(
            [run_id], bp, grpc_port=target.grpc_port, web_port=target.web_port, host=target.host
        )
        echo(f"serving the live replay: open {conn.web_url} (Ctrl-C to stop)")
    else:
        assert target.connect is not None
        conn = sinks.connect([run_id], bp, target.connect)
    rec = conn.streams[run_id]
    live.start(rec, doc)
    n = max(int(round(chunk_s * fs)), 1)
    t0_ns = int(x.time_ns[0])
    wall0 = time.monotonic()
    sent_ref = 0
    order = np.argsort(ref_x) if g.sign > 0 else np.argsort(-ref_x)
    ref_x, ref_v = ref_x[order], ref_v[order]
    points = 0
    for i in range(0, x.time_ns.size, n):
        j = min(i + n, x.time_ns.size)
        sp = None if x.speed_mps is None else x.speed_mps[i:j]
        chunk = est.push(x.time_ns[i:j], x.forces_n[:, i:j], x.distance_m[i:j], sp)
        if j == x.time_ns.size:
            tail = est.finish()
            chunk = type(chunk)(
                *(np.concatenate([getattr(chunk, f), getattr(tail, f)]) for f in chunk.__dataclass_fields__)
            )
        block = np.vstack([x.forces_n[:, i:j], x.forces_n[:, i:j].sum(axis=0, keepdims=True)])
        keep, vals = dec.push(block)
        k = i + keep
        vehicle = float(force_chainage[j - 1])
        upto = np.searchsorted(g.sign * ref_x, g.sign * vehicle, side="right")
        gsel = None
        if gt is not None:
            gsel = (gt.time_ns >= x.time_ns[i]) & (gt.time_ns <= x.time_ns[j - 1])
        live.send_chunk(
            rec,
            LiveChunk(
                forces=ForceTrack(
                    x.time_ns[k] - t0_ns,
                    force_chainage[k],
                    {name: vals[q] for q, name in enumerate(FORCE_CHANNELS)},
                    vals[-1],
                    "live",
                ),
                available_ns=int(x.time_ns[j - 1]) - t0_ns,
                vehicle_chainage_m=vehicle,
                speed_chainage_m=chunk.chainage_m,
                speed_kmh=chunk.speed_mps * 3.6,
                estimate_chainage_m=chunk.chainage_m,
                estimate_mm=chunk.estimate_mm,
                valid=chunk.valid,
                reference_chainage_m=ref_x[sent_ref:upto],
                reference_mm=ref_v[sent_ref:upto],
                gnss=None
                if gt is None or gsel is None
                else GnssTrack(
                    gt.time_ns[gsel] - t0_ns,
                    np.interp(
                        gt.time_ns[gsel].astype(np.float64), x.time_ns.astype(np.float64), force_chainage
                    ),
                    gt.channels["lat"].values[gsel].astype(np.float64),
                    gt.channels["lon"].values[gsel].astype(np.float64),
                ),
            ),
        )
        sent_ref = max(sent_ref, int(upto))
        points += chunk.estimate_mm.size
        # pace: this chunk's end is due at (its run time) / speed after the start
        due = wall0 + (int(x.time_ns[j - 1]) - t0_ns) / 1e9 / speed
        pause = due - time.monotonic()
        if pause > 0:
            time.sleep(pause)
        if stop is not None and stop():
            break
    conn.flush()
    ahead_s, _, ahead_m = est.lookahead
    msg = (
        f"live replay of {run_id}: {points} estimate points, {est.delay_m:.1f} m behind the vehicle "
        f"(up to {ahead_s:.2f} s / {ahead_m:.0f} m more after a short dropout)"
    )
    if target.serve:
        echo(msg)
        _wait_for_ctrl_c(echo, stop)
    conn.close()
    return msg
