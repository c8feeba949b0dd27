"""`trackforce export` and `trackforce compare`: the dataset as DuckDB and Polars
read it, its schemas, re-export, an export killed half-way, a decreasing run,
and two campaigns a year apart."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import duckdb
import numpy as np
import polars as pl
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from conftest import assert_cli_refuses
from typer.testing import CliRunner

from samples.simulate import SimConfig, simulate_run
from schemas.dataset import DATASET_VERSION, META_DATASET_VERSION, TABLES, table_schema
from trackforce.cli import app
from trackforce.stages.calibrate import calibrate_run
from trackforce.vehicle import write_vehicle

runner = CliRunner()
TRACK = SimConfig(
    length_km=1.2, track_seed=5
)  # the track of every run here; one drawn defect: 5.64 mm, both rails, ~12620 m


def make_campaign(
    factory: pytest.TempPathFactory,
    name: str,
    runs: dict[str, SimConfig],
    params: Path | None,
    estimate: bool = True,
) -> Path:
    """Simulate, ingest and estimate (with ``params``; ``estimate`` False: not estimated) each
    run into one campaign folder named ``name``."""
    camp = factory.mktemp("camps") / name
    for run_id, cfg in runs.items():
        raw = factory.mktemp(f"raw_{name}_{run_id}")
        simulate_run(raw, cfg)
        res = runner.invoke(
            app,
            ["ingest", str(raw / "recording.csv"), "--map", str(raw / "channels.toml"), "--out", str(camp)]
            + ["--run-id", run_id, "--quiet"],
        )
        assert res.exit_code == 0, res.output
        if estimate:
            res = runner.invoke(
                app, ["estimate", str(camp / "runs" / run_id)] + (["--params", str(params)] if params else [])
            )
            assert res.exit_code == 0, res.output
        (camp / "runs" / run_id / "truth.json").write_text((raw / "truth.json").read_text())
    return camp


@pytest.fixture(scope="module")
def vehicle(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The default model calibrated on a 160 km/h run of another track, as ``trackforce
    calibrate`` writes it but with the single fit from the defaults: the export, not the
    fit's mode, is the subject here (the multi-start: tests/test_calibration*.py)."""
    cal = make_campaign(
        tmp_path_factory, "cal", {"cal": SimConfig(speed_kmh=160, seed=9, length_km=1.5)}, None, False
    )
    out = tmp_path_factory.mktemp("vehicle") / "VEHICLE.toml"
    run = cal / "runs" / "cal"
    return write_vehicle(calibrate_run(run, multi_start=False), [run], out)


@pytest.fixture(scope="module")
def camp_a(tmp_path_factory: pytest.TempPathFactory, vehicle: Path) -> Path:
    return make_campaign(
        tmp_path_factory,
        "y2026",
        {
            "v160": replace(TRACK, speed_kmh=160, seed=1),
            "v100": replace(TRACK, speed_kmh=100, seed=2),
        },
        vehicle,
    )


@pytest.fixture(scope="module")
def camp_b(tmp_path_factory: pytest.TempPathFactory, vehicle: Path) -> Path:
    """The same track a year later: the defect 3 mm deeper, and a new 6 mm dip at ~12904 m."""
    return make_campaign(
        tmp_path_factory,
        "y2027",
        {
            "v160b": replace(
                TRACK,
                speed_kmh=160,
                seed=3,
                date="2027-05-12",
                grow_defects=((0, 3.0),),
                add_defects=((900.0, 6.0, 8.0),),
            )
        },
        vehicle,
    )


@pytest.fixture(scope="module")
def camp_dec(tmp_path_factory: pytest.TempPathFactory, vehicle: Path) -> Path:
    return make_campaign(
        tmp_path_factory,
        "dec",
        {
            "down": SimConfig(
                speed_kmh=160,
                seed=4,
                direction="decreasing",
                start_chainage_m=13300.0,
                track="2",
                length_km=1.2,
                track_seed=6,
                n_defects=2,
            )
        },
        vehicle,
    )


