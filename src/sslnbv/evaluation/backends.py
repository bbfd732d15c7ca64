"""Where evaluation cycles run: this machine's process pool, or Ray tasks on a cluster.

A backend runs batches of episodes (each batch one planner configuration on one cycle
factory) and reports each finished cycle as it comes. Episodes are fixed by
``(seed, fold, rep)`` before any backend sees them, so every backend gives the same
records; only the order in which they finish differs.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from multiprocessing import get_context
from typing import Any, Protocol

from sslnbv.evaluation.harness import Done, EpisodeBatch, one_thread, run_batches
from sslnbv.ray_support import Execution


class Backend(Protocol):
    """What runs the cycles of :func:`~sslnbv.evaluation.crossval.run_jobs`."""

    def run(self, batches: list[EpisodeBatch], done: Done) -> None:
        """Run every episode of ``batches``, calling ``done`` as each one finishes."""
        ...

    def map(self, fn: Callable[..., Any], calls: list[tuple]) -> list[Any]:
        """``[fn(*args) for args in calls]``, the calls in parallel where the backend can
        (each a Ray task); results in the order of ``calls``."""
        ...


@dataclass(frozen=True)
class LocalBackend:
    """Every batch over one pool of ``workers`` processes (:func:`run_batches`); the calls
    of :meth:`map` (an experiment's training runs, one per fold) over as many."""

    workers: int | None = None
    """Worker processes (default: all cores)."""

    def run(self, batches: list[EpisodeBatch], done: Done) -> None:
        run_batches(batches, self.workers, done)

    def map(self, fn: Callable[..., Any], calls: list[tuple]) -> list[Any]:
        """Each call in its own process, at most ``workers`` at once, one thread each;
        in this process where one worker (or one call) is all there is."""
        workers = min(self.workers or os.cpu_count() or 1, len(calls))
        if workers <= 1:
            return [fn(*args) for args in calls]
        with ProcessPoolExecutor(workers, get_context("spawn"), one_thread) as ex:
            return list(ex.map(_call, [fn] * len(calls), calls))


def _call(fn: Callable[..., Any], args: tuple) -> Any:
    return fn(*args)


def get_backend(execution: Execution) -> Backend:
    """The backend of ``execution``: a local pool of its workers, or its Ray cluster."""
    if execution.backend == "ray":
        from sslnbv.evaluation.ray_backend import RayBackend

        return RayBackend(execution.ray_address)
    return LocalBackend(execution.workers or None)
