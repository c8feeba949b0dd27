"""The one atomic writer: a unique temporary beside the target, then a rename.

Every file or folder trackforce writes goes through :func:`atomic_file` or
:func:`atomic_dir`, so a reader never sees a half-written output and a
failed command leaves nothing behind:

- the temporary is created exclusively (``O_EXCL`` via :mod:`tempfile`) in
  the target's own folder, with an unpredictable name that says who writes
  it (``.NAME.tmp-PID-HOST_HOSTHASH_BOOT_START_XXXXXXXX``: the PID, the host
  name and a hash of it and of the PID namespace, this boot's id and the
  process's start time), so a
  symlink planted at a guessable name is never followed and two writers
  never share one;
- on success it is renamed over the target (``os.replace``: atomic on one
  file system; a symlink at the target is replaced, not followed);
- on any failure (an exception, a full disk, Ctrl-C) the temporary is
  removed;
- a temporary left by a process that died (kill -9) is removed by
  :func:`clean_stale`, which every write calls on its target's folder first,
  so the next run cleans up; only what is provably dead: written on this
  host (name and hash), and either in an earlier boot, or by a PID that is
  gone or now belongs to a process that started at another time (a reused
  PID).  Temporaries of another host (shared storage: NFS, a cluster) and of
  live processes are left alone, and :func:`stale_report` says which;
  names without a host (earlier versions) cannot be proven dead either;
- the output gets the permissions an ordinary ``open`` would give it
  (0666 / 0777 less the umask), not the temporary's private 0600 / 0700;
- an ``OSError`` while writing (a full disk, a file-size limit) names the
  target, not the temporary.

:func:`locked` serialises two writers of one target (two ingests of one run
at the same moment): the second waits until the first is done.

This module sits on the lowest floor (``schemas``) because ``ingest``,
``viz`` and ``trackforce`` all write; ``estimator`` never does.
"""

from __future__ import annotations

import contextlib
import ctypes
import fcntl
import hashlib
import os
import re
import shutil
import socket
import sys
import tempfile
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

# .NAME.tmp-PID-RANDOM[SUFFIX] (atomic_file's suffix: ".png" for matplotlib); every
# temporary of this module, and of its earlier versions, has this shape
_TMP_RE = re.compile(r"^\.(?P<name>.+)\.(?:tmp|old)-(?P<pid>\d+)-[A-Za-z0-9_]+(?:\.[A-Za-z0-9_]+)?$")
# today's: the writer's identity before the random part (tempfile's: [a-z0-9_])
_WRITER_RE = re.compile(
    r"^\.(?P<name>.+)\.(?:tmp|old)-(?P<pid>\d+)-(?P<host>[A-Za-z0-9]+)_(?P<hash>[0-9a-f]{6})_"
    r"(?P<boot>[0-9a-f]{6})_(?P<start>\d+)_[A-Za-z0-9_]+(?:\.[A-Za-z0-9_]+)?$"
)
_LOCK_RE = re.compile(r"^\.(?P<name>.+)\.lock$")


def _umask() -> int:
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def _host() -> tuple[str, str]:
    """This host's name as a temporary's name may hold it (letters and digits,
    at most 24) and a hash of the whole name and of this PID namespace (two
    containers of one host, sharing its name and a volume, see different
    PIDs), so two hosts or namespaces never look alike."""
    name = socket.gethostname()
    try:
        ns = os.readlink("/proc/self/ns/pid")
    except OSError:
        ns = ""
    short = re.sub(r"[^A-Za-z0-9]", "", name)[:24] or "host"
    return short, hashlib.sha256(f"{name}\0{ns}".encode("utf-8", "surrogateescape")).hexdigest()[:6]


def _boot_id() -> str:
    """This boot's id (Linux), hashed short; ``000000`` where the system has none."""
    try:
        raw = Path("/proc/sys/kernel/random/boot_id").read_text().strip()
    except OSError:
        return "000000"
    return hashlib.sha256(raw.encode()).hexdigest()[:6]


