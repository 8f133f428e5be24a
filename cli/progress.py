"""Rich progress bars driven by the toolkit's ``progress(stage, done, total)`` callbacks."""

from __future__ import annotations

import time
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Callable, Iterator

from rich.progress import BarColumn, MofNCompleteColumn, Progress, TaskID, TextColumn, TimeElapsedColumn, TimeRemainingColumn

from ._common import err_console


def make_progress() -> Progress:
    return Progress(
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        TimeRemainingColumn(),
        console=err_console,
        transient=False,
    )


@contextmanager
def stage_bars(label: str) -> Iterator:
    """Yields a ``progress(stage, done, total)`` callback that keeps one bar per stage of ``label``."""
    with make_progress() as bars:
        tasks: dict[str, TaskID] = {}

        def callback(stage: str, done: int, total: int) -> None:
            if stage not in tasks:
                tasks[stage] = bars.add_task(f"{label} {stage}", total=total)
            bars.update(tasks[stage], completed=done, total=total)

        yield callback


def recording_bars(bars: Progress) -> Callable[[str, str, int, int], None]:
    """A ``progress(source, stage, done, total)`` callback that keeps one bar per recording and stage."""
    tasks: dict[tuple[str, str], TaskID] = {}

    def callback(source: str, stage: str, done: int, total: int) -> None:
        key = (source, stage)
        if key not in tasks:
            tasks[key] = bars.add_task(f"{Path(source).name} {stage}", total=total)
        bars.update(tasks[key], completed=done, total=total)

    return callback


def fleet_bar(bars: Progress, recordings: int) -> tuple[Callable[[str, str, int, int], None], Callable[[Any], None]]:
    """(progress, done) callbacks for one bar over a batch run on a cluster: recordings done of all, and
    the BEV keyframes per second rasterised across every worker (the samples/s of an ingest)."""
    task = bars.add_task("recordings", total=recordings)
    rows: dict[str, int] = {}
    t0 = time.monotonic()
    ended = 0

    def show() -> None:
        rate = sum(rows.values()) / max(time.monotonic() - t0, 1e-6)
        bars.update(task, completed=ended, description=f"recordings ({rate:.0f} keyframes/s)")

    def progress(source: str, stage: str, done: int, total: int) -> None:
        if stage == "bev":
            rows[source] = done
            show()

    def done(_: Any) -> None:
        nonlocal ended
        ended += 1
        show()

    return progress, done
