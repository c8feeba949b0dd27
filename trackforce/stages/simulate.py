"""``trackforce simulate OUT_DIR``: a synthetic TRV recording from the reference
simulator (samples/), replacing a run already there only when asked."""

from __future__ import annotations

from pathlib import Path

from samples.simulate import SimConfig, simulate_run
from schemas.errors import ConfigError


def simulate(out_dir: Path, cfg: SimConfig, *, force: bool = False) -> str:
    """Write recording.*, channels.toml, reference.csv, truth.json into ``out_dir``;
    returns what was written."""
    previous = sorted(out_dir.glob("recording.*")) + [
        out_dir / n for n in ("channels.toml", "reference.csv", "truth.json") if (out_dir / n).exists()
    ]
    if out_dir.exists() and not out_dir.is_dir():
        raise ConfigError("exists and is not a folder", file=out_dir)
    if previous and not force:
        raise ConfigError(
            f"already holds a run ({', '.join(p.name for p in previous)}); use --force to replace it",
            file=out_dir,
        )
    result = simulate_run(out_dir, cfg)
    for stale in previous:  # a run of another format must not be left beside the new one
        if stale.exists() and stale.resolve() not in {f.resolve() for f in result.files}:
            stale.unlink()
    return f"wrote {out_dir} ({result.n_samples} samples, {result.duration_s:.0f} s of recording)"
