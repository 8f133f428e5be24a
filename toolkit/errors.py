"""Error types of topotraj.

Every error a user can cause carries one sentence that names the file, topic or frame and says what to
do. The CLI prints ``str(error)`` on one line and exits non-zero; it never shows a traceback for these.
"""

from __future__ import annotations

import errno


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


class NoSamplesError(StoreError):
    """Stores hold no usable sample (unlabelled, too short, no LiDAR…): eval, label and train say why."""


class ConfigError(TopotrajError):
    """A configuration value is inconsistent (e.g. a grid whose extent is not a multiple of its cell)."""


class ModelError(TopotrajError):
    """A predictor's output is unusable (non-finite waypoints or probabilities)."""


class OutputError(TopotrajError):
    """An output could not be written: the disk is full, the file system read-only, the folder not writable."""


_OUTPUT_WHY = {
    errno.ENOSPC: ("no space is left on the device", "free space there or write elsewhere"),
    errno.EDQUOT: ("the disk quota is used up", "free space there or write elsewhere"),
    errno.EFBIG: ("the file grew beyond what the file system allows", "write elsewhere"),
    errno.EROFS: ("the file system is read-only", "write to a writable folder"),
    errno.EACCES: ("permission is denied", "write to a folder you may write to"),
    errno.EPERM: ("the operation is not permitted", "write to a folder you may write to"),
}


def output_error(path, err: OSError, option: str = "") -> OutputError:
    """One line for ``err`` raised while writing ``path``: what happened, in words, and what to do
    (``option``: the flag that chose ``path``, named in the advice, e.g. "-o")."""
    num = err.errno or 0
    why, todo = _OUTPUT_WHY.get(num, (reason(err, 160), "check the folder and write elsewhere"))
    code = f", {errno.errorcode[num]}" if num in errno.errorcode else ""
    flag = f" (pass another {option})" if option else ""
    return OutputError(f"cannot write {path}: {why}{code}; {todo}{flag}")


def reason(err: BaseException, limit: int = 240) -> str:
    """``Type: message`` of an exception on one line, at most ``limit`` characters of message (a type
    definition that a library quotes whole is cut); the type alone where the message is empty."""
    text = " ".join(str(err).split()).rstrip(".")
    if len(text) > limit:
        text = text[: limit - 1].rstrip() + "…"
    return f"{type(err).__name__}: {text}" if text else type(err).__name__


def read_bytes(path, what: str, error: type[TopotrajError] = InputFormatError) -> bytes:
    """The bytes of ``path``; ``error`` naming the file and ``what`` it should be when it is missing, a folder
    or unreadable."""
    from pathlib import Path

    path = Path(path)
    try:
        return path.read_bytes()
    except FileNotFoundError:
        raise error(f"{path} does not exist; pass {what}") from None
    except IsADirectoryError:
        raise error(f"{path} is a folder; pass {what}") from None
    except OSError as e:
        raise error(f"{path} cannot be read ({reason(e)}); pass {what}") from None


def read_text(path, what: str, error: type[TopotrajError] = InputFormatError) -> str:
    """The UTF-8 text of ``path`` (a BOM is dropped); as :func:`read_bytes`, and ``error`` when it is not text."""
    try:
        return read_bytes(path, what, error).decode("utf-8-sig")
    except UnicodeDecodeError as e:
        raise error(f"{path} is not text (byte {e.start} is not UTF-8); pass {what}") from None


class StorageError(StoreError):
    """Object storage cannot be used: an unreachable endpoint, a missing bucket, refused credentials."""
