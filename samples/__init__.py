"""The reference simulator of trackforce and a small bundled sample campaign.

``samples.simulate.simulate_run`` writes a synthetic TRV run;
``samples.campaign_dir()`` locates the shipped campaign (three runs, see
``samples/README.md``).
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path

from samples.simulate import SimConfig, SimResult, simulate_run

__all__ = ["SimConfig", "SimResult", "simulate_run", "campaign_dir"]


def campaign_dir() -> Path:
    """Folder of the bundled sample campaign (``campaign.toml`` + one folder per run).

    Works from a source checkout and from an installed wheel (the data is
    package data of ``samples``).

    Examples
    --------
    >>> (campaign_dir() / "campaign.toml").is_file()
    True
    """
    path = Path(str(resources.files("samples") / "campaign"))
    if not (path / "campaign.toml").is_file():
        raise FileNotFoundError(
            f"{path}: the bundled sample campaign is missing; regenerate it with python -m "
            "samples.make_campaign"
        )
    return path
