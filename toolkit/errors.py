"""Error types of topotraj.

Every error a user can cause carries one sentence that names the file, topic or frame and says what to
do. The CLI prints ``str(error)`` on one line and exits non-zero; it never shows a traceback for these.
"""

from __future__ import annotations


class TopotrajError(Exception):
    """Base class: a problem with the user's input or set-up, with an actionable message."""


class InputFormatError(TopotrajError):
    """A file could not be parsed (malformed CSV, GeoJSON, KML, GPX, OSM, OXTS...)."""


class MapError(TopotrajError):
    """A topometric map is unusable: too few points, mixed UTM zones, no route between points."""


class SourceError(TopotrajError):
    """A recording could not be read (missing folders, no pose, no LiDAR...)."""


class StoreError(TopotrajError):
    """A shard store is missing, incomplete or has a schema version this tool does not know."""


class ConfigError(TopotrajError):
    """A configuration value is inconsistent (e.g. a grid whose extent is not a multiple of its cell)."""
