"""The Rerun replay read back from the .rrd (RrdReader), not by opening a viewer:
entities and archetypes, one point per profile row equal to profile.parquet,
campaign = one recording per run, deterministic content, `rerun rrd verify`."""

from __future__ import annotations

import subprocess
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from typer.testing import CliRunner

from estimator.decimate import StreamingDecimator, decimate_for_display
from trackforce.cli import app
from viz.replay.send import km_label
from viz.replay.sinks import rerun_cli

runner = CliRunner()


@dataclass
class Entity:
    """What one entity path of an .rrd holds."""

    rows: int = 0  # temporal rows
    columns: set[str] = field(default_factory=set)  # temporal component columns
    static: set[str] = field(default_factory=set)  # static component columns
    data: list[pa.RecordBatch] = field(default_factory=list)  # the temporal batches


def _read(rrd: Path, recording_id: str | None = None) -> dict[str, Entity]:
    """entity path -> what the recording (one of the file's, or all) holds there."""
    from rerun.chunk import RrdReader

    reader = RrdReader(rrd)
    store = None
    if recording_id is not None:
        store = next(s for s in reader.recordings() if s.recording_id == recording_id)
    out: dict[str, Entity] = {}
    for chunk in reader.stream(store=store):
        e = out.setdefault(chunk.entity_path, Entity())
        batch = chunk.to_record_batch()
        names = {n for n in batch.schema.names if ":" in n}
        if chunk.is_static:
            e.static |= names
        else:
            e.rows += chunk.num_rows
            e.columns |= names
            e.data.append(batch)
    return out


def _values(entity: Entity, column: str = "Scalars:scalars") -> tuple[np.ndarray, np.ndarray]:
    """(chainage_mm, first value of each row) of a temporal scalar entity, sorted by chainage."""
    batches = entity.data
    idx = np.concatenate([b.column("chainage_mm").to_numpy() for b in batches])
    vals = np.concatenate(
        [
            np.array([c[0] if c else np.nan for c in b.column(column).to_pylist()], dtype=np.float64)
            for b in batches
        ]
    )
    order = np.argsort(idx, kind="stable")
    return idx[order], vals[order]