def _start_time(pid: int) -> int | None:
    """When process ``pid`` started, in clock ticks since boot (``/proc/PID/stat``
    field 22); None if there is no such process or the system does not say."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_bytes()
    except OSError:
        return None
    try:  # the command name (field 2) may hold spaces and parentheses: split after its last ')'
        return int(stat[stat.rindex(b")") + 2 :].split()[19])
    except (ValueError, IndexError):
        return None


def writer_tag() -> str:
    """Who writes this process's temporaries: ``PID-HOST_HOSTHASH_BOOT_START``."""
    host, digest = _host()
    return f"{os.getpid()}-{host}_{digest}_{_boot_id()}_{_start_time(os.getpid()) or 0}"


def _prefix(target: Path) -> str:
    return f".{target.name}.tmp-{writer_tag()}_"


def pid_alive(pid: int) -> bool:
    """True if process ``pid`` exists on this host (this process included)."""
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # alive, owned by someone else
        return True
    return True


def is_temporary(path: Path) -> bool:
    """True if ``path``'s name is one of this module's temporaries."""
    return _TMP_RE.match(path.name) is not None


def why_alive(name: str) -> str | None:
    """None if the temporary called ``name`` is provably dead on this host;
    else why it must be left alone (another host, a live process, ...)."""
    m = _WRITER_RE.match(name)
    if m is None:
        return "no host in its name (written by an earlier trackforce): it may be another host's"
    host, digest = _host()
    if (m.group("host"), m.group("hash")) != (host, digest):
        return (
            f"written on another host ({m.group('host')}) or PID namespace: shared storage, "
            "its writer may be alive there"
        )
    if m.group("boot") != _boot_id():
        return None  # this host has rebooted since: its writer is gone
    pid, start = int(m.group("pid")), int(m.group("start"))
    if not pid_alive(pid):
        return None
    now = _start_time(pid)
    if start and now is not None and now != start:
        return None  # the PID was reused by a process that started later
    return f"its writer (PID {pid}) is running"


@dataclass(frozen=True)
class StaleReport:
    """What :func:`stale_report` did in a folder: temporaries removed, and
    those left with the reason (another host's, a live writer's)."""

    removed: list[Path]
    left: list[tuple[Path, str]]

    def describe(self) -> str:
        """One line about what was left, for a user; empty if nothing was."""
        if not self.left:
            return ""
        shown = "; ".join(f"{p.name}: {why}" for p, why in self.left[:3])
        more = f"; and {len(self.left) - 3} more" if len(self.left) > 3 else ""
        return (
            f"left {len(self.left)} temporar{'y' if len(self.left) == 1 else 'ies'} in {self.left[0][0].parent} "
            f"that may not be dead ({shown}{more}); remove by hand what you know is dead"
        )


def stale_report(folder: Path) -> StaleReport:
    """Remove the temporaries in ``folder`` that are provably dead on this host
    (:func:`why_alive`) and the lock files nobody holds; say what was left."""
    removed: list[Path] = []
    left: list[tuple[Path, str]] = []
    try:
        entries = list(folder.iterdir())
    except OSError:
        return StaleReport(removed, left)
    for p in entries:
        if _LOCK_RE.match(p.name):
            if _remove_unheld_lock(p):
                removed.append(p)
            continue
        if _TMP_RE.match(p.name) is None:
            continue
        why = why_alive(p.name)
        if why is not None:
            left.append((p, why))
            continue
        try:
            if p.is_dir() and not p.is_symlink():
                shutil.rmtree(p)
            else:
                p.unlink()
            removed.append(p)
        except OSError:
            pass
    return StaleReport(removed, left)


def clean_stale(folder: Path) -> list[Path]:
    """Remove the temporaries in ``folder`` that are provably dead on this
    host (see :func:`stale_report`); returns the paths removed."""
    return stale_report(folder).removed


