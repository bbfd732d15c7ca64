"""The Ray backend of the evaluation: one Ray task per cycle (``--backend ray``).

Every task builds (once per worker process and batch) the batch's cycle factory and
planner, then runs its episode with :func:`~sslnbv.evaluation.harness.run_episode`, the
local backend's own function; a task whose worker dies (a killed process, a lost node)
is run again by Ray, up to :data:`MAX_RETRIES` times. Ray comes from
:func:`~sslnbv.ray_support.init_ray`, only when this backend runs.
"""

from __future__ import annotations

import uuid
from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from sslnbv.env.factory import CycleFactory
from sslnbv.evaluation.harness import (
    CycleRecord,
    Done,
    Episode,
    EpisodeBatch,
    StopRule,
    run_episode,
)
from sslnbv.planners.base import (
    Planner,
    PlannerFactory,
    make_planner,
    planner_factory,
    register_planner,
)
from sslnbv.ray_support import import_ray, init_ray

MAX_RETRIES = 3
"""Runs of a task after its worker died, before the evaluation fails."""
CACHED_BATCHES = 4
"""(factory, planner) pairs a worker process keeps between its tasks."""
_CACHE: OrderedDict[str, tuple[CycleFactory, Planner]] = OrderedDict()


@dataclass(frozen=True)
class RayBackend:
    """Cycles as Ray tasks, on the cluster at ``address`` (default: a local instance)."""

    address: str | None = None

    def run(self, batches: list[EpisodeBatch], done: Done) -> None:
        if any(b.factory.sensor is not None for b in batches):
            raise ValueError("a robot sensor runs in one process: use the local backend")
        ray = init_ray(self.address)
        task = ray.remote(num_cpus=1, max_retries=MAX_RETRIES)(_episode_task)
        owner: dict[Any, int] = {}
        for i, b in enumerate(batches):
            # In a list, so that Ray does not fetch the factory for every task: a worker
            # fetches it once per batch (see _episode_task).
            spec = ([ray.put(b.factory)], uuid.uuid4().hex, b.planner,
                    planner_factory(b.planner), b.planner_kwargs, b.stop)
            owner.update({task.remote(*spec, e): i for e in b.episodes})
        pending = list(owner)
        try:
            while pending:
                ready, pending = ray.wait(pending, num_returns=1)
                done(owner[ready[0]], ray.get(ready[0]))
        finally:
            for ref in pending:  # an error, or Ctrl-C: stop what is left
                ray.cancel(ref, force=True)


    def map(self, fn: Callable[..., Any], calls: list[tuple]) -> list[Any]:
        """Each call a Ray task of one CPU (a training run, say), retried like a cycle."""
        ray = init_ray(self.address)
        task = ray.remote(num_cpus=1, max_retries=MAX_RETRIES)(fn)
        return ray.get([task.remote(*args) for args in calls])


def _episode_task(factory_ref: list, key: str, planner_name: str, planner: PlannerFactory,
                  planner_kwargs: dict, stop: StopRule | None,
                  episode: Episode) -> CycleRecord:
    """One cycle in a Ray worker; the batch's factory and planner are kept for the next
    task of the batch (as the local pool keeps them per worker). ``planner`` comes pickled
    by reference, so a planner registered at run time is registered in the worker too."""
    if key not in _CACHE:
        import torch

        torch.set_num_threads(1)  # one CPU per task
        register_planner(planner_name)(planner)
        factory = import_ray().get(factory_ref[0])
        _CACHE[key] = (factory, make_planner(planner_name, **planner_kwargs))
        while len(_CACHE) > CACHED_BATCHES:
            _CACHE.popitem(last=False)
    return run_episode(_CACHE[key][0], episode, _CACHE[key][1], stop)
