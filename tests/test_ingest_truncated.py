"""Files a DAQ left cut short: ``ingest`` refuses them (exit 2, naming the file and
what was lost), ``ingest --best-effort`` keeps the complete records before the cut
and says how much was lost (group, channels, records, seconds) with exit 0.

MDF4: a logger (``samples.mdf4_logger``, the description first and the records
appended) killed with kill -9 mid-write, the same file finalised and then cut,
and asammdf's own layout (data first, description last) cut, which holds nothing
readable.  TDMS: one segment (channels one after the other), cut inside it; an
unmapped channel the cut shortened (TEMP) is left out, it does not cut the mapped
ones.  MCAP: the samples' writer killed with kill -9 inside a chunk, and its
finished file cut inside a chunk, inside a chunk's header, inside the summary and
inside the footer; bytes overwritten mid-file in a finished file (read on past the
damage; the loss counted from the summary) and in a killed one (no summary: the
loss is the span either side); a chunk's opcode byte overwritten (the stream
reader reads past it unnoticed: found against the summary's chunk indexes) and a
message's in a file without chunks (found by the summary's statistics count).
CSV: the last row cut short."""

from __future__ import annotations

import json
import shutil
import signal
import struct
import subprocess
import sys
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
from conftest import killed_when_ready
from test_ingest_fuzz import tdms_layout
from typer.testing import CliRunner

from samples.mdf4_logger import _records
from samples.simulate import SimConfig, synthesise_run
from trackforce.cli import app

ROOT = Path(__file__).parents[1]
LOGGER = SimConfig(speed_kmh=160.0, length_km=1.0, seed=3, format="mdf4")


def _ingest(raw: Path, out: Path, *extra: str) -> tuple[int, str, Path | None]:
    res = CliRunner().invoke(
        app,
        ["ingest", str(raw), "--map", str(raw.parent / "channels.toml"), "--out", str(out)]
        + ["--run-id", "cut", "--quiet", "--allow-no-overlap", *extra],
    )
    run = out / "runs" / "cut"
    return res.exit_code, res.output, run if run.exists() else None


def _refused_then_recovered(
    raw: Path, tmp: Path, *words: str, extra: tuple[str, ...] = (), refused: tuple[str, ...] = ()
) -> tuple[Path, list[str]]:
    """Refused (exit 2, one line naming the file and the words ``refused``), then
    read with best effort (exit 0, each of ``words`` in the warnings and the output)."""
    code, output, run = _ingest(raw, tmp / "strict", *extra)
    lines = [x for x in output.splitlines() if x.strip()]
    assert code == 2 and run is None and len(lines) == 1, output
    assert raw.name in lines[0] and "--best-effort" in lines[0], lines[0]
    for w in refused:
        assert w in lines[0], (w, lines[0])
    code, output, run = _ingest(raw, tmp / "camp", "--best-effort", *extra)
    assert code == 0 and run is not None, output
    warnings = json.loads((run / "run.json").read_text())["warnings"]
    for w in words:
        assert any(w in x for x in warnings) and w in output, (w, warnings)
    return run, warnings


def _simulated(tmp: Path, fmt: str, km: str, seed: str) -> Path:
    """The simulator's raw file of a run (with its channels.toml and reference.csv beside it)."""
    res = CliRunner().invoke(
        app, ["simulate", str(tmp / "sim"), "--format", fmt, "--length-km", km, "--seed", seed]
    )
    assert res.exit_code == 0, res.output
    return next((tmp / "sim").glob("recording.*"))


