"""The data contracts of trackforce: Arrow schemas of every Parquet table,
the MCAP channel schemas, and the project's exception family."""

from schemas.errors import (
    ChannelMapError,
    ConfigError,
    InputFileError,
    ParameterError,
    TrackforceError,
)

SCHEMA_VERSION = "1"

__all__ = [
    "SCHEMA_VERSION",
    "ChannelMapError",
    "ConfigError",
    "InputFileError",
    "ParameterError",
    "TrackforceError",
]
