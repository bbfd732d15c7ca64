"""The Ray backends on a local Ray instance started here (2 CPUs, shared by the module):
the same cycles as the local backend, a killed task run again, an experiment's planners
as interleaved tasks, one Ray actor training the sequential network.

Ray is the ``ray`` extra, which ``make test`` installs: these tests must run, not skip."""

from __future__ import annotations

import csv
import os
import sys
from dataclasses import replace
from pathlib import Path

import pytest
import torch

from conftest import SMALL_CAMERA
from sslnbv.evaluation.crossval import EvalConfig, evaluate_planner, run_evaluation
from sslnbv.learning.checkpoint import load_checkpoint
from sslnbv.planners import base
from sslnbv.planners.simple import RandomPlanner
from sslnbv.ray_support import Execution
from sslnbv.world.scenarios import get_scenario

pytestmark = pytest.mark.slow  # starts Ray / ROS, trains or runs a study: make check skips it


@pytest.fixture(scope="module")
def ray_instance():
    """One small local Ray instance for every test here (start-up costs seconds). Ray is
    imported here, not at the top: make check collects this file but runs none of it."""
    import ray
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
    config = EvalConfig(plants=("toy",), reps=4, seed=3, execution=Execution(workers=1))
    local = run_evaluation(small_s1, "random", tmp_path / "local", config)
    on_ray = run_evaluation(small_s1, "random", tmp_path / "ray",
                            replace(config, execution=Execution("ray", workers=1)))
    assert cycles_of(tmp_path / "ray") == cycles_of(tmp_path / "local")
    assert len(cycles_of(tmp_path / "ray")) == 4 * small_s1.n_views
    assert on_ray["recon_ratio_mean"] == local["recon_ratio_mean"]


def test_ray_tasks_take_the_protocol_of_the_local_run(ray_instance, tmp_path, small_s1):
    """Movement cost and stop rule reach the cycles on Ray as they do here."""
    options = {"plants": ("toy",), "reps": 2, "seed": 3, "move_cost_per_m": 0.5,
               "distance_budget_m": 0.6}
    evaluate_planner(small_s1, "oracle", tmp_path / "local", workers=1, **options)
    evaluate_planner(small_s1, "oracle", tmp_path / "ray", backend="ray", **options)
    assert cycles_of(tmp_path / "ray") == cycles_of(tmp_path / "local")
    assert len(cycles_of(tmp_path / "ray")) < 2 * small_s1.n_views  # the budget stopped them
    assert all(float(r["distance_m"]) <= 0.6 for r in cycles_of(tmp_path / "ray"))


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
    monkeypatch.setitem(base._REGISTRY, "crash-once", CrashOncePlanner)  # for this test only
    monkeypatch.setattr(CrashOncePlanner, "marker", tmp_path / "killed")
    config = EvalConfig(plants=("toy",), reps=3, seed=5, execution=Execution(workers=1))
    run_evaluation(small_s1, "random", tmp_path / "local", config)
    run_evaluation(small_s1, "crash-once", tmp_path / "ray",
                   replace(config, execution=Execution("ray")))
    assert (tmp_path / "killed").exists()  # a worker died ...
    assert cycles_of(tmp_path / "ray") == cycles_of(tmp_path / "local")  # ... nothing lost


def test_one_ray_actor_trains_the_sequential_network(ray_instance, tmp_path):
    import test_learning_fakes
    from sslnbv.learning.actors import ActorConfig, train_actors
    from sslnbv.learning.config import ssl_config
    from sslnbv.learning.online import train_sslnbv
    from test_learning_fakes import fake_factory

    ray_instance.cloudpickle.register_pickle_by_value(test_learning_fakes)  # actors' plants
    cfg, cpu = ssl_config("tiny", iterations=12), torch.device("cpu")
    seq = train_sslnbv(cfg, fake_factory, tmp_path / "seq", rng_seed=1, device=cpu)
    one = train_actors(cfg, ActorConfig(1, execution=Execution("ray")), fake_factory,
                       tmp_path / "k1", 1, device=cpu)
    a, b = (load_checkpoint(path)["model"] for path in (seq, one))
    assert all(torch.equal(a[k], b[k]) for k in a)
    train_actors(cfg, ActorConfig(2, execution=Execution("ray")), fake_factory, tmp_path / "k2", 1,
                 device=cpu)
    with open(tmp_path / "k2" / "metrics.csv") as f:
        rows = list(csv.DictReader(f))
    assert [r["actor"] for r in rows] == ["0", "1"] * 6
    assert max(int(r["staleness"]) for r in rows) == 1  # one update between the two


def test_an_experiment_on_ray_gives_the_local_results(ray_instance, tmp_path, toy_objs,
                                                       monkeypatch):
    from sslnbv.studies import experiment

    budget = replace(experiment.BUDGETS["tiny"], methods=(), baselines=("random", "predefined"))
    monkeypatch.setitem(experiment.BUDGETS, "tiny", budget)  # no training: the planners
    world = replace(get_scenario("s1"), camera=SMALL_CAMERA, plants=tuple(toy_objs),
                    folds=((toy_objs[0],), (toy_objs[1],)))
    for backend in ("local", "ray"):
        experiment.run_experiment(experiment.Experiment(
            "s1", "tiny", execution=Execution(backend, workers=1)), tmp_path / backend, world)
    for planner in budget.baselines:
        assert cycles_of(tmp_path / "ray" / "eval" / planner) == \
            cycles_of(tmp_path / "local" / "eval" / planner)
    assert "| predefined |" in (tmp_path / "ray" / "report.md").read_text()


def test_without_ray_the_backend_says_how_to_install_it(monkeypatch):
    from sslnbv.ray_support import check_backend

    monkeypatch.setitem(sys.modules, "ray", None)  # as if it were not installed
    with pytest.raises(ValueError, match=r"pip install -e '\.\[ray\]'"):
        check_backend("ray")
    check_backend("local")


def test_a_sweep_on_ray_gives_one_table_against_its_baseline(ray_instance, tmp_path,
                                                             toy_objs):
    from sslnbv.studies.sweep import read_spec, run_sweep

    spec_file = tmp_path / "grid.toml"
    spec_file.write_text('method = ["random", "sslnbv"]\nbaseline = "random"\n'
                         'preset = "tiny"\nseed = [0, 1]\nreps = 3\niterations = 8\n')
    world = replace(get_scenario("s1"), camera=SMALL_CAMERA, plants=tuple(toy_objs),
                    folds=((toy_objs[0],), (toy_objs[1],)))
    spec = read_spec(spec_file)
    table = run_sweep(spec, tmp_path / "out", Execution("ray"), scenarios={"s1": world})
    rows = [line for line in table.read_text().splitlines() if line.startswith("| s1 |")]
    assert len(rows) == 4  # 2 methods x 2 seeds
    assert sum("(reference)" in r for r in rows) == 2  # random, once per seed
    assert all(r.count("p = ") == 3 for r in rows if "| random |" not in r)  # + distance
    run = tmp_path / "out" / "s1" / "share" / "seed1" / "train" / "sslnbv-tiny" / "fold2"
    assert load_checkpoint(run / "checkpoint.pt")["iteration"] == 8
    # the same cycles as an evaluation of its own with the seed of the point
    run_evaluation(world, "random", tmp_path / "alone", EvalConfig(reps=3, seed=1))
    assert cycles_of(tmp_path / "alone") == \
        cycles_of(tmp_path / "out" / "s1" / "share" / "seed1" / "random")
