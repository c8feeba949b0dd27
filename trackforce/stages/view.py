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
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from estimator.bands import parse_band
from estimator.inputs import sample_rate_hz
from estimator.lookahead import Lookahead, LookaheadEstimator
from estimator.profile import EstimateConfig
from estimator.streaming import StreamingEstimator, cat_chunks
from ingest.channel_map import FORCE_CHANNELS
from ingest.run_reader import load_gnss, load_run
from schemas import atomic
from schemas.errors import ConfigError, InputFileError
from schemas.limits import load_limits
from trackforce.stages.common import PROFILE_FILE, RunInputs, load_profile, run_inputs, run_locked
from trackforce.stages.view_content import FORCE_DISPLAY_HZ, build_replay, run_folders
from viz.replay.content import ForceTrack, GnssTrack, LiveChunk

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
    runs = []
    for d in folders:  # each run read under its lock: not while an ingest --force replaces it
        with run_locked(d, lambda m, err=False: echo(m)):
            runs.append(build_replay(d, limits))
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


@dataclass(frozen=True)
class LiveSource:
    """What the live replay reads of a run folder (under the run's lock), before it streams."""

    run_id: str
    inputs: RunInputs
    params: Any
    config: EstimateConfig
    reference_chainage_m: np.ndarray  # the optical TG, in travel order
    reference_mm: np.ndarray
    gnss: Any  # the run's GNSS table (ingest.recording.Table) or None


def live_source(run_dir: Path, echo: Callable[[str], None] | None = None) -> LiveSource:
    """Read ``run_dir`` for the live replay, with the model, band and parameters
    the run was estimated with (or the defaults), under the run's lock (``echo``:
    told if it has to wait for it)."""
    from dataclasses import replace

    from estimator.models import get_model
    from trackforce.vehicle import load_vehicle

    with run_locked(run_dir, None if echo is None else lambda m, err=False: echo(m)):
        run = load_run(run_dir)
        x = run_inputs(run)
        gnss = load_gnss(run)
        profile = load_profile(run_dir) if (run_dir / PROFILE_FILE).exists() else None
    par = profile.estimate_step if profile is not None else {}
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
    ref_x = ref_v = np.zeros(0)
    if profile is not None:
        ok = np.isfinite(profile.reference_mm)
        ref_x, ref_v = profile.chainage_m[ok], profile.reference_mm[ok]
    order = np.argsort(ref_x) if x.geometry.sign > 0 else np.argsort(-ref_x)
    return LiveSource(run.run_id, x, params, config, ref_x[order], ref_v[order], gnss)


def live_estimator(src: LiveSource, lookahead: Lookahead | None) -> StreamingEstimator | LookaheadEstimator:
    """The stream ``estimate --streaming`` runs: held back by ``lookahead``
    (:class:`LookaheadEstimator`), or causal (None: :class:`StreamingEstimator`)."""
    x = src.inputs
    fs = sample_rate_hz(x.time_ns)
    if lookahead is None:
        return StreamingEstimator(src.params, x.geometry, src.config, fs)
    return LookaheadEstimator(src.params, x.geometry, src.config, fs, lookahead)


def first_estimate_s(
    est: StreamingEstimator | LookaheadEstimator, run_s: float = np.inf
) -> tuple[float, str] | None:
    """(run time [s] before the stream sends its first estimate bins, why), from
    the stream's own settings, at most ``run_s`` (the replayed run's length: a
    shorter run sends them at its end); None where it sends from its first chunk
    (the causal stream: masked while its filters settle)."""
    if not isinstance(est, LookaheadEstimator):
        return None
    la, c = est.lookahead, est.config
    first = la.block_s + la.ahead_s  # the first block and its look-ahead
    at, why = first, "the first block waits for its look-ahead"
    if c.use_lines and c.line_hz == "auto" and la.wait_lines and la.lines_s > first:
        at, why = la.lines_s, "the ~8 Hz line detector is filling"
    if run_s < at:
        return run_s, f"{why}, and the run ends first"
    return at, why


def _status(wait: tuple[float, str] | None, run_s: float) -> str:
    """The live status line before the first estimate arrives."""
    if wait is None:
        return "the filters are settling"
    at, why = wait
    return f"the estimate starts after {at:.0f} s: {why} ({max(at - run_s, 0.0):.1f} s to go)"


