"""Executors for work over many recordings or stores: one interface (:class:`~.base.Engine`), three
backends — in this process (``local``), a process pool on this machine (``process``), a Ray cluster
(``ray``). ``make_engine`` picks one by name."""

from .base import Engine, EngineError, Job, JobLost, make_engine

__all__ = ["Engine", "EngineError", "Job", "JobLost", "make_engine"]
