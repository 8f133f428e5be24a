"""The process engine: jobs in ``workers`` spawned processes of this machine (today's ``--workers``).

Progress events travel through a multiprocessing queue and are delivered in the parent as the
workers advance. An exception in the parent (Ctrl-C) ends the workers before it propagates; a
parent killed even by SIGKILL takes its workers with it (each watches its parent's pid), so an
orphan never goes on writing. With one worker (or one job) the jobs run in this process.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import queue as queue_mod
import threading
import time
from concurrent.futures import ProcessPoolExecutor, wait
from typing import Any, Sequence

from .base import Done, Job, Sink
from .local import LocalEngine

PARENT_POLL_S = 0.2
"""How often a worker checks that the batch that started it is still alive."""

_worker_events: Any = None
"""In a worker process: the queue its progress events go to (set by :func:`_worker_init`)."""


def _exit_with_parent(parent_pid: int) -> None:
    """End this worker as soon as ``parent_pid`` is no longer its parent: the batch was killed (even by
    SIGKILL, which runs no handler), and an orphan must not go on writing. Its store stays a partial
    that the next run resumes or discards, as after any kill."""
    while os.getppid() == parent_pid:
        time.sleep(PARENT_POLL_S)
    os._exit(1)


def _worker_init(parent_pid: int, events: Any) -> None:
    """Process-pool initializer: keep the progress queue and watch the parent from a daemon thread."""
    global _worker_events
    _worker_events = events
    threading.Thread(target=_exit_with_parent, args=(parent_pid,), name="parent-watch", daemon=True).start()


def _run_job(job: Job) -> Any:
    """Process-pool entry point: progress events go through the queue :func:`_worker_init` kept."""
    return job.fn(*job.args, lambda *event: _worker_events.put(event))


def _stop_workers(pool: ProcessPoolExecutor) -> None:
    """Cancel the jobs not started and end the running workers now (an interrupted batch must not
    wait for them); what they wrote stays a partial store that the next run resumes or discards."""
    procs = list((getattr(pool, "_processes", None) or {}).values())  # no public API before Python 3.14
    for p in procs:
        p.terminate()
    for p in procs:
        p.join()
    pool.shutdown(wait=True, cancel_futures=True)


class ProcessEngine:
    name = "process"

    def __init__(self, workers: int = 1):
        self.workers = max(1, int(workers))

    def run(self, jobs: Sequence[Job], sink: Sink | None = None, done: Done | None = None) -> list[Any]:
        if self.workers <= 1 or len(jobs) <= 1:
            return LocalEngine().run(jobs, sink, done)
        ctx = mp.get_context("spawn")  # no inherited zarr/thread state in the workers
        events = ctx.Queue()

        def drain() -> None:
            while True:
                try:
                    event = events.get_nowait()
                except queue_mod.Empty:
                    return
                if sink is not None:
                    sink(*event)

        pool = ProcessPoolExecutor(
            max_workers=self.workers, mp_context=ctx, initializer=_worker_init, initargs=(os.getpid(), events)
        )
        try:
            futures = [pool.submit(_run_job, job) for job in jobs]
            index = {f: i for i, f in enumerate(futures)}
            pending = set(futures)
            while pending:
                finished, pending = wait(pending, timeout=0.2)
                drain()
                for f in finished:
                    if done is not None and f.exception() is None:
                        done(index[f], f.result())
            results = [f.result() for f in futures]
        except BaseException:
            _stop_workers(pool)
            raise
        pool.shutdown(wait=True)
        return results
