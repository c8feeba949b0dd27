"""Where a replay goes: an ``.rrd`` file, a spawned viewer, a served web
viewer, or a running viewer / server at a URL.  One recording per run
(application id ``trackforce``, recording id = run id), so that the runs of
a campaign sit side by side in one file or one viewer on the same chainage.
"""

from __future__ import annotations

import errno
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from schemas.atomic import atomic_file, scratch_dir
from schemas.errors import TrackforceError
from viz.replay.entities import APP_ID, TIMELINE
from viz.replay.send import chainage_index

LOCALHOST = "127.0.0.1"


def open_stream(run_id: str) -> rr.RecordingStream:
    # a fixed recording id and no automatic properties keep the file's content deterministic
    return rr.RecordingStream(APP_ID, recording_id=run_id, send_properties=False)


def rerun_cli() -> str:
    """The ``rerun`` executable that came with the SDK (beside this Python, else on PATH)."""
    here = Path(sys.executable).with_name("rerun")
    found = str(here) if here.exists() else shutil.which("rerun")
    if not found:
        raise TrackforceError("the rerun executable (from rerun-sdk) was not found beside Python nor on PATH")
    return found


# the longest a flush of Rerun's encoder may take before it is an error (it
# encodes in memory: seconds for a long run; a hang is a bug, not a wait)
FLUSH_TIMEOUT_S = 120.0


def _write_whole(path: Path, data: bytes) -> None:
    """``data`` to ``path`` by our own write: a full disk is an OSError naming ``path``."""
    with open(path, "wb") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())


@contextmanager
def rrd_file(
    path: Path, run_ids: Sequence[str], blueprint: rrb.Blueprint
) -> Iterator[dict[str, rr.RecordingStream]]:
    """Streams that write one ``.rrd`` holding one recording per run id; the
    file appears (atomically) when the block ends without error.

    Rerun encodes each recording into memory (a binary stream, flushed with a
    timeout) and the bytes are written here: a full disk or a file-size limit
    is an ``OSError`` naming the file, never a hang or a traceback in Rerun's
    file-writer thread (its ``save`` sink's flush fails or waits on a full
    disk).  The encoded recording is held in memory once (~0.4 MB per km)."""
    streams: dict[str, rr.RecordingStream] = {}
    binaries: dict[str, rr.BinaryStream] = {}
    encoded: dict[str, bytes] = {}
    try:
        for run_id in run_ids:
            streams[run_id] = rec = open_stream(run_id)
            binaries[run_id] = rr.binary_stream(recording=rec)
            rec.send_blueprint(blueprint, make_active=False, make_default=True)
        yield streams
        for run_id in run_ids:
            encoded[run_id] = binaries[run_id].read(flush=True, flush_timeout_sec=FLUSH_TIMEOUT_S) or b""
    finally:
        for rec in streams.values():
            rec.disconnect()
    if len(run_ids) == 1:
        with atomic_file(path) as tmp:
            _write_whole(tmp, encoded[run_ids[0]])
        return
    # several recordings: one file each in a temporary folder beside the target, then merged
    with scratch_dir(path) as parts:
        for i, run_id in enumerate(run_ids):
            _write_whole(parts / f"{i:04d}.rrd", encoded.pop(run_id))
        with atomic_file(path) as tmp:
            merged = subprocess.run(
                [rerun_cli(), "rrd", "merge", *sorted(str(p) for p in parts.glob("*.rrd")), "-o", str(tmp)],
                capture_output=True,
                text=True,
            )
            if merged.returncode != 0:
                raise _merge_error(merged.returncode, merged.stderr, path)


_ANSI = re.compile(r"\x1b\[[0-9;]*m")  # the colours of Rerun's log lines

# how Rust's std::io::Error ends its message: "No space left on device (os error 28)"
_OS_ERROR = re.compile(r"\(os error (\d+)\)")


def _merge_error(returncode: int, stderr: str, path: Path) -> Exception:
    """``rerun rrd merge`` failed: the system's refusal (a full disk, a
    file-size limit: SIGXFSZ) as the ``OSError`` it was, naming ``path``;
    anything else a TrackforceError."""
    # killed by SIGXFSZ: -25 from the process itself, 231 from rerun's Python launcher
    # (its sys.exit of the child's -25), 153 = 128 + 25 from a shell
    if returncode in (-signal.SIGXFSZ, 256 - signal.SIGXFSZ, 128 + signal.SIGXFSZ):
        return OSError(errno.EFBIG, os.strerror(errno.EFBIG), str(path))
    m = _OS_ERROR.search(stderr)
    if m is not None:
        code = int(m.group(1))
        return OSError(code, os.strerror(code), str(path))
    return TrackforceError(f"rerun rrd merge failed: {stderr.strip()[-400:]}", file=path)


@dataclass
class Live:
    """Streams connected to a viewer (spawned, served or at a URL); keep this
    object alive for as long as the data must stay available (``serve``)."""

    streams: dict[str, rr.RecordingStream]
    grpc_url: str
    web_url: str | None = None
    viewer_url: str | None = None  # a viewer whose time cursor we may set
    notes: list[str] = field(default_factory=list)
    server: subprocess.Popen[bytes] | None = None  # ``serve``: the server process, stopped by close()

    def flush(self) -> None:
        for rec in self.streams.values():
            rec.flush()

    def close(self) -> None:
        for rec in self.streams.values():
            rec.flush()
            rec.disconnect()
        if self.server is not None:
            _stop(self.server)

    def set_cursor(self, chainage_m: float | None) -> None:
        """Put a spawned viewer's time cursor at ``chainage_m`` (the blueprint cannot, in Rerun 0.41)."""
        if chainage_m is None or self.viewer_url is None:
            return
        try:
            from rerun.experimental import ViewerClient

            at = int(chainage_index(np.array([chainage_m]))[0])
            ViewerClient.connect(self.viewer_url).set_time(TIMELINE, sequence=at, play_state="paused")
        except Exception as exc:  # an experimental API: the replay is there, only the cursor stays put
            self.notes.append(f"could not move the viewer's cursor ({type(exc).__name__}: {exc})")


