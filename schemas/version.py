"""The installed trackforce version, for provenance (read from the package
metadata so that no layer has to import the application shell)."""

from importlib.metadata import PackageNotFoundError, version

try:
    TRACKFORCE_VERSION = version("trackforce")
except PackageNotFoundError:  # running from a source tree that is not installed
    TRACKFORCE_VERSION = "0+unknown"