@pytest.fixture(scope="module")
def replay(campaign: Path, tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    run = campaign / "runs" / "a160"
    out = tmp_path_factory.mktemp("rrd") / "a160.rrd"
    res = runner.invoke(app, ["view", str(run), "--save", str(out)])
    assert res.exit_code == 0, res.output
    return run, out


def test_replay_holds_every_view_s_entities_and_archetypes(replay: tuple[Path, Path]) -> None:
    _, rrd = replay
    got = _read(rrd)
    expect = {
        "/profile/measured": "Scalars:scalars",
        "/profile/estimated": "Scalars:scalars",
        "/profile/masked": "Scalars:scalars",
        "/residual": "Scalars:scalars",
        "/speed_kmh": "Scalars:scalars",
        "/forces/Q_fR": "Scalars:scalars",
        "/forces/Q_rL": "Scalars:scalars",
        "/force_sum": "Scalars:scalars",
        "/sections/sd_estimated": "Scalars:scalars",
        "/sections/sd_measured": "Scalars:scalars",
        "/map/vehicle": "GeoPoints:positions",
        "/position": "TextDocument:text",
        "/events": "TextLog:text",
    }
    for path, column in expect.items():
        assert path in got, path
        assert column in got[path].columns, (path, got[path].columns)
    assert "GeoLineStrings:line_strings" in got["/map/track"].static
    assert "TextDocument:text" in got["/about"].static
    assert "BarChart:values" in got["/spectra/measured"].static
    assert "BarChart:values" in got["/spectra/estimated"].static
    assert "SeriesLines:names" in got["/profile/estimated"].static
    # forces on both timelines: chainage and the run clock
    f = got["/forces/Q_fR"].data[0]
    assert {"chainage_mm", "time"} <= set(f.schema.names)


def test_each_profile_series_has_one_point_per_row_equal_to_profile_parquet(
    replay: tuple[Path, Path],
) -> None:
    run, rrd = replay
    got = _read(rrd)
    t = pq.read_table(run / "profile.parquet")
    chainage_mm = np.rint(t.column("chainage_m").to_numpy() * 1000).astype(np.int64)
    valid = t.column("valid").to_numpy(zero_copy_only=False)
    for path, col in (
        ("/profile/measured", "reference_mm"),
        ("/profile/estimated", "estimate_mm"),
        ("/residual", "residual_mm"),
    ):
        assert got[path].rows == t.num_rows, path
        idx, vals = _values(got[path])
        assert np.array_equal(idx, chainage_mm), path
        want = t.column(col).to_numpy()
        if col == "estimate_mm":
            want = np.where(valid, want, np.nan)
        np.testing.assert_array_equal(vals, want, err_msg=path)
    # the mask: a value exactly where the estimate is not valid
    _, masked = _values(got["/profile/masked"])
    assert np.array_equal(np.isfinite(masked), ~valid)
    assert (~valid).any() and valid.any()


def test_forces_are_decimated_with_an_anti_alias_filter_and_say_so(replay: tuple[Path, Path]) -> None:
    run, rrd = replay
    got = _read(rrd)
    rec = pq.read_table(run / "recording.parquet")
    # 1 kHz recording shown at 100 Hz: a tenth of the samples, about the same mean level
    assert got["/forces/Q_fR"].rows == -(-rec.num_rows // 10)
    _, shown = _values(got["/forces/Q_fR"])
    raw = rec.column("Q_fR").to_numpy() / 1e3
    assert abs(np.nanmean(shown) - np.nanmean(raw)) < 0.01 * abs(np.nanmean(raw))
    about = _read(rrd)["/about"]
    assert about.static
    from rerun.chunk import RrdReader

    text = next(
        c.to_record_batch().column("TextDocument:text").to_pylist()[0][0]
        for c in RrdReader(rrd).stream()
        if c.entity_path == "/about"
    )
    assert "anti-alias low-pass" in text and "decimated x10 to 100 Hz" in text
    assert "EXAMPLE limit values" in text


def test_decimation_removes_what_would_alias_and_keeps_dropouts_visible() -> None:
    fs, n = 1000.0, 20_000
    t = np.arange(n) / fs
    x = np.sin(2 * np.pi * 3 * t) + np.sin(2 * np.pi * 290 * t)  # 290 Hz aliases to 10 Hz at 100 Hz
    x[5000:5010] = np.nan
    d = decimate_for_display(x, fs, 100.0)
    clean = np.sin(2 * np.pi * 3 * t[d.index])
    ok = np.isfinite(d.values[0])
    assert np.max(np.abs(d.values[0][ok][20:-20] - clean[ok][20:-20])) < 0.02
    assert not ok[(d.index >= 5000) & (d.index < 5010)].any()  # the dropout stays a gap
    assert ok.mean() > 0.97
    # the causal decimator, fed in chunks, removes the alias too (after settling)
    st = StreamingDecimator(1, fs, 100.0)
    outs = [st.push(x[None, i : i + 777])[1][0] for i in range(0, n, 777)]
    y = np.concatenate(outs)
    assert y.size == d.index.size
    okc = np.isfinite(y)
    lag = 0.01  # the causal low-pass delays: compare the alias-free power instead of the samples
    assert np.nanstd(y[okc][50:]) == pytest.approx(np.std(clean[50:]), rel=0.05), lag


def test_defects_events_and_sections_come_from_the_estimator(replay: tuple[Path, Path]) -> None:
    """The replay shows the export's own assessment: measured defects as
    markers per severity, candidates in masked stretches apart, one event each."""
    from estimator.sections import compute_sections
    from schemas.limits import load_limits
    from trackforce.stages.common import load_profile
    from trackforce.stages.export_tables import assess

    run, rrd = replay
    got = _read(rrd)
    t = pq.read_table(run / "profile.parquet")
    x, est, valid, v = (
        t.column(c).to_numpy(zero_copy_only=False)
        for c in ("chainage_m", "estimate_mm", "valid", "speed_mps")
    )
    d = assess(load_profile(run), load_limits(), band="D1", line_speed_kmh=None).defects
    measured = len(d.only("confirmed", "unconfirmed"))
    candidates = len(d.only("masked"))
    assert measured > 0 and candidates > 0
    markers = {p: e.rows for p, e in got.items() if p.startswith("/profile/defects/")}
    assert sum(n for p, n in markers.items() if "/candidate_" not in p) == measured
    assert sum(n for p, n in markers.items() if "/candidate_" in p) == candidates
    events: list[str] = [s[0] for b in got["/events"].data for s in b.column("TextLog:text").to_pylist()]
    assert sum(e.startswith("defect at km") for e in events) == measured
    assert sum(e.startswith("candidate defect at km") for e in events) == candidates
    assert all("not a measurement" in e for e in events if e.startswith("candidate defect"))
    assert any(e.startswith("masked km") for e in events)
    s = compute_sections(x, est, valid, v, load_limits())
    _, sd = _values(got["/sections/sd_estimated"])
    np.testing.assert_array_equal(sd[:-1], s.estimate.sd_mm)


def test_campaign_is_one_recording_per_run_in_one_file(campaign: Path, tmp_path: Path) -> None:
    out = tmp_path / "campaign.rrd"
    res = runner.invoke(app, ["view", str(campaign), "--save", str(out)])
    assert res.exit_code == 0, res.output
    from rerun.chunk import RrdReader

    recs = RrdReader(out).recordings()
    assert sorted(r.recording_id for r in recs) == ["a160", "b120"]
    assert {r.application_id for r in recs} == {"trackforce"}
    for rid in ("a160", "b120"):
        rows = pq.read_metadata(campaign / "runs" / rid / "profile.parquet").num_rows
        assert _read(out, rid)["/profile/estimated"].rows == rows
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # no temporaries left


def test_rrd_verify_passes_and_content_is_deterministic(replay: tuple[Path, Path], tmp_path: Path) -> None:
    run, first = replay
    again = tmp_path / "again.rrd"
    assert runner.invoke(app, ["view", str(run), "--save", str(again)]).exit_code == 0
    verify = subprocess.run(
        [rerun_cli(), "rrd", "verify", str(first), str(again)], capture_output=True, text=True
    )
    assert verify.returncode == 0, verify.stderr[-2000:]
    a, b = _read(first), _read(again)
    assert a.keys() == b.keys()
    for path in a:
        assert a[path].rows == b[path].rows, path
        for ba, bb in zip(a[path].data, b[path].data, strict=True):
            assert _content(ba) == _content(bb), path


def _content(batch: pa.RecordBatch) -> bytes:
    """A batch's data without its row ids and metadata, as bytes (NaN compares by bits)."""
    b = batch.drop_columns(["rerun.controls.RowId"])
    b = pa.RecordBatch.from_arrays(b.columns, names=b.schema.names)
    sink = pa.BufferOutputStream()
    with pa.ipc.new_stream(sink, b.schema) as w:
        w.write_batch(b)
    return bytes(sink.getvalue())


def test_chainage_labels_read_as_railways_write_them() -> None:
    assert km_label(12105.0) == "km 12+105.0"
    assert km_label(999.94) == "km 0+999.9"
    assert km_label(7.25) == "km 0+007.2"


def test_profile_mcap_has_plottable_topics_foxglove_reads(replay: tuple[Path, Path], tmp_path: Path) -> None:
    """profile.mcap: scalar-field JSON messages keyed by log time, a well-known
    schema for GNSS, the sections and masked stretches; read by the mcap Python
    reader and, where installed, @mcap/core."""
    import json
    import os
    import shutil

    from mcap.reader import make_reader

    run, _ = replay
    out = tmp_path / "profile.mcap"
    res = runner.invoke(app, ["view", str(run), "--save", str(out)])
    assert res.exit_code == 0, res.output
    by_topic: dict[str, list[tuple[int, bytes]]] = {}
    schemas: dict[str, str] = {}
    last = -1
    with out.open("rb") as f:
        for schema, channel, message in make_reader(f).iter_messages(log_time_order=False):
            by_topic.setdefault(channel.topic, []).append((message.log_time, message.data))
            assert schema is not None, channel.topic  # every channel the replay writes has a schema
            schemas[channel.topic] = schema.name
            assert message.log_time >= last  # written in log-time order
            last = message.log_time
    assert schemas == {
        "/forces": "trackforce.Forces",
        "/profile": "trackforce.ProfilePoint",
        "/defects": "trackforce.Defect",
        "/sections": "trackforce.Section",
        "/unassessed": "trackforce.MaskedStretch",
        "/gnss": "foxglove.LocationFix",
    }
    # the sections and masked stretches are the export's (assess()), each at the bogie's time there
    a = _assessed(run)
    secs = [json.loads(d) for _, d in by_topic["/sections"]]
    assert [r["chainage_start_m"] for r in secs] == a.sections.chainage_start_m.tolist()
    assert [r["status"] for r in secs] == list(a.sections.status)
    assert [r["unassessed_reasons"] for r in secs] == list(a.sections.unassessed_reasons)
    gaps = [json.loads(d) for _, d in by_topic["/unassessed"]]
    assert [(r["chainage_start_m"], r["reason"]) for r in gaps] == list(
        zip(a.unassessed.chainage_start_m.tolist(), a.unassessed.reason, strict=True)
    )
    t_prof = {json.loads(d)["chainage_m"]: t for t, d in by_topic["/profile"]}
    first_gap = by_topic["/unassessed"][0][0]
    assert first_gap == t_prof[gaps[0]["chainage_start_m"]]
    t = pq.read_table(run / "profile.parquet")
    rows = [json.loads(d) for _, d in by_topic["/profile"]]
    assert len(rows) == t.num_rows
    got = {r["chainage_m"]: r for r in rows}
    valid = t.column("valid").to_numpy(zero_copy_only=False)
    for x, e, ok in zip(
        t.column("chainage_m").to_numpy(), t.column("estimate_mm").to_numpy(), valid, strict=True
    ):
        assert got[x]["valid"] == bool(ok)
        assert (got[x]["estimated_mm"] is None) if not ok else got[x]["estimated_mm"] == e
    defects = [json.loads(d) for _, d in by_topic["/defects"]]
    assert {r["status"] for r in defects} <= {"confirmed", "unconfirmed", "masked"}
    assert any(r["status"] == "masked" for r in defects) and any(r["status"] == "confirmed" for r in defects)
    rec = pq.read_table(run / "recording.parquet")
    forces = [json.loads(d) for _, d in by_topic["/forces"]]
    assert len(forces) == -(-rec.num_rows // 10)  # 100 Hz of a 1 kHz recording
    assert set(forces[0]) == {"Q_fR", "Q_fL", "Q_rR", "Q_rL", "sum"} and isinstance(forces[0]["sum"], float)
    # log times on the recording's clock: the forces start with the recording
    assert by_topic["/forces"][0][0] == int(rec.column("time_ns")[0].as_py())
    from foxglove_schemas_protobuf.LocationFix_pb2 import LocationFix

    fix = LocationFix.FromString(by_topic["/gnss"][0][1])
    assert -90 <= fix.latitude <= 90 and fix.latitude != 0
    mcapjs = Path(os.environ.get("TRACKFORCE_MCAPJS_DIR", "/tmp/mcapjs"))
    if shutil.which("node") and (mcapjs / "node_modules" / "@mcap" / "core").is_dir():
        script = mcapjs / "trackforce_check.mjs"
        shutil.copy(Path(__file__).parent / "ingest_mcap_check.mjs", script)
        js = subprocess.run(["node", str(script), str(out)], capture_output=True, text=True, timeout=120)
        assert js.returncode == 0, js.stderr
        seen = json.loads(js.stdout)
        assert seen["ordered"] is True
        assert seen["counts"] == {k: len(v) for k, v in by_topic.items()}
        assert seen["schemas"]["/gnss"] == "foxglove.LocationFix"


# --------------------------------------------------------------------------- who can reach --serve


def _listening_on(port: int) -> set[str]:
    """The addresses a TCP socket listens on at ``port`` (from /proc/net/tcp and tcp6)."""
    import ipaddress

    out = set()
    for table, width in (("/proc/net/tcp", 8), ("/proc/net/tcp6", 32)):
        for line in Path(table).read_text().splitlines()[1:]:
            local, state = line.split()[1], line.split()[3]
            addr, hexport = local.split(":")
            if state != "0A" or int(hexport, 16) != port:  # 0A: LISTEN
                continue
            # the kernel prints each 32-bit word of the address in host (little-endian) order
            words = [bytes.fromhex(addr[i : i + 8])[::-1] for i in range(0, width, 8)]
            out.add(str(ipaddress.ip_address(b"".join(words))))
    return out


def _free_ports(n: int) -> list[int]:
    import socket

    socks = [socket.socket() for _ in range(n)]
    for s in socks:
        s.bind(("127.0.0.1", 0))
    ports = [s.getsockname()[1] for s in socks]
    for s in socks:
        s.close()
    return ports


@pytest.mark.parametrize(
    ("host_args", "listens_on", "url_host"),
    [([], {"127.0.0.1"}, "127.0.0.1"), (["--host", "0.0.0.0"], {"0.0.0.0"}, None)],
)
def test_serve_listens_on_localhost_unless_a_host_is_given(
    campaign: Path, host_args: list[str], listens_on: set[str], url_host: str | None
) -> None:
    import os
    import signal
    import socket
    import sys
    import time

    grpc, web = _free_ports(2)
    exe = str(Path(sys.executable).with_name("trackforce"))
    served = subprocess.Popen(
        [exe, "view", str(campaign / "runs" / "a160"), "--serve", "--grpc-port", str(grpc)]
        + ["--web-port", str(web), *host_args],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        env=dict(os.environ, PYTHONUNBUFFERED="1"),
    )
    try:
        assert served.stdout is not None
        url = None
        t0 = time.monotonic()
        while url is None and time.monotonic() - t0 < 60:
            line = served.stdout.readline()
            if not line:
                break
            url = next((w for w in line.split() if w.startswith("http://")), None)
        assert url is not None, f"no URL printed (exit code {served.poll()})"
        # the URL names where a browser reaches it: this machine's name when open to the network
        assert url.startswith(f"http://{url_host or socket.getfqdn()}:{web}/?url=rerun%2Bhttp"), url
        assert _listening_on(grpc) == listens_on and _listening_on(web) == listens_on
    finally:
        if served.poll() is None:
            served.send_signal(signal.SIGINT)
        out = served.communicate(timeout=30)[0]
    assert served.returncode == 0 and "stopped serving" in out, out[-1000:]
    assert _listening_on(grpc) == set() and _listening_on(web) == set()  # the server stopped with it


def test_serve_refuses_a_host_that_is_not_an_address(campaign: Path) -> None:
    res = runner.invoke(app, ["view", str(campaign / "runs" / "a160"), "--serve", "--host", "my laptop"])
    assert res.exit_code == 2
    assert "--host 'my laptop' is not an IP address" in res.output


# --------------------------------------------------------------------------- two --save to one file


def test_two_saves_to_one_file_take_turns_and_the_second_says_it_replaced_the_first(
    campaign: Path, tmp_path: Path
) -> None:
    """Two real `view --save` processes on one file: while a third holder has the lock both
    wait (and say so); then one writes, the other writes after it and says that it replaced
    that file; the file left is the second's whole recording."""
    import os
    import sys
    import time

    from rerun.chunk import RrdReader

    from schemas.atomic import locked

    out = tmp_path / "one.rrd"
    exe = str(Path(sys.executable).with_name("trackforce"))
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    procs: dict[str, subprocess.Popen[str]] = {}
    logs = {rid: tmp_path / f"{rid}.log" for rid in ("a160", "b120")}
    with locked(out):
        for rid, log in logs.items():
            with log.open("w") as fh:
                procs[rid] = subprocess.Popen(
                    [exe, "view", str(campaign / "runs" / rid), "--save", str(out)],
                    stdout=fh,
                    stderr=subprocess.STDOUT,
                    text=True,
                    env=env,
                )
        t0 = time.monotonic()
        while not all("waiting: another trackforce is writing" in p.read_text() for p in logs.values()):
            assert time.monotonic() - t0 < 120, {r: p.read_text()[-500:] for r, p in logs.items()}
            assert all(p.poll() is None for p in procs.values()), "a save did not wait for the lock"
            time.sleep(0.1)
    for p in procs.values():
        p.wait(timeout=120)
    text = {rid: log.read_text() for rid, log in logs.items()}
    assert all(p.returncode == 0 for p in procs.values()), text
    assert all(f"wrote {out}" in t for t in text.values()), text
    second = [rid for rid, t in text.items() if "it replaces the file another trackforce wrote there" in t]
    assert len(second) == 1, text
    assert [r.recording_id for r in RrdReader(out).recordings()] == second
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".")] == []  # no lock or temporary left


# --------------------------------------------------------------------------- the analyst scrubbing a run


def _texts(entity: Entity, column: str) -> tuple[np.ndarray, list[str]]:
    """(chainage_mm, first string of each row) of a temporal text entity, sorted by chainage."""
    idx = np.concatenate([b.column("chainage_mm").to_numpy() for b in entity.data])
    vals = [v[0] for b in entity.data for v in b.column(column).to_pylist()]
    order = np.argsort(idx, kind="stable")
    return idx[order], [vals[i] for i in order]


def _assessed(run: Path):  # noqa: ANN202
    from schemas.limits import load_limits
    from trackforce.stages.common import load_profile
    from trackforce.stages.export_tables import assess

    return assess(load_profile(run), load_limits(), band="D1", line_speed_kmh=None)


def test_at_the_cursor_has_a_label_from_the_first_chainage_anything_is_at(replay: tuple[Path, Path]) -> None:
    """A viewer that loaded the recording puts its cursor at the timeline's start (the
    first section starts at a multiple of 200 m, before the profile): the "At the
    cursor" panel must have a label there, not read "(empty)"."""
    _, rrd = replay
    got = _read(rrd)
    starts = {
        p: int(min(b.column("chainage_mm").to_numpy().min() for b in e.data))
        for p, e in got.items()
        if e.data and "chainage_mm" in e.data[0].schema.names
    }
    x, texts = _texts(got["/position"], "TextDocument:text")
    assert x[0] == min(starts.values()), (x[0], sorted(starts.items(), key=lambda kv: kv[1])[:3])
    assert x[0] < starts["/profile/estimated"]  # the case that read "(empty)": sections start first
    assert texts[0].startswith(f"### {km_label(x[0] / 1000)}") and "before the profile" in texts[0]
    assert np.all(np.diff(x) > 0) and np.median(np.diff(x)) == 1000  # then one label a metre


def test_at_the_cursor_says_the_level_why_masked_the_section_and_the_defects_either_side(
    replay: tuple[Path, Path],
) -> None:
    run, rrd = replay
    a = _assessed(run)
    x, texts = _texts(_read(rrd)["/position"], "TextDocument:text")
    t = pq.read_table(run / "profile.parquet")
    grid = t.column("chainage_m").to_numpy()
    est, valid = t.column("estimate_mm").to_numpy(), t.column("valid").to_numpy(zero_copy_only=False)
    u, s, d = a.unassessed, a.sections, a.defects
    order = np.argsort(d.chainage_m)
    checked = {"masked": 0, "valid": 0}
    for xm, text in zip(x[1:].tolist(), texts[1:], strict=True):
        c = xm / 1000
        i = int(np.searchsorted(grid, c - 1e-6))
        k = int(np.searchsorted(s.chainage_start_m, c, side="right")) - 1
        status = s.status[k].replace("_", " ")
        assert f"section {s.chainage_start_m[k]:.0f}-{s.chainage_end_m[k]:.0f} m: {status}" in text, text
        j = int(np.searchsorted(d.chainage_m[order], c, side="right"))
        if j < len(order):
            nxt = order[j]
            assert f"next defect: {km_label(float(d.chainage_m[nxt]))}" in text, text
            assert d.status[nxt] in text or "candidate in a masked stretch" in text or "unconfirmed" in text
        if j > 0:
            assert f"previous defect: {km_label(float(d.chainage_m[order[j - 1]]))}" in text, text
        if valid[i]:
            assert "estimate valid" in text and f"estimated {est[i]:+.2f}" in text, text
            checked["valid"] += 1
        else:
            m = int(np.searchsorted(u.chainage_start_m, c, side="right")) - 1
            assert f"**masked** {km_label(float(u.chainage_start_m[m]))}" in text, text
            words = {
                "run_edge": "start or end of the run",
                "gap": "gap in the recording",
                "low_speed": "low speed",
            }
            assert words[u.reason[m]] in text, text
            checked["masked"] += 1
    assert checked["valid"] > 100 and checked["masked"] > 10, checked


def test_events_are_the_export_s_defects_masked_stretches_and_sections_in_one_chunk(
    replay: tuple[Path, Path],
) -> None:
    """One chunk in chainage order (Rerun 0.41's text log view showed a second
    chunk's rows with the first chunk's level); a level per kind, that the Events
    view filters on: below alert MINOR (hidden when it opens), a measured defect
    its severity, a candidate CANDIDATE, a masked stretch MASKED (the export's
    unassessed stretches, with their reason code), a section not wholly assessed SECTION."""
    run, rrd = replay
    a = _assessed(run)
    ev = _read(rrd)["/events"]
    assert len(ev.data) == 1
    idx = ev.data[0].column("chainage_mm").to_numpy()
    assert np.all(np.diff(idx) >= 0)
    levels = [v[0] for v in ev.data[0].column("TextLog:level").to_pylist()]
    texts = [v[0] for v in ev.data[0].column("TextLog:text").to_pylist()]
    d, u, s = a.defects, a.unassessed, a.sections
    want = {
        "MINOR": sum(sv.value == "below_alert" for sv in d.severity),
        "CANDIDATE": sum(
            sv.value != "below_alert" and st == "masked" for sv, st in zip(d.severity, d.status, strict=True)
        ),
        "MASKED": len(u),
        "SECTION": sum(st != "assessed" for st in s.status),
    }
    for name in ("alert", "intervention", "immediate_action"):
        level = {"alert": "ALERT", "intervention": "INTERVENTION", "immediate_action": "IMMEDIATE"}[name]
        want[level] = sum(
            sv.value == name and st != "masked" for sv, st in zip(d.severity, d.status, strict=True)
        )
    got = {k: levels.count(k) for k in want}
    assert got == want
    assert len(levels) == sum(want.values())
    masked = [(i, t) for i, lv, t in zip(idx, levels, texts, strict=True) if lv == "MASKED"]
    assert [i for i, _ in masked] == np.rint(u.chainage_start_m * 1000).astype(np.int64).tolist()
    assert all(f"[{r}]" in t for (_, t), r in zip(masked, u.reason, strict=True))
    assert want["MASKED"] > 0 and want["SECTION"] > 0 and want["MINOR"] > 0


def test_defect_markers_tell_confirmed_unconfirmed_and_candidates_apart(replay: tuple[Path, Path]) -> None:
    import rerun as rr
    from rerun.chunk import RrdReader

    run, rrd = replay
    d = _assessed(run).defects
    got = _read(rrd)
    shape = {}
    for c in RrdReader(rrd).stream():
        if c.entity_path.startswith("/profile/defects/") and c.is_static:
            shape[c.entity_path] = c.to_record_batch().column("SeriesPoints:markers").to_pylist()[0][0]
    for st, prefix, marker in (
        ("confirmed", "", "Diamond"),
        ("unconfirmed", "unconfirmed_", "Square"),
        ("masked", "candidate_", "Cross"),
    ):
        for sev in {sv.value for sv in d.severity}:
            path = f"/profile/defects/{prefix}{sev}"
            n = sum(sv.value == sev and s == st for sv, s in zip(d.severity, d.status, strict=True))
            assert (got[path].rows if path in got else 0) == n, path
            if n:
                assert shape[path] == rr.components.MarkerShape[marker].value, (path, shape[path])
    # every status, whether or not this run has it: a list of three drawn into a file
    from viz.replay import blueprint, send, sinks
    from viz.replay.content import DefectList

    three = DefectList(
        np.array([12100.0, 12200.0, 12300.0]),
        np.array([-6.0, 5.0, -7.0]),
        np.array([6.0, 5.0, 7.0]),
        ["alert", "alert", "intervention"],
        "test",
        ["confirmed", "unconfirmed", "masked"],
    )
    out = rrd.with_name("three.rrd")
    with sinks.rrd_file(out, ["three"], blueprint.blueprint()) as streams:
        send.send_defects(streams["three"], three)
    drawn = {
        c.entity_path: c.to_record_batch().column("SeriesPoints:markers").to_pylist()[0][0]
        for c in RrdReader(out).stream()
        if c.is_static and c.entity_path.startswith("/profile/defects/")
    }
    assert drawn == {
        "/profile/defects/alert": rr.components.MarkerShape.Diamond.value,
        "/profile/defects/unconfirmed_alert": rr.components.MarkerShape.Square.value,
        "/profile/defects/candidate_intervention": rr.components.MarkerShape.Cross.value,
    }


def test_section_statuses_are_bars_where_a_section_is_not_wholly_assessed(replay: tuple[Path, Path]) -> None:
    run, rrd = replay
    s = _assessed(run).sections
    got = _read(rrd)
    for name in ("partly_assessed", "not_graded"):
        want = np.rint(s.chainage_start_m[[st == name for st in s.status]] * 1000).astype(np.int64)
        path = f"/sections/{name}"
        if not want.size:
            assert path not in got
            continue
        idx, vals = _values(got[path])
        assert np.array_equal(idx[np.isfinite(vals)], want), path
        assert np.all(vals[np.isfinite(vals)] == 0.0)
    assert any(st != "assessed" for st in s.status)


def test_blueprint_has_a_whole_run_view_and_events_open_without_the_below_alert_ones(
    replay: tuple[Path, Path],
) -> None:
    """Read back from the file's blueprint: one plot with no cursor window (the whole
    run: sections, mask, defects at alert or worse), every other plot windowed; the
    Events view opens filtered to every level but MINOR."""
    from rerun.chunk import RrdReader

    from viz.replay.entities import EVENT_LEVELS_SHOWN

    _, rrd = replay
    reader = RrdReader(rrd)
    views: dict[str, dict[str, object]] = {}
    for c in reader.stream(store=reader.blueprints()[0]):
        if not c.entity_path.startswith("/view/"):
            continue
        b = c.to_record_batch()
        view = views.setdefault(c.entity_path.split("/")[2], {})
        for n in b.schema.names:
            if ":" in n:
                view[n] = b.column(n).to_pylist()[-1]
    whole = [v for v in views.values() if "/sections/**" in str(v.get("ViewContents:query"))]
    assert len(whole) == 1
    assert whole[0]["TimeAxis:view_range"] == [{"start": None, "end": None}]
    query = whole[0]["ViewContents:query"]
    assert "/profile/masked" in query and "/profile/defects/**" in query  # type: ignore[operator]
    assert "- /profile/defects/below_alert" in query and "- /profile/defects/candidate_below_alert" in query  # type: ignore[operator]
    windowed = [v for v in views.values() if "TimeAxis:view_range" in v and v is not whole[0]]
    assert len(windowed) >= 5 and all(
        v["TimeAxis:view_range"] == [{"start": -150000, "end": 250000}] for v in windowed
    )
    logs = [
        v["TextLogRows:filter_by_log_level"] for v in views.values() if "TextLogRows:filter_by_log_level" in v
    ]
    assert logs == [EVENT_LEVELS_SHOWN] and "MINOR" not in EVENT_LEVELS_SHOWN