def spawn(run_ids: Sequence[str], blueprint: rrb.Blueprint, *, port: int = 9876) -> Live:
    """A native viewer, spawned (or reused if one listens on ``port``)."""
    # the SDK looks for the viewer on PATH; the one installed with it sits beside this Python
    where = str(Path(rerun_cli()).parent)
    if where not in os.environ.get("PATH", "").split(os.pathsep):
        os.environ["PATH"] = where + os.pathsep + os.environ.get("PATH", "")
    streams = {}
    for run_id in run_ids:
        rec = open_stream(run_id)
        rec.spawn(port=port, default_blueprint=blueprint)
        streams[run_id] = rec
    url = f"rerun+http://{LOCALHOST}:{port}/proxy"
    return Live(streams, url, viewer_url=url)


def connect(run_ids: Sequence[str], blueprint: rrb.Blueprint, url: str) -> Live:
    """A running viewer or server at ``url`` (``rerun+http://HOST:PORT/proxy``)."""
    streams = {}
    for run_id in run_ids:
        rec = open_stream(run_id)
        rec.connect_grpc(url, default_blueprint=blueprint)
        streams[run_id] = rec
    return Live(streams, url)


#: how long a starting server may take to listen before it is an error
SERVER_START_S = 30.0
_WILDCARDS = ("0.0.0.0", "::", "")


def _die_with_parent() -> None:
    """In the server's child process: the kernel kills it when trackforce dies
    (kill -9 included), so that no server outlives the command."""
    if not sys.platform.startswith("linux"):  # prctl is Linux's; elsewhere close() alone stops it
        return
    import ctypes

    PR_SET_PDEATHSIG = 1
    ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGKILL)


def _stop(proc: subprocess.Popen[bytes]) -> None:
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def _listening(host: str, port: int) -> bool:
    import socket

    try:
        with socket.create_connection((host, port), timeout=0.5):
            return True
    except OSError:
        return False


def serve(
    run_ids: Sequence[str], blueprint: rrb.Blueprint, *, grpc_port: int, web_port: int, host: str = LOCALHOST
) -> Live:
    """A gRPC server holding the recordings and a web viewer connected to it,
    both listening on ``host`` only (default: this machine, 127.0.0.1;
    ``0.0.0.0`` or ``::`` every interface).

    The server is a ``rerun --serve-web --bind HOST`` process (the SDK's own
    server listens on every interface and takes no address in Rerun 0.41).
    It keeps what it was sent (up to its memory limit) for every viewer that
    connects later; :meth:`Live.close` stops it, and it dies with this process.
    """
    import tempfile
    from urllib.parse import quote

    import rerun_cli as sdk_cli

    exe = Path(sdk_cli.__file__).with_name("rerun")  # the binary itself: its launcher would outlive a kill
    if not exe.exists():
        exe = Path(rerun_cli())
    local = LOCALHOST if host in _WILDCARDS else host  # where this process reaches the server
    for port in (grpc_port, web_port):
        if _listening(local, port):
            raise TrackforceError(
                f"port {port} on {local} is taken (another viewer or server?): choose another"
            )
    log = tempfile.TemporaryFile()
    cmd = [str(exe), "--serve-web", "--bind", host, "--port", str(grpc_port)]
    cmd += ["--web-viewer-port", str(web_port), "--server-memory-limit", "2GiB"]
    proc = subprocess.Popen(
        cmd, stdin=subprocess.DEVNULL, stdout=log, stderr=log, preexec_fn=_die_with_parent
    )
    deadline = time.monotonic() + SERVER_START_S
    while proc.poll() is not None or not (_listening(local, grpc_port) and _listening(local, web_port)):
        if proc.poll() is not None or time.monotonic() > deadline:
            _stop(proc)
            log.seek(0)
            tail = log.read().decode(errors="replace").strip().splitlines()[-1:] or ["(no output)"]
            raise TrackforceError(
                f"the Rerun server on {host} (gRPC port {grpc_port}, web port {web_port}) did not start: "
                f"{_ANSI.sub('', tail[0])[-300:]}"
            )
        time.sleep(0.1)
    log.close()
    shown = socket_name() if host in _WILDCARDS else host  # where a viewer elsewhere reaches it
    grpc_url = f"rerun+http://{local}:{grpc_port}/proxy"
    streams = {}
    try:
        for run_id in run_ids:
            rec = open_stream(run_id)
            rec.connect_grpc(grpc_url, default_blueprint=blueprint)
            streams[run_id] = rec
    except BaseException:
        _stop(proc)
        raise
    public_grpc = f"rerun+http://{shown}:{grpc_port}/proxy"
    web_url = f"http://{shown}:{web_port}/?url={quote(public_grpc, safe='')}"
    return Live(streams, public_grpc, web_url=web_url, server=proc)


def socket_name() -> str:
    """This machine's name, for a URL that other machines open."""
    import socket

    return socket.getfqdn() or socket.gethostname()
