"""trackforce: railway track geometry from instrumented-wheelset forces."""

from schemas.version import TRACKFORCE_VERSION as __version__

__all__ = ["__version__"]
