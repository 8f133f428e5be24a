"""The executor interface shared by ingest and label (like nuPlan's ``WorkerPool``).

A :class:`Job` is a picklable top-level function and its arguments, plus the resources it needs;
the function is called as ``fn(*args, sink)`` where ``sink(*event)`` sends a progress event back to
the process that runs the batch. :meth:`Engine.run` returns one result per job, in order. Jobs are
expected to return their own errors as values (a recording that fails must not stop the others);
a job the engine itself loses for good (a Ray worker that died more often than its retries) comes
back as a :class:`JobLost`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Callable, Protocol, Sequence

from ..errors import TopotrajError

Sink = Callable[..., None]
"""``sink(*event)``: a progress event from a job, delivered in the batch's process."""

Done = Callable[[int, Any], None]
"""``done(index, result)``: job ``index`` has ended with ``result``."""


class EngineError(TopotrajError):
    """The engine cannot run (Ray not installed, a cluster that cannot be reached)."""


@dataclass(frozen=True)
class Job:
    """One unit of work: ``fn(*args, sink)``; ``label`` names it in messages (a recording's path).

    ``cpus`` and ``memory_bytes`` are what the job needs; engines that schedule by resources (Ray)
    use them, the others ignore them.
    """

    fn: Callable[..., Any]
    args: tuple
    label: str
    cpus: float = 1.0
    memory_bytes: int | None = None
    meta: dict = field(default_factory=dict)


@dataclass
class JobLost:
    """A job the engine gave up on (its worker died more often than the retries allow)."""

    label: str
    message: str


class Engine(Protocol):
    """Runs jobs; ``run`` returns their results in order and ends its workers on any exception."""

    name: str

    def run(self, jobs: Sequence[Job], sink: Sink | None = None, done: Done | None = None) -> list[Any]:
        """Results of ``jobs`` in order; ``sink`` gets their progress events and ``done(i, result)`` is called
        in this process as each job ends."""
        ...


ENGINES = ("local", "process", "ray")


def make_engine(name: str, workers: int = 1, address: str | None = None) -> Engine:
    """The engine called ``name``: ``local`` (in this process, one job after the other), ``process``
    (``workers`` spawned processes; in this process when ``workers`` is 1) or ``ray`` (a cluster at
    ``address``: ``auto``, ``ray://HOST:PORT``; None starts a local Ray for the run)."""
    if name == "local":
        from .local import LocalEngine

        return LocalEngine()
    if name == "process":
        from .process import ProcessEngine

        return ProcessEngine(workers)
    if name == "ray":
        from .ray_engine import RayEngine

        return RayEngine(address)
    raise EngineError(f"unknown engine {name!r}; use one of {', '.join(ENGINES)}")
