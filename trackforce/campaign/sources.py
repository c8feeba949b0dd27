"""Raw and reference files named by URL in a campaign manifest (fsspec).

A manifest may name a run's raw files and its reference by URL
(``s3://bucket/2026/run1.tdms``, ``gcs://...``, ``abfs://...``,
``file:///...``, or any protocol fsspec knows, with its package installed:
``s3fs``, ``gcsfs``, ``adlfs``).  The worker that ingests the run copies
such a file to its own temporary folder, hashes and ingests the copy, and
removes it; outputs are written to the campaign folder, which must be a
file system the workers share (the atomic renames need one).  A URL whose
size and version (ETag, else modification time) are those recorded with
its sha256 is not downloaded again to decide that nothing changed.
Channel maps stay local files (they are small and belong with the campaign).
"""

from __future__ import annotations

import contextlib
import shutil
import tempfile
from collections.abc import Iterator
from pathlib import Path, PurePosixPath
from typing import Any

from schemas.errors import ConfigError, InputFileError


def is_url(name: str) -> bool:
    return "://" in name


def _fs(url: str) -> tuple[Any, str]:
    import fsspec

    try:
        return fsspec.core.url_to_fs(url)
    except ImportError as exc:  # the protocol's package is not installed
        raise ConfigError(f"cannot open {url}: {exc}") from None
    except ValueError as exc:  # an unknown protocol
        raise ConfigError(f"cannot open {url}: {exc}") from None


def url_problem(url: str) -> str | None:
    """Why ``url`` cannot be a campaign input (None: it names an existing file)."""
    try:
        fs, path = _fs(url)
        if not fs.exists(path):
            return "not found"
        if fs.isdir(path):
            return "is a folder, not a file"
    except ConfigError as exc:
        return exc.problem
    except OSError as exc:  # credentials, network
        return f"cannot be reached: {exc}"
    return None


def url_stat(url: str) -> tuple[int, str]:
    """(size in bytes, a version string: the ETag if the store gives one, else the modification time)."""
    fs, path = _fs(url)
    try:
        info = fs.info(path)
    except FileNotFoundError:
        raise InputFileError("not found", file=url) from None
    version = next(
        (
            str(info[k])
            for k in ("ETag", "etag", "md5Hash", "mtime", "LastModified", "updated", "created")
            if info.get(k)
        ),
        "",
    )
    return int(info.get("size") or 0), version


@contextlib.contextmanager
def local_copy(url: str) -> Iterator[Path]:
    """``url`` copied into a fresh temporary folder of this worker, under its own
    file name (readers pick the format by suffix); removed afterwards."""
    fs, path = _fs(url)
    folder = Path(tempfile.mkdtemp(prefix="trackforce-src-"))
    try:
        local = folder / (PurePosixPath(path).name or "source")
        try:
            with fs.open(path, "rb") as src, local.open("wb") as dst:
                shutil.copyfileobj(src, dst, 1 << 22)
        except FileNotFoundError:
            raise InputFileError("not found", file=url) from None
        yield local
    finally:
        shutil.rmtree(folder, ignore_errors=True)
