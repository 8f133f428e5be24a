"""The scan index of a ROS recording and reading scans back by their position in it.

In an indexed MCAP each scan is read at its location; elsewhere :class:`ScanCursor` keeps one reader
open and moves it forward across calls, starting a new read (by log time where the backend can seek)
only to go back or to skip far ahead. Times are int64 nanoseconds.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ...errors import SourceError
from ..base import Scan
from .base import Backend, RawMessage
from .mcap_chunks import Location
from .poses import fill_zero_stamps

SEEK_GAP = 64
"""Scans a forward-moving reader skips by reading through them; a later scan is sought by log time."""


@dataclass
class ScanIndex:
    """Every scan message of the LiDAR topic (S of them), in reading order."""

    log_ns: np.ndarray  # (S,) log time of each scan message, in reading order
    t_ns: np.ndarray  # (S,) header stamp, log time where the stamp is zero
    frames: list[str]  # cloud frame_id per scan
    locs: list[Location] | None = None  # where each scan's bytes are (indexed MCAP), else None

    @property
    def log_sorted(self) -> bool:
        return len(self.log_ns) > 1 and bool(np.all(np.diff(self.log_ns) >= 0))


def make_scan_index(
    logs: list[int],
    stamps: list[int],
    frames: list[str],
    locs: list[Location | None],
    order: np.ndarray | None,
    notes: dict,
) -> ScanIndex:
    """The index from what the metadata pass read of each scan message (in pass order; ``order`` puts them
    in reading order where given). Writes ``scan_stamps`` and, for stamps out of order or repeated,
    ``scan_stamp_order`` to ``notes``; the index keeps message order (ingest pairs scans with poses in stamp
    order, :func:`~topotraj.toolkit.sources.sync.scan_aligned`)."""
    log_ns = np.array(logs, dtype=np.int64)
    t_ns = np.array(stamps, dtype=np.int64)
    if order is not None:
        log_ns, t_ns = log_ns[order], t_ns[order]
        frames = [frames[k] for k in order]
        locs = [locs[k] for k in order]
    t_ns, zero = fill_zero_stamps(t_ns, log_ns)
    if zero:
        notes["scan_stamps"] = f"{zero} of {len(t_ns)} scans have a zero header stamp; their log time is used"
    elif len(t_ns):
        notes["scan_stamps"] = "header stamps"
    back = int(np.count_nonzero(np.diff(t_ns) < 0))
    dup = int(np.count_nonzero(np.diff(np.sort(t_ns)) == 0))
    if back or dup:
        notes["scan_stamp_order"] = (
            f"{back} scans are stamped earlier than the one before and {dup} share a stamp; ingest uses the scans in stamp order and drops repeats"
        )
    located = bool(locs) and all(loc is not None for loc in locs)
    return ScanIndex(log_ns, t_ns, frames, list(locs) if located else None)  # type: ignore[arg-type]


@dataclass
class _Cursor:
    """A forward-moving read of the LiDAR topic: ``it`` yields scan ``next`` next."""

    it: Iterator[RawMessage]
    next: int


class ScanCursor:
    """The raw messages of scans by position, through one reader kept open until :meth:`close`.

    Args:
        path: the recording (for error messages).
        topic: the LiDAR topic.
        open_backend: opens a fresh reader of the recording (called on first use and after :meth:`close`).
    """

    def __init__(self, path: Path, topic: str | None, open_backend: Callable[[], Backend]) -> None:
        self.path = path
        self.topic = topic
        self._open = open_backend
        self.backend: Backend | None = None  # the open reader, kept across calls
        self._cursor: _Cursor | None = None

    def reader(self) -> Backend:
        """The open reader (opened on first use), for scans that are several messages (raw packets, :mod:`.packets`)."""
        if self.backend is None:
            self.backend = self._open()
        return self.backend

    def message(self, pos: int, index: ScanIndex) -> tuple[Backend, RawMessage]:
        """The raw message of scan ``pos``: read at its location, or by moving the open reader forward."""
        if self.backend is None:
            self.backend = self._open()
        be = self.backend
        if index.locs is not None:
            return be, be.read_located(index.locs[pos], int(index.log_ns[pos]))
        cur = self._cursor
        if cur is None or cur.next > pos or (be.cheap_seek and pos - cur.next > SEEK_GAP):
            cur = self._seek(be, pos, index)
        while True:
            try:
                raw = next(cur.it)
            except StopIteration:
                self._cursor = None
                raise SourceError(
                    f"{self.path}: scan {pos} on {self.topic} could not be read back (only {cur.next} "
                    "messages on a second pass); the file changed or is corrupt"
                ) from None
            p = cur.next
            cur.next += 1
            if p >= len(index.log_ns) or raw.log_ns != index.log_ns[p]:
                self._cursor = None
                found = "more scans than" if p >= len(index.log_ns) else f"scan {p} logged at {raw.log_ns} ns, not as"
                raise SourceError(
                    f"{self.path}: a second pass over {self.topic} found {found} in the first pass; the file "
                    "changed or is corrupt"
                )
            if p == pos:
                return be, raw

    def _seek(self, be: Backend, pos: int, index: ScanIndex) -> _Cursor:
        """A new forward read of the LiDAR topic that reaches scan ``pos`` first or soon."""
        topic = self.topic
        assert topic is not None  # there are scans to seek to only when the recording has a LiDAR topic
        self._close_cursor()
        if index.log_sorted and be.cheap_seek:  # from the scan's log time on
            start = int(index.log_ns[pos])
            first = int(np.searchsorted(index.log_ns, start, side="left"))
            self._cursor = _Cursor(be.messages([topic], start), first)
        else:
            self._cursor = _Cursor(be.messages([topic]), 0)
        return self._cursor

    def _close_cursor(self) -> None:
        cur, self._cursor = self._cursor, None
        if cur is not None:
            close = getattr(cur.it, "close", None)
            if close is not None:
                close()

    def close(self) -> None:
        """Release the open reader; the next :meth:`message` opens a new one."""
        self._close_cursor()
        be, self.backend = self.backend, None
        if be is not None:
            be.close()


def read_sorted(idx: np.ndarray, fetch: Callable[[int], Scan]) -> Iterator[Scan]:
    """Scans at the sorted positions ``idx`` (K,), each fetched once (repeated positions repeat the scan)."""
    k = 0
    while k < len(idx):
        pos = int(idx[k])
        scan = fetch(pos)
        while k < len(idx) and idx[k] == pos:
            yield scan
            k += 1


def read_any_order(idx: np.ndarray, fetch: Callable[[int], Scan]) -> Iterator[Scan]:
    """Scans at the positions ``idx`` (K,) in the order given: one sorted pass, then reordered."""
    got = {s.index: s for s in read_sorted(np.unique(idx), fetch)}
    for i in idx:
        yield got[int(i)]
