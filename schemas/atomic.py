"""The one atomic writer: a unique temporary beside the target, then a rename.

Every file or folder trackforce writes goes through :func:`atomic_file` or
:func:`atomic_dir`, so a reader never sees a half-written output and a
failed command leaves nothing behind:

- the temporary is created exclusively (``O_EXCL`` via :mod:`tempfile`) in
  the target's own folder, with an unpredictable name that carries the
  writer's PID (``.NAME.tmp-PID-XXXXXXXX``), so a symlink planted at a
  guessable name is never followed and two writers never share one;
- on success it is renamed over the target (``os.replace``: atomic on one
  file system; a symlink at the target is replaced, not followed);
- on any failure (an exception, a full disk, Ctrl-C) the temporary is
  removed;
- a temporary left by a process that died (kill -9) is recognised by its
  dead PID and removed by :func:`clean_stale`, which every write calls on
  its target's folder first: the next run cleans up;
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
import os
import re
import shutil
import sys
import tempfile
from collections.abc import Callable, Iterator
from pathlib import Path

# .NAME.tmp-PID-RANDOM[SUFFIX] (atomic_file's suffix: ".png" for matplotlib)
_TMP_RE = re.compile(r"^\.(?P<name>.+)\.(?:tmp|old)-(?P<pid>\d+)-[A-Za-z0-9_]+(?:\.[A-Za-z0-9_]+)?$")
_LOCK_RE = re.compile(r"^\.(?P<name>.+)\.lock$")


def _umask() -> int:
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def _prefix(target: Path) -> str:
    return f".{target.name}.tmp-{os.getpid()}-"


def _pid_alive(pid: int) -> bool:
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


def clean_stale(folder: Path) -> list[Path]:
    """Remove the temporaries in ``folder`` whose writing process is dead.

    Returns the paths removed. Temporaries of live processes (another
    command writing right now) are left alone.
    """
    removed: list[Path] = []
    try:
        entries = list(folder.iterdir())
    except OSError:
        return removed
    for p in entries:
        if _LOCK_RE.match(p.name):
            if _remove_unheld_lock(p):
                removed.append(p)
            continue
        m = _TMP_RE.match(p.name)
        if m is None or _pid_alive(int(m.group("pid"))):
            continue
        try:
            if p.is_dir() and not p.is_symlink():
                shutil.rmtree(p)
            else:
                p.unlink()
            removed.append(p)
        except OSError:
            pass
    return removed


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
        if _same_file(fd, lock):
            lock.unlink()
            return True
        return False
    finally:
        os.close(fd)


def _same_file(fd: int, path: Path) -> bool:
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
            if _same_file(fd, lock):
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
                trash = Path(tempfile.mkdtemp(prefix=f".{target.name}.old-{os.getpid()}-", dir=target.parent))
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
