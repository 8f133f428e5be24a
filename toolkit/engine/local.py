"""The sequential engine: every job in this process, one after the other."""

from __future__ import annotations

from typing import Any, Sequence

from .base import Done, Job, Sink


class LocalEngine:
    name = "local"

    def run(self, jobs: Sequence[Job], sink: Sink | None = None, done: Done | None = None) -> list[Any]:
        def emit(*event: Any) -> None:
            if sink is not None:
                sink(*event)

        results = []
        for i, job in enumerate(jobs):
            results.append(job.fn(*job.args, emit))
            if done is not None:
                done(i, results[-1])
        return results
