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
  dead PID and removed by :func:`clean_stale` on the next run.

This module sits on the lowest floor (``schemas``) because ``ingest``,
``viz`` and ``trackforce`` all write; ``estimator`` never does.
"""

from __future__ import annotations

import contextlib
import ctypes
import os
import re
import shutil
import sys
import tempfile
from collections.abc import Iterator
from pathlib import Path

_TMP_RE = re.compile(r"^\.(?P<name>.+)\.(?:tmp|old)-(?P<pid>\d+)-[A-Za-z0-9_]+$")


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


def _remove(p: Path) -> None:
    try:
        if p.is_dir() and not p.is_symlink():
            shutil.rmtree(p, ignore_errors=True)
        else:
            p.unlink()
    except FileNotFoundError:
        pass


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
    fd, name = tempfile.mkstemp(prefix=_prefix(target), suffix=suffix, dir=target.parent)
    os.close(fd)
    tmp = Path(name)
    try:
        yield tmp
        os.replace(tmp, target)
    except BaseException:
        _remove(tmp)
        raise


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
    tmp = Path(tempfile.mkdtemp(prefix=_prefix(target), dir=target.parent))
    try:
        yield tmp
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
    except BaseException:
        _remove(tmp)
        raise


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
