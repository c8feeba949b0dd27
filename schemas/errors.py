"""One exception family for the whole project.

Every error a user can cause (a bad file, a bad channel map, a bad
parameter) is a :class:`TrackforceError`; the CLI turns it into a one-line
message and exit code 2.  Each subclass also derives from the matching
builtin so that library users can catch ``ValueError`` as usual.
"""

from __future__ import annotations

import re
from pathlib import Path

MAX_PROBLEM_CHARS = 600  # a message is one line a person reads, not a dump
_CONTROL = re.compile(r"[\x00-\x1f\x7f-\x9f\u2028\u2029]")


def _escape(text: str) -> str:
    return _CONTROL.sub(lambda m: m.group().encode("unicode_escape").decode("ascii"), text)


def excerpt(value: object, limit: int = 40) -> str:
    """A short, escaped excerpt of text read from a file, for a message:
    control characters escaped, at most ``limit`` characters (``...`` marks a cut).

    >>> excerpt("root:$6$abcdefghijklmnopqrstuvwxyz0123456789:19000:0:99999")
    'root:$6$abcdefghijklmnopqrstuvwxyz012...'
    >>> excerpt("a\\tb\\n")
    'a\\\\tb\\\\n'
    """
    text = _escape(str(value))
    return text if len(text) <= limit else text[: limit - 3] + "..."


def excerpt_list(values: object, limit: int = 12) -> str:
    """Up to ``limit`` items, each an :func:`excerpt`, comma-separated, with the count of the rest."""
    items = list(values)  # type: ignore[call-overload]
    shown = ", ".join(excerpt(v) for v in items[:limit])
    return shown + (f", ... ({len(items) - limit} more)" if len(items) > limit else "")


class TrackforceError(Exception):
    """Base of every error caused by the user's input or parameters."""

    def __init__(
        self,
        problem: str,
        *,
        file: str | Path | None = None,
        channel: str | None = None,
        position: str | None = None,
    ) -> None:
        # one line, bounded: whatever a caller put in (an exception's text,
        # a cell of a file) cannot break the one-line contract
        problem = _escape(problem)
        if len(problem) > MAX_PROBLEM_CHARS:
            problem = problem[: MAX_PROBLEM_CHARS - 3] + "..."
        self.problem = problem
        self.file = _escape(str(file)) if file is not None else None
        self.channel = excerpt(channel, 240) if channel is not None else None  # names from files, bounded
        self.position = position
        super().__init__(self.one_line())

    def one_line(self) -> str:
        """``file: channel 'X': position: problem`` with the absent parts left out."""
        parts = []
        if self.file:
            parts.append(self.file)
        if self.channel:
            parts.append(f"channel '{self.channel}'")
        if self.position:
            parts.append(self.position)
        parts.append(self.problem)
        return ": ".join(parts)


class InputFileError(TrackforceError, ValueError):
    """A raw, reference or run file that cannot be read as promised."""


class ChannelMapError(TrackforceError, ValueError):
    """A channel map (TOML) that is malformed or does not match its file."""


class ConfigError(TrackforceError, ValueError):
    """Bad command-line or configuration values."""


class ParameterError(TrackforceError, ValueError):
    """Model or filter parameters outside their valid range."""
