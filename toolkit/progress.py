"""The progress callback every long toolkit operation takes; the CLI draws bars from it."""

from __future__ import annotations

from typing import Callable

Progress = Callable[[str, int, int], None]
"""``progress(stage, done, total)``: called as work advances."""
