"""The speeds a calibration speaks for: VEHICLE.toml records the range the fit
covered D1 at, and ``estimate`` warns (and records the share) where a run
leaves it, without changing the estimate (docs/accuracy.md "Speeds and
calibration speeds")."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
from conftest import ingested_run
from typer.testing import CliRunner

from estimator.calibration import TRANSFER_KMH, CalibrationResult
from estimator.models import default_params
from estimator.profile import EstimateConfig, Profile
from samples.simulate import SimConfig
from schemas.errors import ConfigError, ParameterError
from trackforce.cli import app
from trackforce.vehicle import calibrated_speeds_kmh, load_calibrated_speeds, vehicle_toml

runner = CliRunner()


def _result(run_kmh: tuple[float, ...], transfer: tuple[float, float] | None) -> CalibrationResult:
    """A calibration result as calibrate returns it (the default parameters; only its speeds matter here)."""
    return CalibrationResult(
        model="coach10",
        params=default_params("coach10"),
        fitted=(),
        r_start=0.8,
        r_fit=0.99,
        rmse_start_mm=0.8,
        rmse_fit_mm=0.1,
        lag_m=0.0,
        n_residuals=1000,
        n_effective=100.0,
        evaluations=10,
        elapsed_s=1.0,
        success=True,
        message="",
        run_speeds_kmh=run_kmh,
        transfer_kmh=transfer,
    )


def test_outside_speeds_counts_only_the_assessed_profile() -> None:
    v_kmh = np.array([30.0, 45.0, 100.0, 230.0, 240.0, 250.0])
    valid = np.array([False, True, True, True, True, False])
    p = Profile(np.arange(6.0), np.arange(6), v_kmh / 3.6, valid, np.zeros(6), EstimateConfig(), {})
    below, above = p.outside_speeds(50.0, 220.0)
    assert below == pytest.approx(1 / 4) and above == pytest.approx(2 / 4)
    assert p.outside_speeds(0.0, 300.0) == (0.0, 0.0)
    with pytest.raises(ParameterError, match="lo <= hi"):
        p.outside_speeds(220.0, 50.0)


def test_vehicle_toml_records_the_speeds_the_fit_covered(tmp_path: Path) -> None:
    # the fit's range, widened to the run's own speed where that lies outside it
    assert calibrated_speeds_kmh(_result((160.0,), TRANSFER_KMH)) == TRANSFER_KMH
    assert calibrated_speeds_kmh(_result((240.0,), (50.0, 220.0))) == (50.0, 240.0)
    # fitted in the run's own band only: it speaks for the run's own speed
    assert calibrated_speeds_kmh(_result((118.0, 161.0), None)) == (118.0, 161.0)
    path = tmp_path / "v.toml"
    path.write_text(vehicle_toml(_result((160.0,), TRANSFER_KMH), tmp_path / "run"))
    assert load_calibrated_speeds(path) == TRANSFER_KMH
    assert load_calibrated_speeds(None) is None


@pytest.mark.parametrize(
    ("value", "words"),
    [("[50.0]", "two numbers"), ('["a", "b"]', "two numbers"), ("[220.0, 50.0]", "lo <= hi")],
)
def test_bad_calibrated_speeds_name_the_file(tmp_path: Path, value: str, words: str) -> None:
    path = tmp_path / "v.toml"
    path.write_text(f'model = "coach10"\n[params]\nm_w = 1500.0\n[calibration]\nspeeds_kmh = {value}\n')
    with pytest.raises(ConfigError, match=words) as exc:
        load_calibrated_speeds(path)
    assert "v.toml" in str(exc.value)


@pytest.fixture(scope="module")
def run250(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return ingested_run(tmp_path_factory, SimConfig(speed_kmh=250.0, length_km=1.0, seed=31), "v250")


def _estimate(run: Path, params: Path) -> tuple[str, dict, np.ndarray]:
    res = runner.invoke(app, ["estimate", str(run), "--params", str(params)])
    assert res.exit_code == 0, res.output
    assert runner.invoke(app, ["report", str(run), "--no-figures"]).exit_code == 0
    est = np.asarray(pq.read_table(run / "profile.parquet").column("estimate_mm"), dtype=float)
    return res.output, json.loads((run / "metrics.json").read_text()), est


def test_estimate_warns_above_the_calibrated_speeds_and_keeps_the_estimate(
    run250: Path, tmp_path: Path
) -> None:
    text = vehicle_toml(_result((160.0,), TRANSFER_KMH), tmp_path / "cal")
    fitted = tmp_path / "fitted.toml"
    fitted.write_text(text)
    out, m, est = _estimate(run250, fitted)
    hi = TRANSFER_KMH[1]
    assert f"warning: 100.0% above {hi:.0f} km/h of the assessed profile" in out, out
    assert "calibrate on a run at that speed too" in out
    assert m["outside_calibration_share"] == pytest.approx(1.0)
    notes = json.loads(pq.read_schema(run250 / "profile.parquet").metadata[b"trackforce.provenance"])[-1]
    assert any(f"above {hi:.0f} km/h" in n for n in notes["parameters"]["notes"])
    assert notes["parameters"]["calibrated_kmh"] == list(TRANSFER_KMH)
    # a calibration that covered the run's speed: no warning, share 0
    wide = tmp_path / "wide.toml"
    wide.write_text(vehicle_toml(_result((160.0,), (50.0, 270.0)), tmp_path / "cal"))
    out_w, m_w, est_w = _estimate(run250, wide)
    assert "warning" not in out_w and m_w["outside_calibration_share"] == 0.0
    # a file that does not say (hand-written, older calibrate): nothing known, nothing said
    plain = tmp_path / "plain.toml"
    plain.write_text("\n".join(x for x in text.splitlines() if not x.startswith("speeds_kmh")))
    out_p, m_p, est_p = _estimate(run250, plain)
    assert "warning" not in out_p and m_p["outside_calibration_share"] is None
    # the warning is a warning: the estimate is the same
    np.testing.assert_array_equal(est, est_p)
    np.testing.assert_array_equal(est, est_w)