@pytest.fixture(scope="module")
def dataset(camp_a: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("ds") / "dataset"
    res = runner.invoke(app, ["export", str(camp_a), "--out", str(out)])
    assert res.exit_code == 0, res.output
    assert "EXAMPLE limit table" in res.output
    return out


def glob(ds: Path, table: str) -> str:
    return f"{ds}/{table}/**/*.parquet"


def sql(query: str) -> list[tuple]:
    return duckdb.connect().sql(query).fetchall()


# --------------------------------------------------------------------------- layout and schemas


def test_layout_is_hive_partitioned_by_line_track_date_with_one_file_per_campaign(dataset: Path) -> None:
    for table in TABLES:
        files = sorted((dataset / table).rglob("*.parquet"))
        rel = [f.relative_to(dataset / table).as_posix() for f in files]
        assert rel == ["line=SYN-1 synthetic mixed line/track=1/date=2026-05-12/y2026.parquet"], rel
    manifest = json.loads((dataset / "dataset.json").read_text())
    assert manifest["format"] == "trackforce.dataset" and manifest["dataset_version"] == DATASET_VERSION
    assert manifest["campaigns"]["y2026"]["runs"] == ["v100", "v160"]
    assert manifest["campaigns"]["y2026"]["limits"]["example"] is True


def test_every_file_matches_its_versioned_schema_with_units(dataset: Path) -> None:
    for table in TABLES:
        for f in (dataset / table).rglob("*.parquet"):
            schema = pq.read_schema(f)
            expect = table_schema(table)
            assert schema.remove_metadata() == expect.remove_metadata(), table
            for got, want in zip(schema, expect, strict=True):
                assert got.metadata == want.metadata, (table, got.name)  # the unit travels
            assert schema.metadata[META_DATASET_VERSION] == DATASET_VERSION.encode()
            assert schema.metadata[b"trackforce.campaign"] == b"y2026"


def test_no_nan_anywhere_masked_values_are_null(dataset: Path) -> None:
    for table in TABLES:
        t = pq.read_table(next((dataset / table).rglob("*.parquet")))
        for name in t.column_names:
            col = t.column(name)
            if pa.types.is_floating(col.type):
                v = col.to_numpy(zero_copy_only=False)
                ok = ~np.asarray(col.is_null())
                assert not np.isnan(v[ok]).any(), (table, name)
    (n_masked,) = sql(
        f"select count(*) from read_parquet('{glob(dataset, 'profiles')}') where not valid and estimate_mm is null"
    )[0]
    (n_invalid,) = sql(f"select count(*) from read_parquet('{glob(dataset, 'profiles')}') where not valid")[0]
    assert n_invalid > 0 and n_masked == n_invalid


# --------------------------------------------------------------------------- not assessed


def _drop_forces(run_dir: Path, windows_s: list[tuple[float, float]]) -> None:
    """Blank every force channel of the run's recording over ``windows_s`` (seconds from its
    start): a telemetry dropout, as the DAQ writes it (NaN)."""
    path = run_dir / "recording.parquet"
    t = pq.read_table(path)
    sec = (t.column("time_ns").to_numpy() - t.column("time_ns")[0].as_py()) / 1e9
    out = np.zeros(sec.size, bool)
    for lo, hi in windows_s:
        out |= (sec >= lo) & (sec < hi)
    cols = []
    for f in t.schema:
        col = t.column(f.name)
        if f.name.startswith("Q_"):
            col = pa.array(np.where(out, np.nan, col.to_numpy()), f.type)
        cols.append(col)
    pq.write_table(pa.Table.from_arrays(cols, schema=t.schema), path, compression="zstd")


@pytest.fixture(scope="module")
def camp_masked(tmp_path_factory: pytest.TempPathFactory, vehicle: Path) -> tuple[Path, dict[str, float]]:
    """A run with two planted dropouts: 0.15 s of every force ending 0.2 s before the bogie
    reaches a planted 8 mm dip (the dip then lies in the model's settling after it: masked),
    and 6 s from chainage ~12150 m (the section 12200-12400 m wholly masked)."""
    cfg = replace(TRACK, speed_kmh=160, seed=7, add_defects=((720.0, 8.0, 8.0),))
    camp = make_campaign(tmp_path_factory, "masked", {"m160": cfg}, vehicle)
    run = camp / "runs" / "m160"
    truth = json.loads((run / "truth.json").read_text())["defects"]
    dip = next(d["chainage_odometer_m"] for d in truth if d["kind"] == "new dip")
    p = pq.read_table(run / "profile.parquet")
    x, t_ns = p.column("chainage_m").to_numpy(), p.column("time_ns").to_numpy()
    t0 = pq.read_table(run / "recording.parquet", columns=["time_ns"]).column("time_ns")[0].as_py()
    at = lambda c: float(np.interp(c, x, t_ns) - t0) / 1e9  # noqa: E731
    _drop_forces(run, [(at(dip) - 0.35, at(dip) - 0.2), (at(12150.0), at(12150.0) + 6.0)])
    res = runner.invoke(app, ["estimate", str(run), "--params", str(vehicle)])
    assert res.exit_code == 0, res.output
    return camp, {"dip_m": dip}


@pytest.fixture(scope="module")
def masked_dataset(
    camp_masked: tuple[Path, dict[str, float]], tmp_path_factory: pytest.TempPathFactory
) -> Path:
    out = tmp_path_factory.mktemp("dsm") / "dataset"
    res = runner.invoke(app, ["export", str(camp_masked[0]), "--out", str(out)])
    assert res.exit_code == 0, res.output
    return out


def _table(ds_path: Path, table: str, flt=None) -> pa.Table:  # noqa: ANN001
    import pyarrow.dataset as pads

    return pads.dataset(ds_path / table, format="parquet", partitioning="hive").to_table(filter=flt)


def test_a_defect_planted_in_a_dropout_is_exported_flagged_with_its_chainage(
    camp_masked: tuple[Path, dict[str, float]], masked_dataset: Path
) -> None:
    import pyarrow.compute as pc
    import pyarrow.dataset as pads

    dip = camp_masked[1]["dip_m"]
    run = camp_masked[0] / "runs" / "m160"
    p = pq.read_table(run / "profile.parquet")
    x, valid = p.column("chainage_m").to_numpy(), p.column("valid").to_numpy(zero_copy_only=False)
    assert not valid[np.abs(x - dip) <= 5.0].any()  # the estimate is masked there: not assessed
    # an asset manager's query: what is flagged, not confirmed
    flagged = _table(masked_dataset, "defects", pads.field("status") != "confirmed")
    near = [r for r in flagged.to_pylist() if abs(r["chainage_m"] - dip) <= 3.0 and r["peak_mm"] < 0]
    assert len(near) == 1, flagged.to_pylist()
    row = near[0]
    assert row["status"] == "masked" and row["mask_reason"] == "gap"
    # its amplitude: what the optical reference shows there, within 25 %
    from estimator.defects import detect_defects
    from schemas.limits import load_limits

    ref = p.column("reference_mm").to_numpy()
    speed = p.column("speed_mps").to_numpy()
    d_ref = detect_defects(x, ref, np.isfinite(ref), speed, load_limits())
    k = int(np.argmin(np.abs(d_ref.chainage_m - dip)))
    assert row["amplitude_mm"] == pytest.approx(d_ref.amplitude_mm[k], rel=0.25)
    # and the stretch it lies in is listed as not assessed, with its reason
    gaps = _table(
        masked_dataset,
        "unassessed",
        (pc.field("chainage_start_m") <= dip) & (pc.field("chainage_end_m") > dip),
    )
    assert gaps.num_rows == 1 and gaps.column("reason").to_pylist() == ["gap"]
    assert gaps.column("searched_pct").to_pylist()[0] == pytest.approx(100.0)
    # the measured list alone (what an export said before) does not have it
    measured = _table(masked_dataset, "defects", pads.field("status") == "confirmed").column("chainage_m")
    assert not np.any(np.abs(measured.to_numpy() - dip) <= 3.0)


def test_a_fully_masked_section_has_no_grade_in_the_export(masked_dataset: Path) -> None:
    rows = sql(
        f"""select chainage_start_m, status, coverage_pct, sd_mm, quality_class, unassessed_reasons
            from read_parquet('{glob(masked_dataset, "sections")}', hive_partitioning = true)
            order by chainage_start_m"""
    )
    by = {r[0]: r[1:] for r in rows}
    status, coverage, sd, cls, why = by[12200.0]
    assert status == "not_graded" and coverage == 0.0 and sd is None and cls is None and "gap" in why
    graded = [r for r in rows if r[1] != "not_graded"]
    assert graded and all(r[3] is not None and r[4] is not None for r in graded)
    assert all(r[1] == "assessed" or r[5] for r in graded)  # partly assessed: it says why
    (n_not, n_masked, n_gaps, gap_m) = sql(
        f"""select n_sections_not_graded, n_defects_masked, n_unassessed, unassessed_m
            from read_parquet('{glob(masked_dataset, "runs")}')"""
    )[0]
    assert n_not >= 1 and n_masked >= 1 and n_gaps >= 2 and gap_m > 250.0
    # the unassessed table adds up to the run's masked share
    (total,) = sql(f"select sum(length_m) from read_parquet('{glob(masked_dataset, 'unassessed')}')")[0]
    (masked_share, length) = sql(
        f"select masked_share, length_m from read_parquet('{glob(masked_dataset, 'runs')}')"
    )[0]
    assert total == pytest.approx(masked_share * (length + 0.25), rel=1e-3)


def test_export_refuses_to_add_to_a_version_1_dataset_and_a_fresh_one_replaces_it(
    masked_dataset: Path, camp_a: Path, tmp_path: Path
) -> None:
    import shutil

    old = tmp_path / "old"
    shutil.copytree(masked_dataset, old)
    manifest = json.loads((old / "dataset.json").read_text())
    (old / "dataset.json").write_text(json.dumps(manifest | {"dataset_version": "1"}))
    before = snapshot(old)
    assert_cli_refuses(["export", str(camp_a), "--out", str(old)], "dataset version '1'")
    assert snapshot(old) == before
    # a fresh export (the demo rebuilding its own output) replaces it whole, as this version
    from trackforce.stages.export import export_campaign

    export_campaign(camp_a, old, campaign_id="again", fresh=True)
    rebuilt = json.loads((old / "dataset.json").read_text())
    assert rebuilt["dataset_version"] == DATASET_VERSION and set(rebuilt["campaigns"]) == {"again"}
    assert all(p.name == "again.parquet" for p in old.rglob("*.parquet"))


# --------------------------------------------------------------------------- DuckDB and Polars


def test_duckdb_section_counts_and_lengths(dataset: Path, camp_a: Path) -> None:
    rows = sql(
        f"""select run_id, line, track::varchar, date::varchar, count(*), min(chainage_start_m),
                   max(chainage_end_m), bool_and(chainage_end_m - chainage_start_m = 200),
                   bool_and(chainage_start_m % 200 = 0), count(sd_mm), avg(sd_mm), stddev(sd_mm)
            from read_parquet('{glob(dataset, "sections")}', hive_partitioning = true)
            group by all order by run_id"""
    )
    assert [r[0] for r in rows] == ["v100", "v160"]
    for r in rows:
        assert r[1:4] == ("SYN-1 synthetic mixed line", "1", "2026-05-12")
        # the profile spans about 12000-13200 minus the filter edges: sections 12000..13200
        p = pq.read_table(camp_a / "runs" / r[0] / "profile.parquet").column("chainage_m").to_numpy()
        first, last = np.floor(p[0] / 200) * 200, np.floor(p[-1] / 200) * 200
        assert r[4] == int((last - first) / 200) + 1 and r[5] == first and r[6] == last + 200
        assert r[7] and r[8]
        assert r[9] >= r[4] - 2 and 0.2 < r[10] < 3.0 and r[11] is not None  # SQL aggregates work
    # the section SD equals the SD of the profile rows in it, computed by SQL from the profiles table
    check = sql(
        f"""with p as (select run_id, floor(chainage_m / 200) * 200 as s, stddev_samp(estimate_mm) sd,
                              count(estimate_mm) n
                       from read_parquet('{glob(dataset, "profiles")}') group by all),
                 s as (select run_id, chainage_start_m s, sd_mm, coverage_pct
                       from read_parquet('{glob(dataset, "sections")}'))
            select max(abs(p.sd - s.sd_mm)), max(abs(100 * p.n / 800 - s.coverage_pct))
            from p join s using (run_id, s) where s.sd_mm is not null"""
    )
    assert check[0][0] < 1e-9 and check[0][1] < 1e-9


def test_duckdb_defect_query_finds_the_simulated_defect(dataset: Path, camp_a: Path) -> None:
    truth = json.loads((camp_a / "runs" / "v160" / "truth.json").read_text())["defects"]
    (d,) = truth
    rows = sql(
        f"""select run_id, chainage_m, amplitude_mm, severity, chainage_start_m < chainage_m,
                   chainage_m < chainage_end_m, length_m, speed_band
            from read_parquet('{glob(dataset, "defects")}', hive_partitioning = true)
            where amplitude_mm >= 3 order by run_id, amplitude_mm desc"""
    )
    for run_id in ("v100", "v160"):
        best = [r for r in rows if r[0] == run_id][0]
        assert abs(best[1] - d["chainage_odometer_m"]) <= 3.0, (best, d)
        assert best[3] in ("below_alert", "alert", "intervention", "immediate_action")
        assert best[4] and best[5] and best[6] > 0
        assert best[7] == "120<V<=160"  # the example table's line speed for this line


def test_polars_reads_the_same_files(dataset: Path) -> None:
    for table in TABLES:
        df = pl.read_parquet(glob(dataset, table), hive_partitioning=True)
        (n,) = sql(f"select count(*) from read_parquet('{glob(dataset, table)}')")[0]
        assert df.height == n > 0 or table == "defects"
        assert {"line", "track", "date", "run_id"} <= set(df.columns)
    runs = pl.read_parquet(glob(dataset, "runs"), hive_partitioning=True).sort("run_id")
    assert runs["run_id"].to_list() == ["v100", "v160"]
    assert runs["r"].is_not_null().all() and (runs["r"] > 0.93).all()  # measured 0.950, 0.986
    assert runs["limits_example"].all()
    assert json.loads(runs["run_json"][0])["run_id"] == "v100"
    assert any(s["step"] == "estimate" for s in json.loads(runs["provenance_json"][0]))
    prof = pl.read_parquet(glob(dataset, "profiles"), hive_partitioning=True)
    assert prof["lat"].is_not_null().sum() > 0.9 * prof.height  # GNSS is on the profile rows


# --------------------------------------------------------------------------- direction of travel


def test_a_decreasing_run_exports_with_the_same_chainage_convention(camp_dec: Path, tmp_path: Path) -> None:
    out = tmp_path / "ds"
    assert runner.invoke(app, ["export", str(camp_dec), "--out", str(out)]).exit_code == 0
    (run,) = sql(f"select direction, chainage_min_m, chainage_max_m from read_parquet('{glob(out, 'runs')}')")
    assert run[0] == "decreasing" and 12100 <= run[1] < run[2] <= 13300
    prof = sql(f"select chainage_m from read_parquet('{glob(out, 'profiles')}')")
    assert np.all(np.diff([r[0] for r in prof]) > 0)  # the grid increases whichever way the train ran
    secs = sql(
        f"select chainage_start_m, chainage_end_m, reference_sd_mm from read_parquet('{glob(out, 'sections')}') "
        "order by 1"
    )
    starts = [s[0] for s in secs]
    assert starts == [12000.0 + 200 * k for k in range(len(starts))] and secs[-1][1] == 13400.0
    truth = json.loads((camp_dec / "runs" / "down" / "truth.json").read_text())["defects"]
    defects = sql(f"select chainage_m, amplitude_mm from read_parquet('{glob(out, 'defects')}')")
    for d in truth:
        near = [a for c, a in defects if abs(c - d["chainage_odometer_m"]) <= 3.0]
        depth = d["depth_mm"] / (1 if d["rail"] == "both" else 2)
        if depth >= 4.0:
            assert near, (d, defects)
    # the reference's section SD, from reference.csv directly: same sections, same figures
    ref = sql(
        f"""select floor(chainage_m / 200) * 200 s, stddev_samp(reference_mm)
            from read_parquet('{glob(out, "profiles")}') group by 1 order by 1"""
    )
    got = {s[0]: s[2] for s in secs}
    for s, sd in ref:
        if got[s] is not None:
            assert got[s] == pytest.approx(sd, rel=1e-9)


# --------------------------------------------------------------------------- re-export and kills


def snapshot(ds: Path) -> dict[str, bytes]:
    return {str(p.relative_to(ds)): p.read_bytes() for p in sorted(ds.rglob("*")) if p.is_file()}


def test_reexport_replaces_its_own_partitions_and_touches_no_other(
    camp_a: Path, camp_b: Path, tmp_path: Path
) -> None:
    out = tmp_path / "ds"
    assert runner.invoke(app, ["export", str(camp_a), "--out", str(out)]).exit_code == 0
    assert runner.invoke(app, ["export", str(camp_b), "--out", str(out)]).exit_code == 0
    before = snapshot(out)
    b_files = {k: v for k, v in before.items() if k.endswith("y2027.parquet")}
    assert len(b_files) == len(TABLES)
    inode = {k: os.stat(out / k).st_ino for k in b_files}
    # re-export A under the same id, now with one run only: its files are replaced
    assert (
        runner.invoke(
            app, ["export", str(camp_a / "runs" / ".."), "--out", str(out), "--campaign-id", "y2026"]
        ).exit_code
        == 0
    )
    again = snapshot(out)
    assert {k: v for k, v in again.items() if k.endswith("y2027.parquet")} == b_files
    assert {k: os.stat(out / k).st_ino for k in b_files} == inode  # linked across, never rewritten
    (n,) = sql(f"select count(distinct run_id) from read_parquet('{glob(out, 'runs')}')")[0]
    assert n == 3
    manifest = json.loads((out / "dataset.json").read_text())
    assert sorted(manifest["campaigns"]) == ["y2026", "y2027"]
    # a run removed from the campaign disappears from the dataset at the next export
    moved = camp_a.parent / "v100-aside"
    (camp_a / "runs" / "v100").rename(moved)
    try:
        assert runner.invoke(app, ["export", str(camp_a), "--out", str(out)]).exit_code == 0
    finally:
        moved.rename(camp_a / "runs" / "v100")
    ids = sorted(r[0] for r in sql(f"select run_id from read_parquet('{glob(out, 'runs')}')"))
    assert ids == ["v160", "v160b"]
    assert [p.name for p in out.parent.iterdir() if p.name.startswith(".ds.tmp")] == []


def _export_cmd(camp: Path, out: Path) -> list[str]:
    return [str(Path(sys.executable).parent / "trackforce"), "export", str(camp), "--out", str(out)]


def test_an_export_killed_at_any_moment_leaves_the_previous_dataset_intact(
    camp_a: Path, camp_b: Path, tmp_path: Path
) -> None:
    out = tmp_path / "ds"
    assert runner.invoke(app, ["export", str(camp_a), "--out", str(out)]).exit_code == 0
    before = snapshot(out)
    killed_mid_write = 0
    for attempt in range(6):
        proc = subprocess.Popen(_export_cmd(camp_b, out), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
        # wait until the new dataset is being built beside the old one, then kill -9
        deadline = time.monotonic() + 60
        tmp_seen = False
        while time.monotonic() < deadline and proc.poll() is None:
            if any(p.name.startswith(".ds.tmp-") for p in tmp_path.iterdir()):
                tmp_seen = True
                if attempt % 2:
                    time.sleep(0.002 * attempt)
                break
            time.sleep(0.0005)
        proc.send_signal(signal.SIGKILL)
        proc.wait()
        if proc.returncode == -signal.SIGKILL and tmp_seen:
            killed_mid_write += 1
        now = snapshot(out)
        # the old dataset, or (if the kill came after the swap) the complete new one
        assert now == before or (
            set(before) < set(now) and all(now[k] == v for k, v in before.items() if "y2026" in k)
        ), attempt
        if now != before:
            break
    assert killed_mid_write >= 1
    # the next export clears the dead writer's temporaries and succeeds
    assert runner.invoke(app, ["export", str(camp_b), "--out", str(out)]).exit_code == 0
    # ... and its lock file, which schemas.atomic.locked removes when done
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".ds.")] == []
    assert len(snapshot(out)) == 1 + 2 * len(TABLES)