def live_chunks(
    src: LiveSource, est: StreamingEstimator | LookaheadEstimator, chunk_s: float
) -> Iterator[LiveChunk]:
    """The run's raw channels pushed ``chunk_s`` at a time through ``est``: what
    each chunk adds to the live replay (the last one with what :meth:`finish` gives).
    The speed is the vehicle's own (its speed channel, decimated as the forces
    are; without one, each chunk's travelled distance over its time), from the
    first chunk on; until the first estimate bins arrive each chunk carries a
    status saying when they will (:func:`first_estimate_s`)."""
    from estimator.decimate import StreamingDecimator

    x, g, gt = src.inputs, src.inputs.geometry, src.gnss
    fs = sample_rate_hz(x.time_ns)
    has_speed = x.speed_mps is not None
    dec = StreamingDecimator(6 if has_speed else 5, fs, FORCE_DISPLAY_HZ)
    t0_ns = int(x.time_ns[0])
    wait = first_estimate_s(est, (int(x.time_ns[-1]) - t0_ns) / 1e9)
    estimated, est_upto, est_ok = False, None, False  # the newest estimate bin sent so far
    force_chainage = g.chainage(x.distance_m + g.iws_offset_m)
    ref_x, ref_v = src.reference_chainage_m, src.reference_mm
    n = max(int(round(chunk_s * fs)), 1)
    sent_ref = 0
    for i in range(0, x.time_ns.size, n):
        j = min(i + n, x.time_ns.size)
        sp = None if x.speed_mps is None else x.speed_mps[i:j]
        chunk = est.push(x.time_ns[i:j], x.forces_n[:, i:j], x.distance_m[i:j], sp)
        if j == x.time_ns.size:
            chunk = cat_chunks([chunk, est.finish()])
        rows = [x.forces_n[:, i:j], x.forces_n[:, i:j].sum(axis=0, keepdims=True)]
        if x.speed_mps is not None:
            rows.append(x.speed_mps[None, i:j])
        keep, vals = dec.push(np.vstack(rows))
        k = i + keep
        vehicle = float(force_chainage[j - 1])
        if x.speed_mps is not None:
            speed_x, speed_kmh = force_chainage[k], vals[5] * 3.6
        else:  # no speed channel: the chunk's travelled distance over its time
            dt_s = (int(x.time_ns[j - 1]) - int(x.time_ns[max(i - 1, 0)])) / 1e9
            dd = float(x.distance_m[j - 1] - x.distance_m[max(i - 1, 0)])
            ok = dt_s > 0 and np.isfinite(dd)
            speed_x = np.array([vehicle] if ok else [])
            speed_kmh = np.array([dd / dt_s * 3.6] if ok else [])
        if chunk.estimate_mm.size:
            estimated, est_upto, est_ok = True, float(chunk.chainage_m[-1]), bool(chunk.valid[-1])
        upto = int(np.searchsorted(g.sign * ref_x, g.sign * vehicle, side="right"))
        gnss = None
        if gt is not None:
            gsel = (gt.time_ns >= x.time_ns[i]) & (gt.time_ns <= x.time_ns[j - 1])
            gnss = GnssTrack(
                gt.time_ns[gsel] - t0_ns,
                np.interp(gt.time_ns[gsel].astype(np.float64), x.time_ns.astype(np.float64), force_chainage),
                gt.channels["lat"].values[gsel].astype(np.float64),
                gt.channels["lon"].values[gsel].astype(np.float64),
            )
        yield LiveChunk(
            forces=ForceTrack(
                x.time_ns[k] - t0_ns,
                force_chainage[k],
                {name: vals[q] for q, name in enumerate(FORCE_CHANNELS)},
                vals[-1],
                "live",
            ),
            available_ns=int(x.time_ns[j - 1]) - t0_ns,
            vehicle_chainage_m=vehicle,
            speed_chainage_m=speed_x,
            speed_kmh=speed_kmh,
            estimate_chainage_m=chunk.chainage_m,
            estimate_mm=chunk.estimate_mm,
            valid=chunk.valid,
            reference_chainage_m=ref_x[sent_ref:upto],
            reference_mm=ref_v[sent_ref:upto],
            gnss=gnss,
            status="" if estimated else _status(wait, (int(x.time_ns[j - 1]) - t0_ns) / 1e9),
            estimate_upto_m=est_upto,
            upto_valid=est_ok,
        )
        sent_ref = max(sent_ref, upto)


