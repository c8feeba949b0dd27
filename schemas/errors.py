"""One exception family for the whole project.

Every error a user can cause (a bad file, a bad channel map, a bad
parameter) is a :class:`TrackforceError`; the CLI turns it into a one-line
message and exit code 2.  Each subclass also derives from the matching
builtin so that library users can catch ``ValueError`` as usual.
"""

from __future__ import annotations

from pathlib import Path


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
        self.problem = problem
        self.file = str(file) if file is not None else None
        self.channel = channel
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
