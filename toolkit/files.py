"""Small file utilities shared by every writer: content hashes, atomic replacement, writer locks, and
writes that fail in one line (a full disk, a read-only folder) with nothing half-written left behind."""

from __future__ import annotations

import errno
import fcntl
import hashlib
import json
import math
import os
import shutil
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Callable, Iterator

from .errors import output_error


def sha256_file(path: Path | str) -> str:
    """Hex SHA-256 of a file's bytes, read in 1 MiB blocks."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def temporary_name(path: Path) -> Path:
    """``.<name>.tmp-<pid>`` beside ``path``: where an atomic write goes before its rename."""
    return path.with_name(f".{path.name}.tmp-{os.getpid()}")


def make_parents(path: Path | str) -> list[Path]:
    """Create the missing folders above ``path``; returns those it created, outermost first (for
    :func:`remove_made`). Raises ``OSError`` as ``mkdir`` does."""
    missing = [d for d in Path(path).parents if not d.exists()][::-1]
    for d in missing:
        d.mkdir(exist_ok=True)
    return missing


def remove_made(dirs: list[Path]) -> None:
    """Remove the folders :func:`make_parents` created, innermost first, where they are still empty."""
    for d in reversed(dirs):
        try:
            d.rmdir()
        except OSError:  # not empty (someone else's file), or already gone
            pass


def discard(path: Path | str) -> None:
    """Remove a file or folder tree a failed write left, quietly: on a read-only or full file system
    removing can fail too (then nothing was made there), and the error being reported is the write's."""
    path = Path(path)
    try:
        if path.is_dir() and not path.is_symlink():
            shutil.rmtree(path, ignore_errors=True)
        else:
            path.unlink(missing_ok=True)
    except OSError:
        pass


WRITE_ERRNOS = frozenset({errno.ENOSPC, errno.EDQUOT, errno.EROFS, errno.EFBIG})
"""Errors only a write can cause (a read of an input never raises these)."""


@contextmanager
def writing(path: Path | str, option: str = "", only_write_errors: bool = False) -> Iterator[None]:
    """An ``OSError`` inside (ENOSPC, EROFS, EACCES, …) becomes one :class:`OutputError` line naming
    ``path`` (and ``option``, the flag that chose it). ``only_write_errors``: convert only
    :data:`WRITE_ERRNOS`, for work that reads inputs too. Cleaning up is the caller's part."""
    try:
        yield
    except OSError as e:
        if only_write_errors and e.errno not in WRITE_ERRNOS:
            raise
        raise output_error(path, e, option) from None


def atomic_write_bytes(path: Path | str, data: bytes, option: str = "") -> Path:
    """Write ``data`` to ``path`` through a temporary file in the same folder, then rename. On failure
    the temporary file is removed, ``path`` is unchanged and an :class:`OutputError` names it."""
    path = Path(path)
    tmp = temporary_name(path)
    made: list[Path] = []
    try:
        with writing(path, option):
            made = make_parents(path)
            with open(tmp, "wb") as f:
                f.write(data)
            os.replace(tmp, path)
    except BaseException:
        discard(tmp)
        remove_made(made)
        raise
    return path


def atomic_write_text(path: Path | str, text: str, option: str = "") -> Path:
    """:func:`atomic_write_bytes` of ``text`` as UTF-8."""
    return atomic_write_bytes(path, text.encode("utf-8"), option)


def json_safe(obj: Any) -> Any:
    """``obj`` with every non-finite float (NaN, ±inf) replaced by None, so it serialises as strict
    JSON (``null``; Python's json would write the non-standard tokens ``NaN`` and ``Infinity``)."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [json_safe(v) for v in obj]
    return obj


def dumps_json(obj: Any, **kwargs: Any) -> str:
    """Strict JSON of ``obj`` (:func:`json_safe`: non-finite numbers as ``null``)."""
    return json.dumps(json_safe(obj), allow_nan=False, **kwargs)


def _same_file(f, path: Path) -> bool:
    """True when open file ``f`` is still the file at ``path`` (not unlinked by a finishing writer)."""
    try:
        return os.fstat(f.fileno()).st_ino == os.stat(path).st_ino
    except FileNotFoundError:
        return False


@contextmanager
def exclusive_lock(lock: Path, busy: Callable[[], Exception]) -> Iterator[Path]:
    """Hold ``fcntl.flock`` on the file ``lock`` (created, and removed on exit); raise ``busy()`` at once
    when another process holds it. The kernel releases the lock of a killed process; its file is
    reused by the next run."""
    lock = Path(lock)
    with open(lock, "a") as f:
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
            held = not _same_file(f, lock)  # locked a file another writer just removed
        except BlockingIOError:
            held = True
        if held:
            raise busy()
        try:
            yield lock
        finally:
            lock.unlink(missing_ok=True)  # while still locked: a waiting opener sees the inode change
            fcntl.flock(f, fcntl.LOCK_UN)
