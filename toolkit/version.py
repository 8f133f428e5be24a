"""The tool version written into every file topotraj produces."""

from importlib.metadata import PackageNotFoundError, version

try:
    TOOL_VERSION = version("topotraj")
except PackageNotFoundError:  # running from a source tree that is not installed
    TOOL_VERSION = "0+unknown"