def _remove_unheld_lock(lock: Path) -> bool:
    """Remove a lock file nobody holds (its holder was killed); True if removed."""
    try:
        fd = os.open(lock, os.O_RDWR | os.O_NOFOLLOW | os.O_CLOEXEC)
    except OSError:
        return False
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        os.close(fd)
        return False  # held: a writer is at work
    try:
        if same_file(fd, lock):
            lock.unlink()
            return True
        return False
    finally:
        os.close(fd)


def same_file(fd: int, path: Path) -> bool:
    """True if ``path`` (not followed) is still the file open at ``fd``."""
    try:
        st = os.stat(path, follow_symlinks=False)
    except FileNotFoundError:
        return False
    own = os.fstat(fd)
    return (st.st_ino, st.st_dev) == (own.st_ino, own.st_dev)


@contextlib.contextmanager
def locked(target: Path, *, on_wait: Callable[[], None] | None = None) -> Iterator[None]:
    """Hold an exclusive lock on ``target`` (a file or folder that may not
    exist yet) while the body runs; a second holder waits here until the
    first is done (``on_wait()`` is called once if it has to wait).

    The lock is ``flock`` on ``.NAME.lock`` beside ``target``, released by
    the kernel when its holder dies (kill -9 included); the holder removes
    the file when done, and a waiter that finds the file replaced takes the
    new one, so there is never more than one holder.

    Examples
    --------
    >>> with locked(Path("campaign/runs/r1")):  # doctest: +SKIP
    ...     ...  # check whether r1 exists, write it
    """
    target = Path(target)
    lock = target.parent / f".{target.name}.lock"
    waited = False
    while True:
        fd = os.open(lock, os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW | os.O_CLOEXEC, 0o600)
        try:
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                if on_wait is not None and not waited:
                    on_wait()
                waited = True
                fcntl.flock(fd, fcntl.LOCK_EX)
            if same_file(fd, lock):
                break
        except BaseException:
            os.close(fd)
            raise
        os.close(fd)  # the previous holder removed the file under us: lock the new one
    try:
        yield
    finally:
        with contextlib.suppress(FileNotFoundError):
            lock.unlink()
        os.close(fd)


def _named(exc: OSError, tmp: Path, target: Path) -> OSError:
    """``exc`` naming ``target`` where it named the temporary (or nothing)."""
    if exc.errno is None or (exc.filename is not None and not str(exc.filename).startswith(str(tmp))):
        return exc
    return OSError(exc.errno, exc.strerror or str(exc), str(target))


def _remove(p: Path) -> None:
    try:
        if p.is_dir() and not p.is_symlink():
            shutil.rmtree(p, ignore_errors=True)
        else:
            p.unlink()
    except FileNotFoundError:
        pass


@contextlib.contextmanager
def _removed_on_failure(tmp: Path, target: Path) -> Iterator[None]:
    """Remove ``tmp`` if the body fails; an OSError is re-raised naming ``target``."""
    try:
        yield
    except OSError as exc:
        _remove(tmp)
        named = _named(exc, tmp, target)
        if named is exc:
            raise
        raise named from exc
    except BaseException:
        _remove(tmp)
        raise


FAULT_PAUSE_ENV = "TRACKFORCE_FAULT_PAUSE_S"


def _fault_pause() -> None:
    """Fault-test hook: hold a finished temporary for ``$TRACKFORCE_FAULT_PAUSE_S``
    seconds before its rename, so that a kill -9 test lands mid-write for
    certain even where the write itself takes microseconds (a VEHICLE.toml).
    Unset (always, outside tests/test_faults.py) it costs one dict lookup."""
    pause = os.environ.get(FAULT_PAUSE_ENV)
    if pause:
        import time

        time.sleep(float(pause))