@pytest.fixture(scope="module")
def logged(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A whole logger file, closed (finalised)."""
    out = tmp_path_factory.mktemp("logger") / "whole"
    subprocess.run([sys.executable, "-m", "samples.mdf4_logger", str(out)], check=True, cwd=ROOT)
    return out


def test_a_logger_killed_mid_write_keeps_every_record_before_the_kill(tmp_path: Path) -> None:
    folder = tmp_path / "killed"
    args = ["-m", "samples.mdf4_logger", str(folder), "--pause-after-s", "8"]
    with killed_when_ready(args, "paused at 8 s") as proc:
        pass
    assert proc.returncode == -signal.SIGKILL
    raw = folder / "recording.mf4"
    assert raw.read_bytes()[:8] == b"UnFinMF "
    run, _w = _refused_then_recovered(
        raw, tmp_path, "unfinalised file", "channel group 'IWS' 8000 records read (to 7.999 s)"
    )
    data = synthesise_run(LOGGER)
    got = pq.read_table(run / "recording.parquet").column("Q_fR").to_numpy()
    assert got.size == 8000  # every IWS record before t = 8 s; the half record after it dropped
    np.testing.assert_array_equal(
        got, data.forces_kn["Q_fR"][:8000].astype(np.float32).astype(np.float64) * 1e3
    )


def test_a_closed_logger_file_cut_short_keeps_the_whole_records_before_the_cut(
    logged: Path, tmp_path: Path
) -> None:
    folder = tmp_path / "cut"
    shutil.copytree(logged, folder)
    raw = folder / "recording.mf4"
    whole = raw.read_bytes()
    cut = len(whole) // 2
    raw.write_bytes(whole[:cut])
    # the oracle: the logger's own records, in file order, after its description and DT header
    records = _records(synthesise_run(LOGGER))
    start = len(whole) - sum(len(r) for _t, r in records)
    ends = start + np.cumsum([len(r) for _t, r in records])
    iws = sum(1 for (_t, r), e in zip(records, ends, strict=True) if e <= cut and r[0] == 1)
    run, _w = _refused_then_recovered(
        raw, tmp_path, f"channel group 'IWS' {iws} records read", f"{21862 - iws} of its 21862 lost"
    )
    assert pq.read_table(run / "recording.parquet").num_rows == iws


def test_an_asammdf_file_cut_short_has_nothing_readable_and_says_why(tmp_path: Path) -> None:
    raw = _simulated(tmp_path, "mdf4", "0.5", "5")
    raw.write_bytes(raw.read_bytes()[: raw.stat().st_size * 6 // 10])
    code, output, run = _ingest(raw, tmp_path / "camp", "--best-effort")
    assert code == 2 and run is None, output
    assert "channel descriptions" in output and "nothing in it can be read" in output, output


def test_a_single_segment_tdms_cut_short_keeps_what_every_remaining_channel_has(tmp_path: Path) -> None:
    raw = _simulated(tmp_path, "tdms", "1", "3")
    whole = raw.read_bytes()
    layout = tdms_layout(whole, "IWS")  # Time, QFR, QFL, QRR, QRL, V, PULSES, TEMP
    v_start, v_end, n = layout.blocks[5]
    cut = (v_start + v_end) // 2 + 1  # inside V: PULSES, TEMP and the GPS group after it lost
    raw.write_bytes(whole[:cut])
    kept = layout.rows_before(cut)
    assert 0 < kept < n
    run, _w = _refused_then_recovered(
        raw,
        tmp_path,
        f"group 'IWS' kept {kept} samples per channel ({kept / 1000:.3f} s) of the {n}",
        "lost entirely: PULSES, TEMP",
        "group 'GPS' has no sample before the cut",
        "channel 'tacho' (column 'PULSES') left out",
    )
    table = pq.read_table(run / "recording.parquet")
    assert table.num_rows == kept and "tacho" not in table.column_names and "speed" in table.column_names
    assert not (run / "gnss.parquet").exists()
    # the run is usable: odometry from the speed
    res = CliRunner().invoke(app, ["estimate", str(run), "--model", "halfcoach3"])
    assert res.exit_code == 0, res.output


def test_a_cut_that_takes_a_wheel_force_is_refused_even_with_best_effort(tmp_path: Path) -> None:
    raw = _simulated(tmp_path, "tdms", "0.5", "4")
    whole = raw.read_bytes()
    qfr_start, qfr_end, _n = tdms_layout(whole, "IWS").blocks[1]
    raw.write_bytes(whole[: (qfr_start + qfr_end) // 2])
    code, output, run = _ingest(raw, tmp_path / "camp", "--best-effort")
    assert code == 2 and run is None, output
    assert "'Q_fL'" in output and "no sample before the cut" in output, output


def test_a_tdms_cut_in_an_unmapped_channel_keeps_every_mapped_sample(tmp_path: Path) -> None:
    raw = _simulated(tmp_path, "tdms", "0.5", "3")
    whole = raw.read_bytes()
    layout = tdms_layout(whole, "IWS")
    assert layout.names[-1] == "TEMP"  # unmapped (samples/writers.py), the group's last channel
    t_start, t_end, n = layout.blocks[-1]
    cut = (t_start + t_end) // 2 + 1
    raw.write_bytes(whole[:cut])
    temp = (cut - t_start) // layout.itemsizes[-1]
    assert 0 < temp < n and layout.rows_before(cut) == n
    run, _w = _refused_then_recovered(
        raw,
        tmp_path,
        f"group 'IWS' kept {n} samples per channel",
        f"unmapped, shorter, left out: TEMP ({temp} samples ({temp / 1000:.3f} s))",
        "group 'GPS' has no sample before the cut",
    )
    table = pq.read_table(run / "recording.parquet")
    assert table.num_rows == n and "TEMP" not in table.column_names
    data = synthesise_run(SimConfig(speed_kmh=160.0, length_km=0.5, seed=3, format="tdms"))
    np.testing.assert_array_equal(
        table.column("Q_fR").to_numpy(), data.forces_kn["Q_fR"].astype(np.float32).astype(np.float64) * 1e3
    )


@pytest.fixture(scope="module")
def mcap_sim(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return _simulated(tmp_path_factory.mktemp("mcap"), "mcap", "1", "3").parent


def _mcap_oracle(path: Path) -> tuple[list, dict[str, list[int]]]:
    """The whole file's chunk indexes (offset order) and each topic's log times, by the mcap library."""
    from mcap.reader import make_reader

    with path.open("rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None
        times: dict[str, list[int]] = {}
        for _s, ch, msg in reader.iter_messages(log_time_order=False):
            times.setdefault(ch.topic, []).append(msg.log_time)
    return sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset), times


def _cut_mcap(sim: Path, folder: Path, cut: int) -> Path:
    folder.mkdir()
    for name in ("channels.toml", "reference.csv"):
        shutil.copy(sim / name, folder / name)
    raw = folder / "recording.mcap"
    raw.write_bytes((sim / "recording.mcap").read_bytes()[:cut])
    return raw


def _inside_chunk(
    raw: Path, whole: Path, tmp: Path, k: int, *words: str, extra: tuple[str, ...] = ()
) -> None:
    """A file whose chunk ``k`` is cut: refused, then every message of the chunks
    before it, the cut chunk's span said as lost."""
    chunks, times = _mcap_oracle(whole)
    t0 = min(min(v) for v in times.values())
    end = chunks[k - 1].message_end_time
    kept = {t: sum(x <= end for x in v) for t, v in times.items()}
    lost = chunks[k]
    run, _w = _refused_then_recovered(
        raw,
        tmp,
        f"'/iws' {kept['/iws']} messages (0.000-{(end - t0) / 1e9:.3f} s)",
        f"'/gnss' {kept['/gnss']} messages",
        f"(messages logged {(lost.message_start_time - t0) / 1e9:.3f}-"
        f"{(lost.message_end_time - t0) / 1e9:.3f} s)",
        *words,
        extra=extra,
    )
    assert pq.read_table(run / "recording.parquet").num_rows == kept["/iws"] < len(times["/iws"])


#: an ``open`` for samples.writers (``w.open = Dying``) whose file, once it reaches byte
#: ``limit`` (a name the script defines), is flushed and its writer killed with kill -9
DYING_OPEN = """class Dying:
    def __init__(self, path, mode):
        self.f, self.n = open(path, mode), 0
    def write(self, b):
        if self.n + len(b) >= limit:
            self.f.write(b[: limit - self.n])
            self.f.flush()
            os.kill(os.getpid(), signal.SIGKILL)
        self.n += len(b)
        return self.f.write(b)
    def __getattr__(self, name):
        return getattr(self.f, name)
    def __enter__(self):
        return self
    def __exit__(self, *exc):
        self.f.close()
"""


def test_an_mcap_writer_killed_inside_a_chunk_keeps_every_message_of_the_chunks_before(
    mcap_sim: Path, tmp_path: Path
) -> None:
    chunks, _t = _mcap_oracle(mcap_sim / "recording.mcap")
    assert len(chunks) >= 3
    limit = chunks[1].chunk_start_offset + chunks[1].chunk_length // 3
    folder = tmp_path / "killed"
    folder.mkdir()
    for name in ("channels.toml", "reference.csv"):
        shutil.copy(mcap_sim / name, folder / name)
    raw = folder / "recording.mcap"
    # the samples' writer, its file dying at byte `limit`: what it wrote is flushed, then kill -9
    script = f"""
import os, signal
from pathlib import Path
import samples.writers as w
from samples.simulate import SimConfig, synthesise_run

limit = {limit}

{DYING_OPEN}
w.open = Dying
w.write_mcap(Path({str(raw)!r}), synthesise_run(SimConfig(length_km=1.0, seed=3, format="mcap")))
"""
    proc = subprocess.run([sys.executable, "-c", script], cwd=ROOT, capture_output=True, timeout=120)
    assert proc.returncode == -signal.SIGKILL, proc.stderr
    got = raw.read_bytes()
    assert len(got) == limit and got == (mcap_sim / "recording.mcap").read_bytes()[:limit]
    _inside_chunk(raw, mcap_sim / "recording.mcap", tmp_path, 1)


def test_an_mcap_cut_inside_a_chunk_keeps_every_message_of_the_chunks_before(
    mcap_sim: Path, tmp_path: Path
) -> None:
    chunks, _t = _mcap_oracle(mcap_sim / "recording.mcap")
    c = chunks[2]
    raw = _cut_mcap(mcap_sim, tmp_path / "in", c.chunk_start_offset + c.chunk_length * 2 // 3)
    _inside_chunk(raw, mcap_sim / "recording.mcap", tmp_path, 2, f"of its {c.chunk_length - 9} (")


def test_an_mcap_cut_found_after_earlier_chunks_were_written_is_still_refused(
    mcap_sim: Path, tmp_path: Path
) -> None:
    """Read in chunks of 2000 rows, the cut is found after several were written:
    refused all the same, no run left behind; with best effort the same rows."""
    chunks, _t = _mcap_oracle(mcap_sim / "recording.mcap")
    c = chunks[2]
    raw = _cut_mcap(mcap_sim, tmp_path / "in", c.chunk_start_offset + c.chunk_length // 2)
    _inside_chunk(raw, mcap_sim / "recording.mcap", tmp_path, 2, extra=("--chunk-rows", "2000"))


def _in_chunk(times: dict[str, list[int]], c: object) -> dict[str, int]:
    """Each topic's messages logged within chunk ``c``'s span (the writer logs in time order)."""
    a, b = c.message_start_time, c.message_end_time  # type: ignore[attr-defined]
    return {t: sum(a <= x <= b for x in v) for t, v in times.items()}


def test_an_mcap_with_bytes_overwritten_mid_file_keeps_every_chunk_before_and_after_and_counts_the_loss(
    mcap_sim: Path, tmp_path: Path
) -> None:
    """64 bytes zeroed in the middle of chunk 1 (of 3): refused; with best effort every
    message of chunks 0 and 2 kept (their log times exactly), the loss per topic as
    the summary's chunk and message indexes say, and the kept total."""
    whole = mcap_sim / "recording.mcap"
    chunks, times = _mcap_oracle(whole)
    t0 = min(min(v) for v in times.values())
    c = chunks[1]
    raw = _cut_mcap(mcap_sim, tmp_path / "in", whole.stat().st_size)
    data = bytearray(raw.read_bytes())
    mid = c.chunk_start_offset + c.chunk_length // 2
    data[mid : mid + 64] = bytes(64)
    raw.write_bytes(bytes(data))
    lost = _in_chunk(times, c)
    assert lost["/iws"] > 1000 and lost["/gnss"] > 10
    span = f"{(c.message_start_time - t0) / 1e9:.3f}-{(c.message_end_time - t0) / 1e9:.3f} s"
    gnss = [x for x in times["/gnss"] if not c.message_start_time <= x <= c.message_end_time]
    run, _w = _refused_then_recovered(
        raw,
        tmp_path,
        f"file damaged at bytes {c.chunk_start_offset}-{chunks[2].chunk_start_offset}",
        f"'/iws' {lost['/iws']} messages ({span})",
        f"'/gnss' {lost['/gnss']} messages",
        f"kept in all: '/iws' {len(times['/iws']) - lost['/iws']} messages",
        f"'/gnss' {len(gnss)} messages",
    )
    got = pq.read_table(run / "recording.parquet").column("time_ns").to_numpy()
    want = [x for x in times["/iws"] if not c.message_start_time <= x <= c.message_end_time]
    assert np.array_equal(got, np.asarray(want) - t0) and got[-1] > c.message_end_time - t0


def test_an_mcap_logger_killed_after_damage_mid_file_reads_on_past_it_without_a_summary(
    mcap_sim: Path, tmp_path: Path
) -> None:
    """The samples' writer with 100 kB chunks killed with kill -9 inside its 8th
    chunk, and bytes overwritten in its 4th: no summary to count the loss with, so
    each topic's loss is the span between its messages either side of the damage
    (the count at its mean interval); the chunks after the damage are kept, the
    cut chunk said as the last loss."""
    folder = tmp_path / "killed"
    folder.mkdir()
    for name in ("channels.toml", "reference.csv"):
        shutil.copy(mcap_sim / name, folder / name)
    raw, whole = folder / "recording.mcap", tmp_path / "whole.mcap"
    script = f"""
import functools, os, signal
from pathlib import Path
import mcap.writer
import samples.writers as w
from samples.simulate import SimConfig, synthesise_run

mcap.writer.Writer = functools.partial(mcap.writer.Writer, chunk_size=100_000)
data = synthesise_run(SimConfig(length_km=1.0, seed=3, format="mcap"))
w.write_mcap(Path({str(whole)!r}), data)
from mcap.reader import make_reader
with open({str(whole)!r}, "rb") as f:
    idx = sorted(make_reader(f).get_summary().chunk_indexes, key=lambda c: c.chunk_start_offset)
limit = idx[7].chunk_start_offset + idx[7].chunk_length // 2

{DYING_OPEN}
w.open = Dying
w.write_mcap(Path({str(raw)!r}), data)
"""
    proc = subprocess.run([sys.executable, "-c", script], cwd=ROOT, capture_output=True, timeout=120)
    assert proc.returncode == -signal.SIGKILL, proc.stderr
    chunks, times = _mcap_oracle(whole)
    got = bytearray(raw.read_bytes())
    cut = chunks[7].chunk_start_offset + chunks[7].chunk_length // 2
    assert len(chunks) >= 9 and len(got) == cut and bytes(got) == whole.read_bytes()[:cut]
    c = chunks[3]
    mid = c.chunk_start_offset + c.chunk_length // 2
    got[mid : mid + 32] = b"\xff" * 32
    raw.write_bytes(bytes(got))
    t0 = min(min(v) for v in times.values())
    lost = _in_chunk(times, c)
    before = max(x for x in times["/iws"] if x < c.message_start_time)
    after = min(x for x in times["/iws"] if x > c.message_end_time)
    end = chunks[6].message_end_time
    kept = sum(x <= end for x in times["/iws"]) - lost["/iws"]
    run, warnings = _refused_then_recovered(
        raw,
        tmp_path,
        f"file damaged at bytes {c.chunk_start_offset}-{chunks[4].chunk_start_offset}",
        "no readable summary",
        f"'/iws' the messages logged between {(before - t0) / 1e9:.3f} and {(after - t0) / 1e9:.3f} s "
        f"(about {lost['/iws']} at its mean interval before)",
        f"file truncated at byte {cut}",
        f"kept the complete messages before the cut: '/iws' {kept} messages",
        f"(messages logged {(chunks[7].message_start_time - t0) / 1e9:.3f}-",
    )
    assert len(warnings) == 2 and "damaged" in warnings[0] and "truncated" in warnings[1], warnings
    rows = pq.read_table(run / "recording.parquet").column("time_ns").to_numpy()
    want = [x - t0 for x in times["/iws"] if x <= end and not c.message_start_time <= x <= c.message_end_time]
    assert np.array_equal(rows, want)


def _opcode_overwritten(sim: Path, folder: Path, offset: int, op: int) -> Path:
    """A copy of the whole file with the byte at ``offset`` (a chunk's opcode, 0x06) set to ``op``."""
    raw = _cut_mcap(sim, folder, (sim / "recording.mcap").stat().st_size)
    data = bytearray(raw.read_bytes())
    assert data[offset] == 0x06
    data[offset] = op
    raw.write_bytes(bytes(data))
    return raw


@pytest.mark.parametrize("k", [1, 2], ids=["second chunk", "last chunk"])
def test_an_mcap_chunk_whose_opcode_is_overwritten_is_a_loss_counted_not_a_record_skipped_unseen(
    k: int, mcap_sim: Path, tmp_path: Path
) -> None:
    """Only the opcode byte of chunk ``k`` (of 3) zeroed: the stream reader reads past
    it as a record of an unknown type and raises nothing.  Checked against the
    summary's chunk indexes, it is damage: refused naming the chunk's offset and
    each topic's loss (the messages the whole file holds in that chunk); with best
    effort every other message kept (their log times exactly) and the same loss."""
    whole = mcap_sim / "recording.mcap"
    chunks, times = _mcap_oracle(whole)
    assert len(chunks) == 3
    c = chunks[k]
    raw = _opcode_overwritten(mcap_sim, tmp_path / "in", c.chunk_start_offset, 0x00)
    t0 = min(min(v) for v in times.values())
    lost = _in_chunk(times, c)
    assert lost["/iws"] > 1000 and lost["/gnss"] > 10
    kept = {t: len(v) - lost[t] for t, v in times.items()}
    span = f"{(c.message_start_time - t0) / 1e9:.3f}-{(c.message_end_time - t0) / 1e9:.3f} s"
    words = (
        f"file damaged at byte {c.chunk_start_offset}: the chunk the summary's chunk index puts there "
        f"({c.chunk_length} bytes) was not read (its record has opcode 0x00",
        f"'/iws' {lost['/iws']} messages ({span})",
        f"'/gnss' {lost['/gnss']} messages",
        f"kept in all: '/iws' {kept['/iws']} messages",
        f"'/gnss' {kept['/gnss']} messages",
    )
    run, warnings = _refused_then_recovered(raw, tmp_path, *words, refused=words)
    assert len([w for w in warnings if "damaged" in w]) == 1, warnings
    meta = json.loads((run / "run.json").read_text())
    assert meta["tables"]["gnss"]["rows"] == kept["/gnss"]
    got = pq.read_table(run / "recording.parquet").column("time_ns").to_numpy()
    want = [x - t0 for x in times["/iws"] if not c.message_start_time <= x <= c.message_end_time]
    assert got.size == kept["/iws"] and np.array_equal(got, want)


@pytest.mark.parametrize(
    ("k", "op"),
    [(0, 0x05), (1, 0x0E), (2, 0x0C), (2, 0xFF)],
    ids=["first chunk as a message", "second as a summary offset", "last as metadata", "last unknown"],
)
def test_an_mcap_chunk_opcode_overwritten_with_any_opcode_loses_that_chunk_alone_and_says_so(
    k: int, op: int, mcap_sim: Path, tmp_path: Path
) -> None:
    """The reader on its own, the opcode byte of chunk ``k`` set to another record's
    (the first chunk, which holds the channel records, read as a message record; the
    last read as a metadata record, which fails with no chunk after it): each
    topic's messages kept plus its loss as said is the file's count, one loss line."""
    from ingest.readers import mcap_reader

    chunks, times = _mcap_oracle(mcap_sim / "recording.mcap")
    c = chunks[k]
    raw = _opcode_overwritten(mcap_sim, tmp_path / "in", c.chunk_start_offset, op)
    src = mcap_reader.read(raw, None)  # type: ignore[arg-type]
    lost = _in_chunk(times, c)
    assert len(src.losses) == 1, src.losses
    said = src.losses[0].split("kept in all")[0]
    at = c.chunk_start_offset
    assert said.startswith((f"file damaged at byte {at}:", f"file damaged at bytes {at}-")), said
    for topic, v in times.items():
        clock = src.groups[topic].clock_ns
        assert clock is not None and clock.size == len(v) - lost[topic]
        assert f"'{topic}' {lost[topic]} messages (" in said, (topic, said)
    if k == 0:  # the file's first message was in it: seconds still from there
        assert f"'/iws' {lost['/iws']} messages (0.000-" in said, said


def test_an_mcap_chunk_whose_length_runs_over_the_next_chunk_keeps_itself_and_counts_the_next_as_lost(
    mcap_sim: Path, tmp_path: Path
) -> None:
    """The second chunk's record length grown to end where the third ends: the stream
    reader reads the second whole and skips the third as its padding, no error.  The
    second is kept (found by its sizes and span, not its end), the third said lost."""
    from ingest.readers import mcap_reader

    chunks, times = _mcap_oracle(mcap_sim / "recording.mcap")
    b, c = chunks[1], chunks[2]
    raw = _cut_mcap(mcap_sim, tmp_path / "in", (mcap_sim / "recording.mcap").stat().st_size)
    data = bytearray(raw.read_bytes())
    end = c.chunk_start_offset + c.chunk_length
    struct.pack_into("<Q", data, b.chunk_start_offset + 1, end - b.chunk_start_offset - 9)
    raw.write_bytes(bytes(data))
    src = mcap_reader.read(raw, None)  # type: ignore[arg-type]
    lost = _in_chunk(times, c)
    assert len(src.losses) == 1, src.losses
    said = src.losses[0].split("kept in all")[0]
    assert said.startswith(f"file damaged at byte {c.chunk_start_offset}: ") and "ran over it" in said, said
    for topic, v in times.items():
        clock = src.groups[topic].clock_ns
        assert clock is not None and clock.size == len(v) - lost[topic]
        assert f"'{topic}' {lost[topic]} messages (" in said, (topic, said)


def test_an_unchunked_mcap_with_a_message_read_past_unnoticed_says_fewer_than_its_statistics(
    tmp_path: Path,
) -> None:
    """No chunk indexes to check against: a message's opcode zeroed in a file written
    without chunks is found by the summary's statistics count (refused, then read)."""
    from mcap.writer import Writer

    folder = tmp_path / "flat"
    folder.mkdir()
    raw = folder / "recording.mcap"
    with raw.open("wb") as f:
        w = Writer(f, use_chunking=False)
        w.start()
        sid = w.register_schema("s", "jsonschema", b"{}")
        cid = w.register_channel("/iws", "json", sid)
        for i in range(200):
            w.add_message(cid, i * 1_000_000, json.dumps({"Q_fR": 1.0 + i}).encode(), i * 1_000_000)
        w.finish()
    data = bytearray(raw.read_bytes())
    first = data.find(b'{"Q_fR": 101.0}')  # the 101st message: its record's opcode 31 bytes before
    assert data[first - 31] == 0x05
    data[first - 31] = 0x00
    raw.write_bytes(bytes(data))
    from ingest.readers import mcap_reader

    src = mcap_reader.read(raw, None)  # type: ignore[arg-type]
    clock = src.groups["/iws"].clock_ns
    assert clock is not None and clock.size == 199
    assert len(src.losses) == 1 and "'/iws' 1 of its 200 messages (read 199)" in src.losses[0], src.losses


@pytest.mark.parametrize("where", ["chunk header", "summary", "footer"])
def test_an_mcap_cut_in_a_chunk_header_or_its_summary_or_footer_is_refused_then_read(
    where: str, mcap_sim: Path, tmp_path: Path
) -> None:
    whole = mcap_sim / "recording.mcap"
    chunks, times = _mcap_oracle(whole)
    size = whole.stat().st_size
    data = whole.read_bytes()
    assert data[-8 - 29] == 0x02  # the footer record: opcode, length, summary start, ...
    (summary_start,) = struct.unpack_from("<Q", data, size - 8 - 29 + 9)
    cut = {
        "chunk header": chunks[1].chunk_start_offset + 10,
        "summary": (summary_start + size - 8 - 29) // 2,
        "footer": size - 10,
    }[where]
    raw = _cut_mcap(mcap_sim, tmp_path / "in", cut)
    if where == "chunk header":
        end = chunks[0].message_end_time
        n_iws = sum(x <= end for x in times["/iws"])
        words = [f"'/iws' {n_iws} messages", "(a chunk cut in its header)"]
    else:
        n_iws = len(times["/iws"])
        words = [f"'/iws' {n_iws} messages", f"'/gnss' {len(times['/gnss'])} messages", "no message lost"]
    run, _w = _refused_then_recovered(raw, tmp_path, f"file truncated at byte {cut}", *words)
    assert pq.read_table(run / "recording.parquet").num_rows == n_iws


def test_an_mcap_cut_inside_its_first_chunk_has_nothing_to_keep(mcap_sim: Path, tmp_path: Path) -> None:
    chunks, _t = _mcap_oracle(mcap_sim / "recording.mcap")
    raw = _cut_mcap(mcap_sim, tmp_path / "in", chunks[0].chunk_start_offset + 100)
    code, output, run = _ingest(raw, tmp_path / "camp", "--best-effort")
    assert code == 2 and run is None and len(output.strip().splitlines()) == 1, output
    assert "before the first complete message" in output, output


def test_a_csv_whose_last_row_is_cut_is_refused_then_read_without_it(tmp_path: Path) -> None:
    raw = _simulated(tmp_path, "csv", "0.2", "3")
    lines = raw.read_bytes().splitlines(keepends=True)
    raw.write_bytes(b"".join(lines[:-1]) + lines[-1][:15])  # the logger died mid-row
    run, _w = _refused_then_recovered(raw, tmp_path, f"the last line (line {len(lines)}), cut short")
    assert pq.read_table(run / "recording.parquet").num_rows == len(lines) - 2