def test_export_refusals_are_one_line(tmp_path: Path, camp_a: Path) -> None:
    (tmp_path / "empty" / "runs" / "r1").mkdir(parents=True)
    assert_cli_refuses(["export", str(tmp_path / "empty"), "--out", str(tmp_path / "d")], "no estimated run")
    assert_cli_refuses(
        ["export", str(tmp_path / "nope"), "--out", str(tmp_path / "d")], "not a campaign folder"
    )
    precious = tmp_path / "precious"
    precious.mkdir()
    (precious / "thesis.txt").write_text("keep")
    assert_cli_refuses(
        ["export", str(camp_a), "--out", str(precious)], "not a trackforce dataset", "refusing"
    )
    assert (precious / "thesis.txt").read_text() == "keep"
    assert_cli_refuses(
        ["export", str(camp_a), "--out", str(tmp_path / "d"), "--campaign-id", "../x"], "campaign id"
    )
    bad = tmp_path / "limits.toml"
    bad.write_text('schema = "trackforce.track_limits"\nversion = 1\n')
    assert_cli_refuses(
        ["export", str(camp_a), "--out", str(tmp_path / "d"), "--limits", str(bad)], "limits.toml"
    )
    assert_cli_refuses(["export", str(camp_a), "--out", str(tmp_path / "no" / "d")], "does not exist")
    assert not (tmp_path / "d").exists()


