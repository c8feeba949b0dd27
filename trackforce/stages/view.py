"""``trackforce view``: a run (or every estimated run of a campaign) as a
Rerun replay along the line, or a run as a plottable MCAP for Foxglove.

The stage reads the run folder, asks the estimator for what is derived
(display decimation of the forces, sections, defects, spectra; the
streaming estimate for ``--live``), and hands plain arrays to ``viz``,
which only draws them.
"""

from __future__ import annotations

import json
import signal
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from estimator.analysis import welch_spectra
from estimator.bands import parse_band
from estimator.decimate import decimate_for_display
from estimator.defects import detect_defects
from estimator.inputs import sample_rate_hz
from estimator.profile import EstimateConfig
from estimator.sections import compute_sections
from ingest.channel_map import FORCE_CHANNELS
from ingest.run_reader import RunData, load_gnss, load_run
from schemas.errors import ConfigError, InputFileError, ParameterError
from schemas.limits import TrackLimits, load_limits
from trackforce.stages.common import METRICS_FILE, PROFILE_FILE, ProfileTable, load_profile, run_inputs
from viz.replay.content import (
    DefectList,
    ForceTrack,
    GnssTrack,
    MaskSpan,
    ProfileSeries,
    ReplayRun,
    SectionFigures,
    SpectraBars,
)

FORCE_DISPLAY_HZ = 100.0  # forces are shown at this rate (anti-aliased)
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

    def __post_init__(self) -> None:
        if sum([self.save is not None, self.spawn, self.serve, self.connect is not None]) != 1:
            raise ConfigError("choose exactly one of --save FILE, --spawn, --serve, --connect URL")


# --------------------------------------------------------------------------- reading a run


def run_folders(path: Path) -> list[Path]:
    """``path`` itself if it is a run folder, else every estimated run of the campaign ``path``."""
    if (path / "run.json").exists():
        return [path]
    runs = path / "runs"
    if not runs.is_dir():
        raise InputFileError("neither a run folder (no run.json) nor a campaign (no runs/)", file=path)
    found = sorted(d for d in runs.iterdir() if (d / "run.json").exists() and (d / PROFILE_FILE).exists())
    if not found:
        raise InputFileError("no estimated run in this campaign: run `trackforce estimate` first", file=runs)
    return found


def _mask_spans(p: ProfileTable, min_speed_mps: float, dropout_chainage_m: np.ndarray) -> list[MaskSpan]:
    """The masked stretches of the profile, each with the reason the data give for it."""
    bad = ~(p.valid & np.isfinite(p.estimate_mm))
    edges = np.flatnonzero(np.diff(np.concatenate([[0], bad.astype(np.int8), [0]])))
    drops = np.sort(dropout_chainage_m)
    spans = []
    n = p.chainage_m.size
    for a, b in zip(edges[::2], edges[1::2], strict=True):
        lo, hi = float(p.chainage_m[a]), float(p.chainage_m[b - 1])
        speed = p.speed_mps[a:b]
        if np.isfinite(speed).any() and np.nanmedian(speed) < min_speed_mps:
            reason = f"low speed or standstill (below {min_speed_mps * 3.6:.0f} km/h)"
        elif np.searchsorted(drops, hi, side="right") > np.searchsorted(drops, lo - 5.0, side="left"):
            reason = "force dropout (and the model settling after it)"
        elif a == 0 or b == n:
            reason = "start or end of the run (filters settling)"
        else:
            reason = "no valid estimate (gap or settling)"
        spans.append(MaskSpan(lo, hi, reason))
    return spans


def _limits_note(limits: TrackLimits) -> str:
    return "EXAMPLE limit values, not a standard" if limits.example else f"limits: {limits.source}"


