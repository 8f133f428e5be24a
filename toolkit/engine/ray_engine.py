"""The Ray engine: one Ray Core task per job on a cluster (``ray start``, KubeRay) or on a local Ray
started for the run.

Each task asks for the job's ``num_cpus`` and ``memory`` (Ray schedules by them and will not place
a recording on a node without the memory it needs) and is retried ``max_retries`` times when its
worker dies (a node lost, an OOM kill, a ``kill -9``); jobs are idempotent and resumable — a retried
ingest resumes the partial store its first attempt left — so a retry only finishes what is missing.
Progress events go through one :class:`ray.util.queue.Queue` actor and reach the driver's ``sink``.
Ray is an optional extra (``pip install 'topotraj[ray]'``).
"""

from __future__ import annotations

import os
from typing import Any, Sequence

from ..errors import reason
from .base import Done, EngineError, Job, JobLost, Sink

MAX_RETRIES = 3
"""Retries of a task whose worker died (Ray's ``max_retries``); exceptions raised by a job are not retried."""

POLL_S = 0.2
"""How often the driver collects finished tasks and progress events."""

INSTALL = "--engine ray needs Ray, which is not installed; install it with: pip install 'topotraj[ray]'"


def import_ray() -> Any:
    """The ``ray`` module, or an :class:`EngineError` saying how to install it."""
    try:
        import ray
    except ImportError:
        raise EngineError(INSTALL) from None
    return ray


def _ray_job(job: Job, events: Any) -> Any:
    """Task body: the job, its progress events put on the queue actor (dropped if the queue is gone)."""

    def sink(*event: Any) -> None:
        try:
            events.put_nowait(event)
        except Exception:  # a full or dead queue must not fail the recording
            pass

    return job.fn(*job.args, sink)


class RayEngine:
    """Jobs as Ray tasks at ``address`` (``auto``: the cluster this machine belongs to; ``ray://HOST:PORT``:
    a remote cluster through Ray Client); None starts a local Ray with this machine's CPUs for the run."""

    name = "ray"

    def __init__(self, address: str | None = None, num_cpus: int | None = None, max_retries: int = MAX_RETRIES):
        self.address = address
        self.num_cpus = num_cpus
        self.max_retries = max_retries

    def _connect(self, ray: Any) -> bool:
        """Join or start Ray; True when this run started it (and so shuts it down)."""
        if ray.is_initialized():
            return False
        env = {"env_vars": {"PYTHONWARNINGS": "ignore"}}
        try:
            if self.address is None:
                ray.init(
                    num_cpus=self.num_cpus or os.cpu_count() or 1,
                    include_dashboard=False,
                    log_to_driver=False,
                    logging_level="ERROR",
                    runtime_env=env,
                )
            else:
                ray.init(address=self.address, log_to_driver=False, logging_level="ERROR", runtime_env=env)
        except Exception as e:  # ConnectionError, RuntimeError, TimeoutError, grpc errors: all mean "not reachable"
            where = "a local Ray" if self.address is None else f"the Ray cluster at {self.address}"
            raise EngineError(
                f"cannot start or reach {where} ({reason(e, 160)}); check that `ray start` runs there and the address "
                "is right, or use --engine process"
            ) from None
        return True

    def run(self, jobs: Sequence[Job], sink: Sink | None = None, done: Done | None = None) -> list[Any]:
        ray = import_ray()
        if not jobs:
            return []
        started = self._connect(ray)
        from ray.util.queue import Queue

        events = Queue(maxsize=10_000, actor_options={"num_cpus": 0})
        task = ray.remote(_ray_job)
        refs = []
        try:
            for job in jobs:
                opts: dict[str, Any] = {"num_cpus": job.cpus, "max_retries": self.max_retries, "retry_exceptions": False}
                if job.memory_bytes:
                    opts["memory"] = int(job.memory_bytes)
                refs.append(task.options(**opts).remote(job, events))
            index = {ref: i for i, ref in enumerate(refs)}
            results: list[Any] = [None] * len(jobs)
            pending = list(refs)

            def drain() -> None:
                while True:
                    try:
                        batch = events.get_nowait_batch(min(events.qsize(), 1000)) if events.qsize() else []
                    except Exception:
                        return
                    if not batch:
                        return
                    for event in batch:
                        if sink is not None:
                            sink(*event)

            while pending:
                ready, pending = ray.wait(pending, num_returns=len(pending), timeout=POLL_S)
                drain()
                for ref in ready:
                    i = index[ref]
                    try:
                        results[i] = ray.get(ref)
                    except ray.exceptions.RayError as e:
                        results[i] = JobLost(jobs[i].label, f"lost by Ray after {self.max_retries} retries ({reason(e, 200)})")
                    if done is not None:
                        done(i, results[i])
            drain()
            return results
        except BaseException:
            for ref in refs:
                try:
                    ray.cancel(ref, force=True)
                except Exception:
                    pass
            raise
        finally:
            try:
                ray.kill(events.actor)
            except Exception:
                pass
            if started:
                ray.shutdown()
