"""One reader module per raw format, each with ``detect``, ``iter_read``,
``read`` and its capabilities (the :class:`~ingest.readers.base.Reader`
protocol), collected in :data:`READERS`.  Detection looks at the content first (magic
bytes), the extension second; ``format`` in the channel map overrides."""

from __future__ import annotations

from pathlib import Path

from ingest.readers import csv_reader, mcap_reader, mdf4_reader, tdms_reader
from ingest.readers.base import Reader, refuse_compressed
from schemas.errors import InputFileError

READERS: dict[str, Reader] = {
    "tdms": tdms_reader,
    "mdf4": mdf4_reader,
    "mcap": mcap_reader,
    "csv": csv_reader,
}


def _head(path: Path) -> bytes:
    """The file's first 4 KiB, for the detectors."""
    try:
        with path.open("rb") as f:
            return f.read(4096)
    except OSError as exc:
        raise InputFileError(f"cannot read: {exc.strerror}", file=path) from None


def reader_for(path: Path, forced: str | None) -> Reader:
    """The reader for ``path``: ``forced`` if given, otherwise detected."""
    if forced is not None:
        if forced not in READERS:
            raise InputFileError(
                f"format '{forced}' has no reader (available: {', '.join(READERS)})", file=path
            )
        # a binary format's signature is unambiguous: a map that names another
        # format is wrong (a reader's own error would mislead: "line 5: 2 fields")
        head = _head(path)
        refuse_compressed(head, path)
        signed = next((f for f in READERS if f != "csv" and READERS[f].detect(head, path)), None)
        if signed is not None and signed != forced:
            raise InputFileError(
                f"the map's [source] format is '{forced}' but the file is {signed} (its signature); "
                f'write format = "{signed}", or leave format out to detect it',
                file=path,
            )
        return READERS[forced]
    head = _head(path)
    if not head:
        raise InputFileError("file is empty", file=path)
    refuse_compressed(head, path)
    # content first: binary formats' magic bytes are unambiguous, and CSV's
    # detector accepts any text; the extension only breaks a tie
    for fmt in sorted(READERS, key=lambda n: n == "csv"):
        if READERS[fmt].detect(head, path):
            return READERS[fmt]
    raise InputFileError(
        f"cannot tell the format (tried {', '.join(READERS)}); set [source] format", file=path
    )
