"""What a path the user named turns out to be, said plainly before it is read.

A FIFO would block a read forever, ``/dev/zero`` never ends, a symlink loop
is not "not found": each is refused with what it is.
"""

from __future__ import annotations

import errno
import os
import stat
from pathlib import Path

from schemas.errors import InputFileError


def regular_file(
    path: Path, what: str, error: type[InputFileError] | type[Exception] = InputFileError
) -> int:
    """Check that ``path`` is a readable regular file; return its size in bytes.

    ``what`` names it in the message ("raw file", "channel map", ...);
    ``error`` is the TrackforceError subclass to raise.
    """
    try:
        st = os.stat(path)
    except OSError as exc:
        if exc.errno == errno.ELOOP:
            problem = f"{what} is a symlink loop (too many levels of symbolic links)"
        elif exc.errno == errno.ENOENT:
            problem = f"{what} not found" + (" (a broken symlink)" if os.path.islink(path) else "")
        elif exc.errno == errno.EACCES:
            problem = f"{what} cannot be read: permission denied"
        else:
            problem = f"{what} cannot be read: {exc.strerror or exc}"
        raise error(problem, file=path) from None  # type: ignore[call-arg]
    kinds = [
        (stat.S_ISDIR, "a folder"),
        (stat.S_ISFIFO, "a FIFO (named pipe)"),
        (stat.S_ISCHR, "a character device"),
        (stat.S_ISBLK, "a block device"),
        (stat.S_ISSOCK, "a socket"),
    ]
    for test, name in kinds:
        if test(st.st_mode):
            raise error(f"{what} is {name}, not a regular file", file=path)  # type: ignore[call-arg]
    if not os.access(path, os.R_OK):
        raise error(f"{what} cannot be read: permission denied", file=path)  # type: ignore[call-arg]
    return int(st.st_size)
