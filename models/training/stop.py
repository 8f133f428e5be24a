"""SIGINT / SIGTERM while training: the handler only records the signal; the loop looks at it between
steps, so a stop never lands inside a forward, backward, optimiser step or checkpoint write.

A second SIGINT raises KeyboardInterrupt at once (the user insists): that abandons the step in flight
like a kill would, and the atomic checkpoints on disk are what a resume continues from.
"""

from __future__ import annotations

import signal
import threading
from contextlib import contextmanager
from types import FrameType
from typing import Iterator

SIGNALS = (signal.SIGINT, signal.SIGTERM)


class StopRequest:
    """Set by a signal; ``signum`` is the first one received (None: keep going)."""

    def __init__(self) -> None:
        self.signum: int | None = None

    def __bool__(self) -> bool:
        return self.signum is not None

    @property
    def name(self) -> str:
        return signal.Signals(self.signum).name if self.signum is not None else ""


@contextmanager
def stop_on_signals(request: StopRequest) -> Iterator[StopRequest]:
    """Route SIGINT and SIGTERM to ``request`` while the block runs (main thread only; elsewhere Python
    cannot install handlers and the defaults stay); the previous handlers come back afterwards."""
    if threading.current_thread() is not threading.main_thread():
        yield request
        return

    def handler(signum: int, frame: FrameType | None) -> None:
        if request.signum is not None and signum == signal.SIGINT:
            raise KeyboardInterrupt  # a second Ctrl-C
        if request.signum is None:
            request.signum = signum

    previous = {s: signal.getsignal(s) for s in SIGNALS}
    for s in SIGNALS:
        signal.signal(s, handler)
    try:
        yield request
    finally:
        for s, h in previous.items():
            signal.signal(s, h)
