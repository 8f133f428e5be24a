"""Small file utilities shared by every writer: content hashes, atomic replacement, writer locks."""

from __future__ import annotations

import fcntl
import hashlib
import os
from contextlib import contextmanager
from pathlib import Path
from typing import Callable, Iterator


def sha256_file(path: Path | str) -> str:
    """Hex SHA-256 of a file's bytes, read in 1 MiB blocks."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def atomic_write_text(path: Path | str, text: str) -> None:
    """Write ``text`` to ``path`` through a temporary file in the same folder, then rename."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    tmp.write_text(text)
    os.replace(tmp, path)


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
