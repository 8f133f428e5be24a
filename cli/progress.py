"""Rich progress bars driven by the toolkit's ``progress(stage, done, total)`` callbacks."""

from __future__ import annotations

from contextlib import contextmanager
from typing import Iterator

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
