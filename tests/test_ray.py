"""The Ray backend on a local Ray instance started here (2 CPUs, shared by the module):
the same cycles as the local backend, a killed task run again, resumed results."""

from __future__ import annotations

import csv
import os
import sys
from dataclasses import replace
from pathlib import Path

import pytest

from sslnbv.evaluation.crossval import EvalConfig, run_evaluation
from sslnbv.planners.base import register_planner
from sslnbv.planners.simple import RandomPlanner

ray = pytest.importorskip("ray", reason="the ray extra: pip install -e '.[ray]'")


@pytest.fixture(scope="module")
def ray_instance():
    """One small local Ray instance for every test here (start-up costs seconds)."""
    import ray.cloudpickle

    ray.cloudpickle.register_pickle_by_value(sys.modules[__name__])  # workers lack tests/
    ray.init(num_cpus=2, object_store_memory=200 * 1024**2, include_dashboard=False,
             log_to_driver=False, configure_logging=False)
    yield ray
    ray.shutdown()


def cycles_of(out: Path) -> list[dict]:
    """``runs.csv`` without its timing column (the one thing that differs between runs)."""
    with open(out / "runs.csv") as f:
        return [{k: v for k, v in row.items() if k != "plan_time_s"} for row in csv.DictReader(f)]


def test_ray_backend_gives_the_runs_of_the_local_one(ray_instance, tmp_path, small_s1):
    config = EvalConfig(plants=("toy",), reps=4, seed=3, workers=1)
    local = run_evaluation(small_s1, "random", tmp_path / "local", config)
    on_ray = run_evaluation(small_s1, "random", tmp_path / "ray",
                            replace(config, backend="ray"))
    assert cycles_of(tmp_path / "ray") == cycles_of(tmp_path / "local")
    assert len(cycles_of(tmp_path / "ray")) == 4 * small_s1.n_views
    assert on_ray["recon_ratio_mean"] == local["recon_ratio_mean"]


@register_planner("crash-once")
class CrashOncePlanner(RandomPlanner):
    """Random, but its first decision of a run kills its worker process (as a kill -9 or
    a lost machine would); ``marker`` (set by the test, pickled with the class) says it
    has happened."""

    marker: Path | None = None

    def select(self, state):
        assert self.marker is not None
        if not self.marker.exists():
            self.marker.touch()
            os._exit(1)  # no exception: the process dies
        return super().select(state)


def test_a_killed_task_is_run_again(ray_instance, tmp_path, small_s1, monkeypatch):
    monkeypatch.setattr(CrashOncePlanner, "marker", tmp_path / "killed")
    config = EvalConfig(plants=("toy",), reps=3, seed=5, workers=1)
    run_evaluation(small_s1, "random", tmp_path / "local", config)
    run_evaluation(small_s1, "crash-once", tmp_path / "ray", replace(config, backend="ray"))
    assert (tmp_path / "killed").exists()  # a worker died ...
    assert cycles_of(tmp_path / "ray") == cycles_of(tmp_path / "local")  # ... nothing lost
