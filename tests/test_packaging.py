"""A wheel built from the repository works outside it: the schemas and the
bundled sample campaign travel inside."""

from __future__ import annotations

import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_wheel_carries_its_data_and_runs_outside_the_repo(tmp_path: Path) -> None:
    # build from a copy: setuptools writes build/ and *.egg-info beside the sources
    src = tmp_path / "src"
    shutil.copytree(
        ROOT,
        src,
        ignore=shutil.ignore_patterns(
            ".venv", ".git", "build", "*.egg-info", "demo-output", "__pycache__", ".*_cache"
        ),
    )
    wheels = tmp_path / "wheels"
    subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "--quiet", "--no-deps", "-w", str(wheels), str(src)],
        check=True,
        capture_output=True,
    )
    (wheel,) = wheels.glob("trackforce-*.whl")
    names = set(zipfile.ZipFile(wheel).namelist())
    assert "samples/campaign/campaign.toml" in names
    assert any(n.startswith("schemas/mcap/") and n.endswith(".proto") for n in names)
    assert "schemas/config/track_limits.toml" in names
    for package in ("trackforce", "ingest", "estimator", "viz", "schemas", "samples"):
        assert f"{package}/__init__.py" in names

    site = tmp_path / "site"
    subprocess.run(
        [sys.executable, "-m", "pip", "install", "--quiet", "--no-deps", "--target", str(site), str(wheel)],
        check=True,
        capture_output=True,
    )
    # run from an empty folder with the unpacked wheel first on the path: nothing comes from the repo
    code = (
        "import samples, trackforce.cli, schemas.mcap_schemas as m; "
        "p = samples.campaign_dir(); "
        f"assert str(p).startswith({str(site)!r}), p; "
        "assert (p / 'campaign.toml').is_file(); "
        "from schemas.limits import load_limits, default_limits_path; "
        f"assert str(default_limits_path()).startswith({str(site)!r}); "
        "assert load_limits().example; print('ok')"
    )
    res = subprocess.run(
        [sys.executable, "-c", code],
        cwd=tmp_path,
        env={"PYTHONPATH": str(site), "PATH": "/usr/bin:/bin"},
        capture_output=True,
        text=True,
    )
    assert res.returncode == 0 and "ok" in res.stdout, res.stderr