def _document(
    run: RunData, p: ProfileTable, par: dict[str, Any], metrics: dict[str, Any] | None, notes: list[str]
) -> str:
    info = run.meta.get("run", {})
    lines = [f"# {run.run_id}", ""]
    for key in ("line", "track", "direction", "date", "vehicle", "start_chainage_m", "iws_offset_m", "notes"):
        if info.get(key) not in (None, ""):
            lines.append(f"- **{key.replace('_', ' ')}**: {info[key]}")
    lines += ["", "## Estimate", ""]
    for key in ("model", "band", "streaming", "delay_m", "step_m", "line_hz", "params_file"):
        if par.get(key) not in (None, ""):
            lines.append(f"- **{key.replace('_', ' ')}**: {par[key]}")
    if metrics:
        lines += ["", "## Metrics (`metrics.json`)", "", "| figure | value |", "|---|---|"]
        for key in (
            "r",
            "r2",
            "rmse_mm",
            "mean_abs_residual_mm",
            "lag_m",
            "masked_share",
            "speed_kmh_mean",
            "length_m",
        ):
            v = metrics.get(key)
            if v is not None:
                lines.append(f"| {key} | {v:.4g} |" if isinstance(v, float) else f"| {key} | {v} |")
    else:
        lines += ["", "_no metrics.json: run `trackforce report` for the error figures_"]
    if notes:
        lines += ["", "## Notes", ""] + [f"- {n}" for n in notes]
    lines += ["", "## Provenance", ""]
    for s in p.provenance:
        extra = ", ".join(
            f"{x['name']} (sha256 {x['sha256'][:12]}…)" for x in s.get("sources", []) if "sha256" in x
        )
        lines.append(
            f"- **{s.get('step')}** trackforce {s.get('trackforce_version', '?')}"
            + (f": {extra}" if extra else "")
        )
    return "\n".join(lines) + "\n"