# --------------------------------------------------------------------------- two campaigns


@pytest.fixture(scope="module")
def two_datasets(camp_a: Path, camp_b: Path, tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    root = tmp_path_factory.mktemp("two")
    for camp, name in ((camp_a, "a"), (camp_b, "b")):
        assert runner.invoke(app, ["export", str(camp), "--out", str(root / name)]).exit_code == 0
    return root / "a", root / "b"


def test_compare_shows_section_sd_change_and_the_grown_and_new_defects(
    two_datasets: tuple[Path, Path], camp_b: Path, tmp_path: Path
) -> None:
    a, b = two_datasets
    out = tmp_path / "cmp.json"
    res = runner.invoke(app, ["compare", str(a), str(b), "--out", str(out)])
    assert res.exit_code == 0, res.output
    doc = json.loads(out.read_text())
    truth = json.loads((camp_b / "runs" / "v160b" / "truth.json").read_text())["defects"]
    grown_at = next(d["chainage_odometer_m"] for d in truth if d["kind"] != "new dip")
    new_at = next(d["chainage_odometer_m"] for d in truth if d["kind"] == "new dip")
    grown = [d for d in doc["defects"] if d["change"] == "grown"]
    new = [d for d in doc["defects"] if d["change"] == "new"]
    assert any(abs(d["chainage_m"] - grown_at) <= 3 and d["growth_mm"] > 1.0 for d in grown), doc["defects"]
    assert any(abs(d["chainage_m"] - new_at) <= 3 for d in new), doc["defects"]
    assert not [d for d in doc["defects"] if d["change"] == "gone"]
    # the sections holding the two defects got worse; they are in the text too
    secs = {s["chainage_start_m"]: s for s in doc["sections"]}
    for at in (grown_at, new_at):
        assert secs[np.floor(at / 200) * 200]["sd_change_mm"] > 0.05
    assert "grown" in res.output and "new" in res.output


def test_the_documented_duckdb_trend_query_agrees_with_compare(two_datasets: tuple[Path, Path]) -> None:
    """docs/export.md's query, run as written there (with the two paths filled in)."""
    a, b = two_datasets
    doc = (Path(__file__).resolve().parents[1] / "docs" / "export.md").read_text()
    query = doc.split("```sql trend")[1].split("```")[0]
    rows = sql(query.replace("DATASET_A", str(a)).replace("DATASET_B", str(b)))
    from trackforce.stages.compare import compare_datasets

    expect = {
        (s.line, s.track, s.chainage_start_m): s.sd_change_mm
        for s in compare_datasets(a, b).sections
        if s.sd_change_mm is not None
    }
    got = {(r[0], str(r[1]), r[2]): r[3] for r in rows}
    assert got.keys() == expect.keys()
    for k, v in expect.items():
        assert got[k] == pytest.approx(v, abs=1e-9)


def test_compare_refuses_a_folder_that_is_not_a_dataset(
    tmp_path: Path, two_datasets: tuple[Path, Path]
) -> None:
    assert_cli_refuses(["compare", str(tmp_path), str(two_datasets[1])], "not a trackforce dataset")


def test_compare_says_unassessed_not_gone_and_leaves_masked_candidates_out(tmp_path: Path) -> None:
    """A's two defects: one where B's run was masked (unassessed), one B assessed (gone);
    B's masked candidate is not a new defect.  A version-1 B (no unassessed table) says gone."""
    from trackforce.stages.compare import compare_datasets
    from trackforce.stages.export_dataset import RunExport, write_dataset

    def dataset(name: str, defects: list[tuple[float, float, str]], holes: list[tuple[float, float]]) -> Path:
        tables = {t: pa.Table.from_pylist([], schema=table_schema(t)) for t in TABLES}
        tables["runs"] = pa.Table.from_pylist(
            [
                {
                    "run_id": name,
                    "campaign": name,
                    "direction": "increasing",
                    "chainage_min_m": 12000.0,
                    "chainage_max_m": 13000.0,
                }
            ],
            schema=table_schema("runs"),
        )
        row = {
            "run_id": name,
            "chainage_start_m": 0.0,
            "chainage_end_m": 0.0,
            "length_m": 2.0,
            "peak_mm": -1.0,
        }
        row |= {"speed_band": "120<V<=160", "severity": "below_alert", "band": "D1"}
        tables["defects"] = pa.Table.from_pylist(
            [row | {"chainage_m": x, "amplitude_mm": a, "status": st} for x, a, st in defects],
            schema=table_schema("defects"),
        )
        tables["unassessed"] = pa.Table.from_pylist(
            [
                {"run_id": name, "chainage_start_m": lo, "chainage_end_m": hi, "length_m": hi - lo}
                | {"reason": "gap", "searched_pct": 100.0}
                for lo, hi in holes
            ],
            schema=table_schema("unassessed"),
        )
        write_dataset(tmp_path / name, name, [RunExport(name, "L", "1", "2026-01-01", tables)], {})
        return tmp_path / name

    a = dataset("a", [(12500.0, 4.0, "confirmed"), (12700.0, 4.0, "confirmed")], [])
    b = dataset("b", [(12800.0, 6.0, "masked")], [(12480.0, 12520.0)])
    got = {(d.change, d.chainage_m) for d in compare_datasets(a, b).defects}
    assert got == {("unassessed", 12500.0), ("gone", 12700.0)}
    import shutil

    shutil.rmtree(b / "unassessed")  # as a version-1 dataset: it cannot say what it did not assess
    got = {(d.change, d.chainage_m) for d in compare_datasets(a, b).defects}
    assert got == {("gone", 12500.0), ("gone", 12700.0)}


def test_partition_values_any_name_round_trips_through_duckdb_and_polars(tmp_path: Path) -> None:
    from trackforce.stages.export_dataset import RunExport, hive_value, write_dataset

    assert hive_value("DD Firenze-Roma") == "DD Firenze-Roma"
    assert hive_value("a/b=c%") == "a%2Fb%3Dc%25"
    assert hive_value("..") == "%2E%2E" and hive_value("") == "unknown"
    line = "DD Firenze/Roma = 100% è"
    run_row = {"run_id": "r1", "campaign": "c", "direction": "increasing"}
    tables = {t: pa.Table.from_pylist([], schema=table_schema(t)) for t in TABLES}
    tables["runs"] = pa.Table.from_pylist([run_row], schema=table_schema("runs"))
    write_dataset(tmp_path / "ds", "c", [RunExport("r1", line, "2A", "2026-01-02", tables)], {"runs": ["r1"]})
    rows = sql(
        f"select line, track, date::varchar, run_id from read_parquet('{glob(tmp_path / 'ds', 'runs')}', hive_partitioning = true)"
    )
    assert rows == [(line, "2A", "2026-01-02", "r1")]
    df = pl.read_parquet(glob(tmp_path / "ds", "runs"), hive_partitioning=True)
    assert df["line"].to_list() == [line]


def test_compare_text_shows_line_and_track_names_whole() -> None:
    from trackforce.stages.compare import NAME_WIDTH, DatasetComparison, DefectChange, SectionChange

    long_line = "DD Firenze-Roma (Direttissima), binario pari"
    sections = [
        SectionChange("SYN-1", "unknown", 12200.0, 12400.0, 1.0, 1.1, 0.1, 1, 1),
        SectionChange(long_line, "Up Fast", 0.0, 200.0, 1.0, 1.2, 0.2, 1, 1),
    ]
    defects = [DefectChange("new", "SYN-1", "unknown", 12250.0, None, 4.0, None, "alert", 1)]
    text = DatasetComparison(sections, defects, 3.0, 0.5, 3.0).text()
    rows = text.splitlines()
    assert any(" unknown " in r and "12200-12400" in r for r in rows), text  # not "unknow"
    assert any(" Up Fast " in r for r in rows), text
    assert any(r.strip().startswith("new") and " unknown " in r for r in rows), text
    assert long_line[: NAME_WIDTH - 3] + "..." in text  # a name longer than the column says it is cut
    # the columns line up: every section row has its chainage at the same place
    starts = {r.index("-", r.index("  ", 30)) for r in rows if "12200-12400" in r or "0-200" in r}
    assert len(starts) == 1, text
