"""Bad maps and RAW paths are said for what they are: one line, exit 2, never
a traceback; file contents are quoted at most as a short escaped excerpt."""

from __future__ import annotations

import os
from pathlib import Path

import pytest
from conftest import assert_cli_refuses  # noqa: E402

from ingest.channel_map import MAX_CHANNELS, MAX_MAP_BYTES


@pytest.fixture(scope="module")
def sim(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from samples.simulate import SimConfig, simulate_run

    d = tmp_path_factory.mktemp("badpaths")
    simulate_run(d, SimConfig(length_km=0.1, seed=2, format="csv"))
    return d


def _ingest(sim: Path, tmp: Path, raw: Path | None = None, cmap: Path | None = None) -> list[str]:
    return [
        "ingest",
        str(raw or sim / "recording.csv"),
        "--map",
        str(cmap or sim / "channels.toml"),
        "--out",
        str(tmp / "camp"),
    ]


def _special(tmp: Path, kind: str) -> Path:
    if kind == "fifo":
        p = tmp / "fifo"
        os.mkfifo(p)
        return p
    if kind == "loop":
        (tmp / "a").symlink_to(tmp / "b")
        (tmp / "b").symlink_to(tmp / "a")
        return tmp / "a"
    if kind == "folder":
        return tmp
    if kind == "broken":
        (tmp / "dangling").symlink_to(tmp / "nowhere")
        return tmp / "dangling"
    return Path("/dev/zero")


SPECIAL = {
    "fifo": "a FIFO (named pipe)",
    "loop": "symlink loop",
    "zero": "a character device",
    "folder": "a folder",
    "broken": "broken symlink",
}


@pytest.mark.parametrize("kind", list(SPECIAL))
def test_a_raw_path_that_is_no_regular_file_is_said_for_what_it_is(
    sim: Path, tmp_path: Path, kind: str
) -> None:
    assert_cli_refuses(_ingest(sim, tmp_path, raw=_special(tmp_path, kind)), "raw file", SPECIAL[kind])


@pytest.mark.parametrize("kind", list(SPECIAL))
def test_a_map_path_that_is_no_regular_file_is_said_for_what_it_is(
    sim: Path, tmp_path: Path, kind: str
) -> None:
    # a FIFO as the map would block a read forever: it must be refused before
    assert_cli_refuses(_ingest(sim, tmp_path, cmap=_special(tmp_path, kind)), "channel map", SPECIAL[kind])


@pytest.mark.parametrize(
    ("content", "words"),
    [
        (b"[source]\n\xff\xfe = 1\n", ["not UTF-8", "0xff", "offset 9"]),
        (("a = " + "[" * 5000 + "]" * 5000 + "\n").encode(), ["nested too deeply"]),
        (b"#" + b"x" * MAX_MAP_BYTES + b"\n", ["the limit is", str(MAX_MAP_BYTES)]),
        (
            (
                "[channels]\n"
                + "".join(f'x{i} = {{ column = "V", unit = "m/s" }}\n' for i in range(MAX_CHANNELS + 1))
            ).encode(),
            [f"{MAX_CHANNELS + 1} channels", f"the limit is {MAX_CHANNELS}"],
        ),
        (b'[source]\nencoding = "utf-16"\n', ["not a utf-16 text file"]),
        (b'[source]\nencoding = "rot13"\n', ["'rot13' is not a known text encoding"]),
    ],
    ids=["not-utf8", "deep", "huge", "many-channels", "utf-16", "rot13"],
)
def test_a_bad_map_file_is_one_line(sim: Path, tmp_path: Path, content: bytes, words: list[str]) -> None:
    m = tmp_path / "map.toml"
    base = (sim / "channels.toml").read_bytes()
    if content.startswith(b"[source]\nencoding"):  # the simulator's map, its reference left out
        base = b"\n".join(ln for ln in base.splitlines() if not ln.startswith(b"file ="))
        content = base.replace(b"[source]\n", content, 1)
    m.write_bytes(content)
    assert_cli_refuses(_ingest(sim, tmp_path, cmap=m), *words)


def test_a_file_named_as_reference_that_is_no_table_is_not_quoted(sim: Path, tmp_path: Path) -> None:
    secret = tmp_path / "shadow"
    secret.write_text("root:$6$SECRETHASHSECRETHASH:19000:0:99999:7:::\nbin:*:19000:0:99999:7:::\n")
    m = tmp_path / "map.toml"
    m.write_text(
        (sim / "channels.toml")
        .read_text()
        .replace('file = "reference.csv"', f"file = {str(secret)!r}".replace("'", '"'))
    )
    res_words = ["reference chainage", "holds no ','"]
    assert_cli_refuses(_ingest(sim, tmp_path, cmap=m), *res_words)
    from typer.testing import CliRunner

    from trackforce.cli import app

    out = CliRunner().invoke(app, _ingest(sim, tmp_path, cmap=m)).output
    assert "SECRET" not in out and "19000" not in out and "$6$" not in out


def test_file_content_in_a_message_is_a_short_escaped_excerpt(sim: Path, tmp_path: Path) -> None:
    raw = tmp_path / "recording.csv"
    lines = (sim / "recording.csv").read_text().splitlines()
    cells = lines[5].split(",")
    cells[1] = "x" * 5000 + "\x1b[31m"
    lines[5] = ",".join(cells)
    raw.write_text("\n".join(lines) + "\n")
    from typer.testing import CliRunner

    from trackforce.cli import app

    res = CliRunner().invoke(app, _ingest(sim, tmp_path, raw=raw))
    assert res.exit_code == 2, res.output
    assert len(res.output) < 400 and "\x1b" not in res.output and "xxx..." in res.output, res.output


def test_file_too_large_names_the_run_folder_and_is_exit_3(sim: Path, tmp_path: Path) -> None:
    import resource
    import subprocess
    import sys

    def limit() -> None:
        resource.setrlimit(resource.RLIMIT_FSIZE, (16 << 10, 16 << 10))

    cmd = [sys.executable, "-c", "from trackforce.cli import app; app()", *_ingest(sim, tmp_path), "--quiet"]
    res = subprocess.run(cmd, capture_output=True, text=True, preexec_fn=limit, timeout=120)
    lines = [x for x in res.stderr.splitlines() if x.strip()]
    # the system refused (3), not a bad input (2): the input is not at fault
    assert res.returncode == 3 and len(lines) == 1, res.stderr
    assert "runs/recording" in lines[0] and "File too large" in lines[0], lines[0]
    assert "file-size limit" in lines[0] and "the input is not at fault" in lines[0], lines[0]
    assert not any((tmp_path / "camp").rglob("*.parquet"))


def _map_with(sim: Path, tmp: Path, old: str, new: str) -> Path:
    m = tmp / "map.toml"
    text = (sim / "channels.toml").read_text()
    assert old in text
    m.write_text(text.replace(old, new, 1))
    return m


def test_a_reference_whose_first_line_is_a_secret_with_commas_is_not_quoted(
    sim: Path, tmp_path: Path
) -> None:
    """A map someone else wrote may name any file as its reference: of a first line
    that has the delimiter, only the names close to the wanted column are quoted."""
    secret = tmp_path / "creds.csv"
    secret.write_text("password=hunter2,token=ABCDEFGHIJKLMNOPQRSTUVWXYZ0123456789abcdef\n1,2\n")
    m = _map_with(sim, tmp_path, 'file = "reference.csv"', f'file = "{secret}"')
    assert_cli_refuses(
        _ingest(sim, tmp_path, cmap=m), "mapped column 'KM' not found", "2 columns", "none is close"
    )
    from typer.testing import CliRunner

    from trackforce.cli import app

    out = CliRunner().invoke(app, _ingest(sim, tmp_path, cmap=m)).output
    assert "hunter2" not in out and "ABCDEF" not in out, out
    # a real typo still gets its answer
    (tmp_path / "ref.csv").write_text((sim / "reference.csv").read_text().replace("KM", "km", 1))
    m = _map_with(sim, tmp_path, 'file = "reference.csv"', f'file = "{tmp_path / "ref.csv"}"')
    assert_cli_refuses(_ingest(sim, tmp_path, cmap=m), "mapped column 'KM' not found", "closest: km")


@pytest.mark.parametrize(
    ("old", "new", "words"),
    [
        ("Q_fR = {", '"Q\\u0000fR" = {', ["channel name 'Q\\x00fR'", "control"]),
        ("Q_fR = {", '"' + "x" * 5000 + '" = {', ["is 5000 characters", "the limit is 128"]),
        ("Q_fR = {", '"Q\\u001b[2JfR" = {', ["channel name 'Q\\x1b[2JfR'", "control"]),
    ],
    ids=["nul", "5000-chars", "escape-sequence"],
)
def test_a_channel_name_that_cannot_be_a_column_is_refused_in_one_short_line(
    sim: Path, tmp_path: Path, old: str, new: str, words: list[str]
) -> None:
    from typer.testing import CliRunner

    from trackforce.cli import app

    m = _map_with(sim, tmp_path, old, new)
    assert_cli_refuses(_ingest(sim, tmp_path, cmap=m), *words)
    out = CliRunner().invoke(app, _ingest(sim, tmp_path, cmap=m)).output
    assert len(out) < 400 and "\x1b" not in out and "\x00" not in out, out


def test_a_map_with_a_utf8_byte_order_mark_is_read(sim: Path, tmp_path: Path) -> None:
    from typer.testing import CliRunner

    from trackforce.cli import app

    m = tmp_path / "map.toml"
    m.write_bytes(b"\xef\xbb\xbf" + (sim / "channels.toml").read_bytes())
    (tmp_path / "reference.csv").write_bytes((sim / "reference.csv").read_bytes())
    res = CliRunner().invoke(app, [*_ingest(sim, tmp_path, cmap=m), "--quiet"])
    assert res.exit_code == 0, res.output


@pytest.mark.skipif(not Path("/proc/self/mem").exists(), reason="Linux /proc")
def test_a_read_error_names_the_file(sim: Path, tmp_path: Path) -> None:
    """/proc/self/mem reads as EIO at offset 0: exit 3 (the system refused), naming it."""
    import subprocess
    import sys

    m = _map_with(sim, tmp_path, 'file = "reference.csv"', 'file = "/proc/self/mem"')
    res = subprocess.run(
        [str(Path(sys.executable).parent / "trackforce"), *_ingest(sim, tmp_path, cmap=m)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    lines = [x for x in res.stderr.splitlines() if x.strip()]
    assert res.returncode == 3 and len(lines) == 1, res.stderr
    assert lines[0].startswith("error: /proc/self/mem: Input/output error"), lines[0]


def test_a_column_mapped_to_many_channels_is_refused(sim: Path, tmp_path: Path) -> None:
    """Under the channel limit, 990 channels of one column would still be 990 copies of it
    (4 GB per 2^19-row chunk): a column is mapped once."""
    many = "".join(f'x{i} = {{ column = "V", unit = "m/s" }}\n' for i in range(990))
    m = _map_with(sim, tmp_path, "[channels]\n", "[channels]\n" + many)
    assert_cli_refuses(
        _ingest(sim, tmp_path, cmap=m),
        "channel 'x1'",
        "'x0' and 'x1' both read column 'V'",
        "map each column once",
    )