def build_replay(run_dir: Path, limits: TrackLimits) -> ReplayRun:
    """Everything one run's replay shows, from its folder and the estimator."""
    p = load_profile(run_dir)
    run = load_run(run_dir)
    par = p.estimate_step
    band = parse_band(par.get("band", "D1"))
    step_m = float(par.get("step_m", 0.25))
    has_ref = bool(np.isfinite(p.reference_mm).any())
    notes: list[str] = []

    x = run_inputs(run)
    g = x.geometry
    force_chainage = g.chainage(x.distance_m + g.iws_offset_m)  # the bogie, ahead of the TG point
    fs = sample_rate_hz(x.time_ns)
    forces = np.vstack([x.forces_n, x.forces_n.sum(axis=0, keepdims=True)])
    dec = decimate_for_display(forces, fs, FORCE_DISPLAY_HZ)
    force_note = dec.describe()
    notes.append(f"forces: {force_note}")
    ft = ForceTrack(
        time_ns=x.time_ns[dec.index] - x.time_ns[0],
        chainage_m=force_chainage[dec.index],
        forces_n={name: dec.values[i] for i, name in enumerate(FORCE_CHANNELS)},
        sum_n=dec.values[-1],
        note=f"{dec.rate_hz:g} Hz" if dec.cutoff_hz is None else f"{dec.rate_hz:g} Hz, anti-aliased",
    )
    dropouts = force_chainage[~np.isfinite(x.forces_n).all(axis=0)]
    mask = _mask_spans(p, float(par.get("min_speed_mps", EstimateConfig().min_speed_mps)), dropouts)

    gnss = None
    gt = load_gnss(run)
    if gt is not None:
        # a fix's chainage: the force clock's odometry at the fix's time (ingest put the
        # fixes on the force clock); a fix outside the forces' span has no chainage
        on = (gt.time_ns >= x.time_ns[0]) & (gt.time_ns <= x.time_ns[-1])
        ch = np.interp(gt.time_ns[on].astype(np.float64), x.time_ns.astype(np.float64), force_chainage)
        gnss = GnssTrack(
            gt.time_ns[on] - x.time_ns[0],
            ch,
            gt.channels["lat"].values[on].astype(np.float64),
            gt.channels["lon"].values[on].astype(np.float64),
        )

    line = run.meta.get("run", {}).get("line")
    line_speed = limits.line_speed_kmh(line)
    sec = compute_sections(
        p.chainage_m,
        p.estimate_mm,
        p.valid,
        p.speed_mps,
        limits,
        reference_mm=p.reference_mm if has_ref else None,
        band=band.value,
        line_speed_kmh=line_speed,
    )
    sections = SectionFigures(
        sec.chainage_start_m,
        sec.chainage_end_m,
        sec.estimate.sd_mm,
        None if sec.reference is None else sec.reference.sd_mm,
        list(sec.quality_class),
        sec.section_length_m,
    )
    d = detect_defects(
        p.chainage_m, p.estimate_mm, p.valid, p.speed_mps, limits, band=band.value, line_speed_kmh=line_speed
    )
    defects = DefectList(
        d.chainage_m, d.peak_mm, d.amplitude_mm, [s.value for s in d.severity], _limits_note(limits)
    )
    notes.append(f"sections and defects: {_limits_note(limits)} ({limits.file or 'built-in example table'})")

    est = np.where(p.valid, p.estimate_mm, np.nan)
    spectra = None
    try:  # the report's Welch spectra (estimator.analysis), within the band and an octave either side
        w = welch_spectra(p.reference_mm if has_ref else est, est, step_m)
        lo, hi = band.wavelengths_m[0] / 2, band.wavelengths_m[1] * 2
        sel = (w.wavelength_m >= lo) & (w.wavelength_m <= hi)
        wl = w.wavelength_m[sel]
        width = np.abs(np.gradient(wl)) if wl.size > 1 else np.ones(wl.size)
        spectra = SpectraBars(wl, width, w.reference_psd[sel] if has_ref else None, w.estimate_psd[sel])
        notes.append(f"spectra: Welch PSD [mm² m], {w.segments} segments of {w.segment_m:g} m")
    except ParameterError as exc:  # too short a valid stretch for one segment
        notes.append(f"no spectra: {exc.problem}")

    metrics = None
    if (run_dir / METRICS_FILE).exists():
        metrics = json.loads((run_dir / METRICS_FILE).read_text())
    return ReplayRun(
        run_id=run.run_id,
        band=band.value,
        profile=ProfileSeries(
            chainage_m=p.chainage_m,
            estimate_mm=est,
            valid=p.valid,
            speed_kmh=p.speed_mps * 3.6,
            time_ns=p.time_ns - x.time_ns[0],
            reference_mm=p.reference_mm if has_ref else None,
            residual_mm=p.residual_mm if has_ref else None,
        ),
        mask=mask,
        forces=ft,
        gnss=gnss,
        sections=sections,
        defects=defects,
        spectra=spectra,
        document_md=_document(run, p, par, metrics, notes),
        clock_origin_ns=int(x.time_ns[0]),
    )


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
        if target.save.suffix == ".mcap":
            from viz import foxglove_mcap

            if len(runs) != 1:
                raise ConfigError(
                    "a plottable MCAP holds one run: give a run folder, not a campaign", file=path
                )
            counts = foxglove_mcap.write_profile_mcap(target.save, runs[0])
            return f"wrote {target.save} ({', '.join(f'{t}: {n}' for t, n in counts.items())} messages)"
        with sinks.rrd_file(target.save, ids, bp) as streams:
            for r in runs:
                send.send_run(streams[r.run_id], r)
        return f"wrote {target.save} ({len(runs)} recording{'s' if len(runs) > 1 else ''})"
    if target.spawn:
        live = sinks.spawn(ids, bp)
    elif target.serve:
        live = sinks.serve(ids, bp, grpc_port=target.grpc_port, web_port=target.web_port)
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
        conn = sinks.serve([run_id], bp, grpc_port=target.grpc_port, web_port=target.web_port)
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