def _stream_words(est: StreamingEstimator | LookaheadEstimator) -> tuple[str, str]:
    """(the live document's sentence on the stream, the closing message's) for ``est``."""
    if isinstance(est, LookaheadEstimator):
        la = est.lookahead
        doc = (
            f"the held-back stream that `estimate --streaming` runs by default ({la.summary()}; "
            "`--lookahead 0`: the causal stream): each block is the batch estimate (zero-phase, no delay) "
            "sent once the data past it are in, so the estimate appears **a few seconds behind the "
            "vehicle** (the first bins wait for the first look at the ~8 Hz lines)"
        )
        _, _, max_s, mean_s = est.waited
        return doc, f"held back: waited up to {max_s:.2f} s (mean {mean_s:.2f} s) past each bin"
    ahead_s, _, ahead_m = est.lookahead
    doc = (
        f"the causal stream (`--lookahead 0`): the estimate appears **{est.delay_m:.1f} m behind the "
        f"vehicle** (the causal band-pass's delay; measured as the run goes), up to "
        f"{est.lookahead_bound_s:.2f} s later after a short force dropout (its fill waits for the samples after it)"
    )
    return doc, (
        f"causal: {est.delay_m:.1f} m delay (up to {ahead_s:.2f} s / {ahead_m:.0f} m more after a short dropout)"
    )


def view_live(
    path: Path,
    target: Target,
    *,
    speed: float = 1.0,
    chunk_s: float = 0.5,
    lookahead_s: float | None = None,
    echo: Callable[[str], None] = print,
    stop: Callable[[], bool] | None = None,
) -> str:
    """``trackforce view RUN --live``: the raw channels fed chunk by chunk through
    the streaming estimator ``estimate --streaming`` runs (held back
    ``lookahead_s``, None: its default; 0: causal), at ``speed`` times real
    time, into a viewer."""
    from trackforce.stages.estimate import streaming_lookahead
    from viz.replay import blueprint, live, sinks

    if target.save is not None:
        raise ConfigError("--live streams to a viewer: use it with --spawn, --serve or --connect URL")
    if not speed > 0:
        raise ConfigError(f"--speed {speed!r} must be > 0 (times real time)")
    lookahead = streaming_lookahead(lookahead_s)
    folders = run_folders(path)
    if len(folders) != 1:
        raise ConfigError("--live replays one run: give a run folder", file=path)
    src = live_source(folders[0], echo)
    est = live_estimator(src, lookahead)
    config, run_id = src.config, src.run_id
    doc = (
        f"# {run_id}: live replay\n\nThe raw channels, chunk by chunk ({chunk_s:g} s), at {speed:g}x real time "
        f"through {_stream_words(est)[0]}. Each point is logged, on the `time` timeline, when it became known. "
        f"Model {config.model}, band {config.band.value}; forces {FORCE_DISPLAY_HZ:g} Hz, anti-aliased "
        "(causal low-pass). The measured level is the optical TG output of the same run.\n"
    )
    wait = first_estimate_s(est, float(src.inputs.time_ns[-1] - src.inputs.time_ns[0]) / 1e9)
    if wait is not None:
        doc += (
            f"\nThe estimate starts after **{wait[0]:.0f} s** of run ({wait[1]}); until then the "
            "forces, their sum, the speed, the measured level and the vehicle's chainage (At the cursor) "
            "are shown as they come in.\n"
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
    wall0 = time.monotonic()
    points = 0
    for c in live_chunks(src, est, chunk_s):
        live.send_chunk(rec, c)
        points += c.estimate_mm.size
        # pace: this chunk's end is due at (its run time) / speed after the start
        pause = wall0 + c.available_ns / 1e9 / speed - time.monotonic()
        if pause > 0:
            time.sleep(pause)
        if stop is not None and stop():
            break
    conn.flush()
    behind = (
        f"{est.delay_m:.1f} m behind the vehicle"
        if isinstance(est, StreamingEstimator)
        else "behind the vehicle by the look-ahead"
    )
    msg = f"live replay of {run_id}: {points} estimate points, {behind} ({_stream_words(est)[1]})"
    if target.serve:
        echo(msg)
        _wait_for_ctrl_c(echo, stop)
    conn.close()
    return msg
