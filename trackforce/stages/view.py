"""``trackforce view RUN_DIR``: replay measured vs estimated profiles in Rerun, keyed by chainage."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from schemas.errors import ConfigError
from trackforce.stages.common import load_profile, writable_file


def view_series(run_dir: Path) -> tuple[np.ndarray, dict[str, np.ndarray], str]:
    """(chainage, entity path -> values, band) of an estimated run, for the replay."""
    p = load_profile(run_dir)
    series = {"profile/estimated": p.estimate_mm, "speed_kmh": p.speed_mps * 3.6}
    if np.isfinite(p.reference_mm).any():
        series = {"profile/measured": p.reference_mm, **series, "residual": p.residual_mm}
    return p.chainage_m, series, p.estimate_step.get("band", "D1")


def view_run(run_dir: Path, save: Path | None = None, mode: str | None = None) -> str:
    """Write the replay to ``save`` (an .rrd file) or send it live (``mode``:
    "spawn" a viewer or "serve" it over gRPC); returns what was done."""
    from viz import rerun_replay

    if save is not None:
        writable_file(save, "--save")
        if save.suffix != ".rrd":
            raise ConfigError("--save writes a Rerun recording: give a name ending in .rrd", file=save)
    chainage_m, series, band = view_series(run_dir)
    run_id = run_dir.name
    if save is not None:
        rerun_replay.save_rrd(save, run_id, chainage_m, series, band)
        return f"wrote {save}"
    return rerun_replay.stream_live(run_id, chainage_m, series, how=mode or "spawn", band=band)
