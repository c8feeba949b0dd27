"""Regenerate the bundled sample campaign in samples/campaign/.

Three runs, like the paper's runs 1, 3 and 4 (160, 200 and 100 km/h with a
slow +/-5 km/h wobble), 2 km each, in three raw formats, German low-
interference track.  Deterministic: the same code writes the same bytes.

    python -m samples.make_campaign [OUT_DIR]
"""

from __future__ import annotations

import sys
from dataclasses import dataclass
from pathlib import Path

from samples.simulate import SimConfig, simulate_run
from schemas.atomic import atomic_dir


@dataclass(frozen=True)
class CampaignRun:
    run_id: str
    config: SimConfig
    note: str


RUNS: tuple[CampaignRun, ...] = (
    CampaignRun(
        "run160",
        SimConfig(
            speed_kmh=160.0,
            length_km=2.0,
            seed=160,
            track_seed=7,
            format="csv",
            start_chainage_m=12000.0,
        ),
        "calibration run, 160 +/- 5 km/h, CSV",
    ),
    CampaignRun(
        "run200",
        SimConfig(
            speed_kmh=200.0,
            length_km=2.0,
            seed=200,
            track_seed=7,
            format="tdms",
            start_chainage_m=12000.0,
        ),
        "validation run, 200 +/- 5 km/h, NI TDMS (GNSS in its own group)",
    ),
    CampaignRun(
        "run100",
        SimConfig(
            speed_kmh=100.0,
            length_km=2.0,
            seed=100,
            track_seed=7,
            format="mdf4",
            start_chainage_m=12000.0,
        ),
        "validation run, 100 +/- 5 km/h, ASAM MDF4 (GNSS in its own channel group)",
    ),
)


def default_dir() -> Path:
    """samples/campaign/ next to this module (the shipped location)."""
    return Path(__file__).resolve().parent / "campaign"


def campaign_toml(runs: tuple[CampaignRun, ...], raw_names: dict[str, str]) -> str:
    lines = [
        "# trackforce sample campaign, written by `python -m samples.make_campaign`.",
        "# Synthetic runs from the reference simulator (samples/README.md); paths are",
        "# relative to this file.  Each run folder also holds truth.json.",
        "# The three runs cover the same track (track_seed 7, chainage 12000-14000 m) at",
        "# three speeds; speed wobble and DAQ errors differ (seed).",
        "# `trackforce run` reads it (trackforce/campaign/manifest.py); `trackforce demo` too.",
        "",
        "# the model is self-calibrated on the first run, then every run is estimated with it",
        "[calibration]",
        f'runs = ["{runs[0].run_id}"]',
        "",
    ]
    for r in runs:
        c = r.config
        lines += [
            f"# {r.note}; seed {c.seed}, track_seed {c.track_seed}, {c.length_km:g} km, "
            f"spectrum {c.spectrum}",
            "[[run]]",
            f'id = "{r.run_id}"',
            f'raw = "{r.run_id}/{raw_names[r.run_id]}"',
            f'map = "{r.run_id}/channels.toml"',
            f'reference = "{r.run_id}/reference.csv"',
            "",
        ]
    return "\n".join(lines)


def make_campaign(out_dir: Path | None = None, runs: tuple[CampaignRun, ...] = RUNS) -> Path:
    """Write the sample campaign to ``out_dir`` (default: samples/campaign/).

    The campaign is built in a temporary sibling folder and swapped in at the
    end, so an interrupted build leaves the previous campaign intact.

    Returns
    -------
    the campaign folder

    Examples
    --------
    >>> import tempfile, pathlib
    >>> from dataclasses import replace
    >>> small = tuple(CampaignRun(r.run_id, replace(r.config, length_km=0.1), r.note) for r in RUNS)
    >>> d = make_campaign(pathlib.Path(tempfile.mkdtemp()) / "c", small)
    >>> sorted(p.name for p in d.iterdir())
    ['campaign.toml', 'run100', 'run160', 'run200']
    """
    out = Path(out_dir) if out_dir is not None else default_dir()
    out.parent.mkdir(parents=True, exist_ok=True)
    with atomic_dir(out, replace=True) as tmp:
        raw_names = {}
        for r in runs:
            res = simulate_run(tmp / r.run_id, r.config)
            raw_names[r.run_id] = res.recording.name
        (tmp / "campaign.toml").write_text(campaign_toml(runs, raw_names), encoding="utf-8")
    return out


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    out = make_campaign(Path(args[0]) if args else None)
    total = sum(p.stat().st_size for p in out.rglob("*") if p.is_file())
    print(f"wrote {out} ({total / 1e6:.1f} MB)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