@contextlib.contextmanager
def atomic_file(target: Path, *, suffix: str = "") -> Iterator[Path]:
    """Yield a fresh, empty temporary file beside ``target``; rename it on success.

    ``suffix`` is appended to the temporary's name for writers that pick the
    format by extension (matplotlib: ``suffix=".png"``).

    Examples
    --------
    >>> with atomic_file(Path("out.json")) as tmp:  # doctest: +SKIP
    ...     tmp.write_text("{}")
    """
    target = Path(target)
    clean_stale(target.parent)
    fd, name = tempfile.mkstemp(prefix=_prefix(target), suffix=suffix, dir=target.parent)
    tmp = Path(name)
    with _removed_on_failure(tmp, target):
        os.fchmod(fd, 0o666 & ~_umask())
        os.close(fd)
        yield tmp
        _fault_pause()
        os.replace(tmp, target)


@contextlib.contextmanager
def scratch_dir(target: Path) -> Iterator[Path]:
    """Yield a fresh, private temporary folder beside ``target`` for the
    intermediate files of its write (named like every temporary here, so a
    killed writer's is cleaned like the others); removed however the block
    ends; an ``OSError`` in it names ``target``.

    Examples
    --------
    >>> with scratch_dir(Path("replay.rrd")) as parts, atomic_file(Path("replay.rrd")) as tmp:  # doctest: +SKIP
    ...     ...  # write parts/*, merge them into tmp
    """
    target = Path(target)
    clean_stale(target.parent)
    try:
        tmp = Path(tempfile.mkdtemp(prefix=_prefix(target), dir=target.parent))
    except OSError as exc:
        raise OSError(exc.errno, exc.strerror or str(exc), str(target)) from exc
    try:
        with _removed_on_failure(tmp, target):
            yield tmp
    finally:
        _remove(tmp)


_RENAME_EXCHANGE = 2
_AT_FDCWD = -100


def _exchange(a: Path, b: Path) -> bool:
    """Swap two paths in one atomic step (Linux ``renameat2(RENAME_EXCHANGE)``).

    Returns False where the system or the file system cannot (the caller
    falls back to two renames)."""
    if not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        fn = libc.renameat2
    except (OSError, AttributeError):
        return False
    fn.argtypes = [ctypes.c_int, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_uint]
    return fn(_AT_FDCWD, os.fsencode(a), _AT_FDCWD, os.fsencode(b), _RENAME_EXCHANGE) == 0


@contextlib.contextmanager
def atomic_dir(target: Path, *, replace: bool = False) -> Iterator[Path]:
    """Yield a fresh, empty temporary folder beside ``target``; rename it on success.

    With ``replace=True`` an existing ``target`` is swapped out: on Linux in
    one atomic exchange (a reader or a kill -9 sees the old folder or the new
    one, never none), elsewhere by moving it aside and renaming the new one
    in; the old one is then removed.  Otherwise an existing
    ``target`` makes the final rename fail with ``FileExistsError`` and the
    temporary is removed.
    """
    target = Path(target)
    clean_stale(target.parent)
    tmp = Path(tempfile.mkdtemp(prefix=_prefix(target), dir=target.parent))
    with _removed_on_failure(tmp, target):
        os.chmod(tmp, 0o777 & ~_umask())
        yield tmp
        _fault_pause()
        if target.exists() or target.is_symlink():
            if not replace:
                raise FileExistsError(f"{target} already exists")
            if _exchange(tmp, target):  # one atomic step: tmp now holds the old folder
                shutil.rmtree(tmp, ignore_errors=True)
            else:  # two renames: for an instant there is no target
                trash = Path(
                    tempfile.mkdtemp(prefix=f".{target.name}.old-{writer_tag()}_", dir=target.parent)
                )
                os.replace(target, trash / "old")
                os.replace(tmp, target)
                shutil.rmtree(trash, ignore_errors=True)
        else:
            os.replace(tmp, target)


def write_bytes(target: Path, data: bytes) -> Path:
    """Write ``data`` to ``target`` atomically."""
    with atomic_file(target) as tmp:
        tmp.write_bytes(data)
    return target


def write_text(target: Path, text: str, encoding: str = "utf-8") -> Path:
    """Write ``text`` to ``target`` atomically."""
    with atomic_file(target) as tmp:
        tmp.write_text(text, encoding=encoding)
    return target
