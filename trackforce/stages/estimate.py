"""``trackforce estimate RUN_DIR``: the longitudinal level of a run -> RUN_DIR/profile.parquet."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import replace
from pathlib import Path

import pyarrow.parquet as pq

from estimator.bands import parse_band
from estimator.batch import batch_inputs, estimate_prepared
from estimator.inputs import sample_rate_hz
from estimator.lines import LineHandling
from estimator.lookahead import Lookahead, LookaheadEstimator
from estimator.models import VehicleParams
from estimator.profile import EstimateConfig, Profile, line_settings
from estimator.reference import filter_reference, reference_level
from estimator.streaming import StreamingEstimator
from ingest.parquet_io import write_parquet
from ingest.provenance import step
from ingest.run_reader import RunData
from schemas.errors import ConfigError, ParameterError
from schemas.tables import META_PROVENANCE, read_json_meta, schema_metadata
from trackforce.stages.common import PROFILE_FILE, RunInputs, load_inputs
from trackforce.vehicle import (
    calibrated_on,
    load_calibrated_speeds,
    load_calibration_warnings,
    load_equalizer,
    load_vehicle,
)

#: ``estimate --streaming`` holds each bin back by this much unless told (``--lookahead``;
#: 0: the causal stream); chosen by the worst case over the dev seeds (docs/estimator.md
#: "Held-back streaming")
STREAMING_LOOKAHEAD_S = 2.0


def streaming_lookahead(seconds: float | None) -> Lookahead | None:
    """The look-ahead of ``estimate --streaming --lookahead SECONDS`` (None: the
    default, ``STREAMING_LOOKAHEAD_S``); None for 0 (the causal stream)."""
    s = STREAMING_LOOKAHEAD_S if seconds is None else float(seconds)
    if not (s >= 0 and s < float("inf")):
        raise ConfigError(f"--lookahead {seconds!r} s must be >= 0")
    return None if s == 0 else Lookahead(ahead_s=s)


def compute_profile(
    run_dir: Path,
    params: VehicleParams,
    config: EstimateConfig,
    *,
    chunk_s: float | None = None,
    lookahead: Lookahead | None = None,
) -> tuple[RunData, Profile, str]:
    """A run folder's profile (the run without its channel arrays, the
    profile, its odometry source); ``chunk_s`` streams it in chunks of that
    many seconds (causal; with ``lookahead``: held back by it, the batch's
    zero-phase chain inside a window).  The batch estimate drops the recording's arrays
    once the model's inputs are prepared (memory: ~0.4 GB on a 2 h run at
    1 kHz)."""
    run, x = load_inputs(run_dir)
    if config.wheel_circumference_m is None and x.circumference_m is not None:
        config = replace(config, wheel_circumference_m=x.circumference_m)
    odometry, geometry = x.odometry, x.geometry
    try:
        if chunk_s is None:
            prepared = batch_inputs(
                x.time_ns, x.forces_n, x.distance_m, x.speed_mps, params, config, overwrite_input=True
            )
            del x  # its forces and distance were the preparation's working space
            profile = estimate_prepared(prepared, params, geometry, config)
        else:
            profile = stream_profile(x, params, config, chunk_s, lookahead)
    except ParameterError as exc:
        raise ParameterError(exc.problem, file=run_dir) from None
    return run, profile, odometry


def stream_profile(
    x: RunInputs,
    params: VehicleParams,
    config: EstimateConfig,
    chunk_s: float,
    lookahead: Lookahead | None = None,
) -> Profile:
    """Feed the run to a :class:`StreamingEstimator` (``lookahead`` given: a
    :class:`LookaheadEstimator`) chunk by chunk, as on board."""
    if not chunk_s > 0:
        raise ConfigError(f"chunk length {chunk_s!r} s must be > 0")
    fs = sample_rate_hz(x.time_ns)
    # line_hz "auto": the streaming estimator tracks the ~8 Hz line itself, all along the run
    st: StreamingEstimator | LookaheadEstimator = (
        StreamingEstimator(params, x.geometry, config, fs)
        if lookahead is None
        else LookaheadEstimator(params, x.geometry, config, fs, lookahead)
    )
    n = max(int(round(chunk_s * fs)), 1)
    chunks = [
        st.push(
            x.time_ns[i : i + n],
            x.forces_n[:, i : i + n],
            x.distance_m[i : i + n],
            None if x.speed_mps is None else x.speed_mps[i : i + n],
        )
        for i in range(0, x.time_ns.size, n)
    ]
    chunks.append(st.finish())
    return st.assemble(chunks)


def speed_range_warning(cal_kmh: tuple[float, float], outside: tuple[float, float]) -> str | None:
    """The note for a run that leaves the speeds its calibration fitted D1 at
    (``outside``: the assessed shares below and above them); None when it stays inside."""
    below, above = outside
    if below <= 0 and above <= 0:
        return None
    lo, hi = cal_kmh
    where = " and ".join(
        w
        for w, share in (
            (f"{below:.1%} below {lo:.0f} km/h", below),
            (f"{above:.1%} above {hi:.0f} km/h", above),
        )
        if share > 0
    )
    return (
        f"{where} of the assessed profile: outside the {lo:.0f}-{hi:.0f} km/h the calibration fitted D1 at, "
        'the parameters are extrapolated there (docs/accuracy.md "Speeds and calibration speeds"); '
        "calibrate on a run at that speed too"
    )


def estimate_run(
    run_dir: Path,
    params_path: Path | None = None,
    model: str | None = None,
    band: str = "D1",
    *,
    streaming: bool = False,
    chunk_s: float = 1.0,
    lookahead: Lookahead | None = None,
    notches: bool | None = None,
    lines: bool | None = None,
    line_handling: LineHandling | None = None,
    equalizer: bool = True,
    echo: Callable[[str], None] | None = None,
) -> Path:
    """Estimate the profile of one run -> ``RUN_DIR/profile.parquet``.

    streaming: the causal on-board computation, fed in chunks of ``chunk_s``
    seconds; its known delay is in the provenance and in metrics.json.
    lookahead: with ``streaming``, hold each block back by it and apply the
    batch's zero-phase chain (:class:`estimator.lookahead.LookaheadEstimator`;
    None: causal).
    notches, lines, line_handling: the line removals (:class:`EstimateConfig`;
    None: the model's defaults).
    equalizer: apply the output correction of ``params_path`` if it has one
    (batch: zero-phase; streaming: its causal part).
    echo: where the warning goes when the run leaves the speeds ``params_path``'s
    calibration fitted D1 at (:func:`speed_range_warning`; it is in the provenance too).
    """
    model_name, params = load_vehicle(params_path, model)
    eq = load_equalizer(params_path) if equalizer else None
    eq_note = None
    if not equalizer and load_equalizer(params_path) is not None:
        eq_note = "the file's equalizer was turned off (--no-equalizer)"
    config = EstimateConfig(
        model=model_name,
        band=parse_band(band),
        notches=notches,
        equalizer=eq,
        **line_settings(lines, line_handling),
    )
    run, profile, odo_source = compute_profile(
        run_dir, params, config, chunk_s=chunk_s if streaming else None, lookahead=lookahead
    )
    cal_kmh = load_calibrated_speeds(params_path)
    outside = None if cal_kmh is None else profile.outside_speeds(*cal_kmh)
    warning = None if cal_kmh is None or outside is None else speed_range_warning(cal_kmh, outside)
    if warning is not None:
        profile.notes.append(warning)
        if echo is not None:
            echo(f"warning: {warning}")
    reference_mm = None
    if run.reference is not None:
        reference_mm = filter_reference(
            run.reference.chainage_m,
            reference_level(run.reference.left_mm, run.reference.right_mm),
            profile.chainage_m,
            config.band,
            config.step_m,
            zero_phase=not streaming or lookahead is not None,
            direction=run.channel_map.run.direction,
        )
    prov = (read_json_meta(pq.read_schema(run_dir / "recording.parquet"), META_PROVENANCE) or []) + [
        step(
            "estimate",
            **(profile.config.to_dict() | {"line_hz": profile.line_hz}),
            params=params.to_dict(),
            odometry=odo_source,
            params_file=str(params_path.resolve()) if params_path else None,
            # decided here, where both folders are at hand: the report's in-sample mark
            # holds after the campaign (or the VEHICLE.toml) moves
            calibration_run=params_path is not None and calibrated_on(params_path, run_dir),
            streaming=streaming,
            chunk_s=chunk_s if streaming else None,
            lookahead=None if not streaming or lookahead is None else lookahead.__dict__,
            delay_m=profile.delay_m,
            masked_share=profile.masked_share,
            calibrated_kmh=None if cal_kmh is None else list(cal_kmh),
            outside_calibration_share=None if outside is None else sum(outside),
            calibration_warnings=load_calibration_warnings(params_path),
            speed_range_warning=warning,  # also in notes; alone here for the report and the export
            notes=profile.notes + ([eq_note] if eq_note else []),
        )
    ]
    meta = schema_metadata(
        table="profile", run=run.meta.get("run", {}) | {"run_id": run.run_id}, provenance=prov
    )
    table = profile.to_arrow(reference_mm, meta)
    out = run_dir / PROFILE_FILE
    write_parquet(table, out)
    return out
