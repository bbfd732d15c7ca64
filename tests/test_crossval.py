"""``evaluate``'s worker pool (its default) gives what one process gives; a rerun resumes."""

from __future__ import annotations

import os
from dataclasses import replace

import pytest

from sslnbv.evaluation import harness
from sslnbv.evaluation.backends import LocalBackend
from sslnbv.evaluation.crossval import EvalConfig, evaluate_planner, run_evaluation
from sslnbv.evaluation.harness import read_runs_csv
from sslnbv.ray_support import Execution


@pytest.fixture
def world(small_s1):
    """Small S1 with 4 views a cycle: these tests count and compare cycles, not R."""
    return replace(small_s1, n_views=4)


@pytest.mark.slow  # starts a pool of worker processes (each imports torch)
def test_two_workers_give_the_cycles_of_one(tmp_path, world, monkeypatch):
    monkeypatch.setattr(harness, "MIN_EPISODES_PER_POOL", 2)  # a pool for 4 cycles
    done = []
    summaries = {}
    for workers in (1, 2):
        config = EvalConfig(plants=("toy",), reps=4, seed=3, execution=Execution(workers=workers))
        summaries[workers] = run_evaluation(world, "random", tmp_path / str(workers),
                                            config, progress=lambda: done.append(1))
    assert len(done) == 8  # progress() once per cycle, in the pool too
    assert summaries[1]["recon_ratio_mean"] == summaries[2]["recon_ratio_mean"]
    one, two = (read_runs_csv(tmp_path / w / "runs.csv") for w in ("1", "2"))
    assert len(one) == 4 and one == two
    assert len({tuple(c) for c in one.values()}) > 1  # different cycles, not one repeated


def _power_and_pid(base: int, exponent: int) -> tuple[int, int]:
    return base ** exponent, os.getpid()


@pytest.mark.slow  # starts worker processes (each imports torch)
def test_the_local_backend_runs_an_experiments_folds_in_their_own_processes():
    # an experiment's training runs, one call per fold, side by side; results in call order
    results = LocalBackend(2).map(_power_and_pid, [(2, 3), (3, 2), (2, 10)])
    assert [r for r, _ in results] == [8, 9, 1024]
    assert os.getpid() not in {pid for _, pid in results}
    assert LocalBackend(1).map(os.getpid, [(), ()]) == [os.getpid()] * 2  # one: here


def test_a_rerun_runs_only_the_cycles_not_kept(tmp_path, world):
    from sslnbv.evaluation.journal import JOURNAL_NAME

    config = EvalConfig(plants=("toy",), reps=4, seed=3, execution=Execution(workers=1))
    run_evaluation(world, "random", tmp_path, config)
    first = (tmp_path / "runs.csv").read_text()
    journal = tmp_path / JOURNAL_NAME
    lines = journal.read_text().splitlines()
    assert len(lines) == 1 + 4  # the job, then a record per cycle
    journal.write_text("\n".join(lines[:3]) + "\n" + lines[3][:40])  # killed mid-write
    ran = []
    run_evaluation(world, "random", tmp_path, config, progress=lambda: ran.append(1))
    assert len(ran) == 2  # the torn record and the missing one
    assert _cycles(tmp_path / "runs.csv") == _cycles_text(first)
    with pytest.raises(FileExistsError, match="another evaluate job"):  # another job
        evaluate_planner(world, "random", tmp_path, plants=("toy",), reps=4, seed=4,
                         workers=1)


@pytest.mark.slow  # a dozen evaluations, one per protocol and its rerun
def test_another_protocol_runs_afresh_and_the_same_one_again_runs_nothing(tmp_path, world):
    evaluate_planner(world, "random", tmp_path, plants=("toy",), reps=4, seed=3, workers=1)
    ran = []
    other = {"plants": ("toy",), "reps": 4, "seed": 4, "workers": 1}  # another job: afresh,
    with pytest.raises(FileExistsError, match="another evaluate job"):  # with overwrite
        evaluate_planner(world, "random", tmp_path, **other)
    evaluate_planner(world, "random", tmp_path, progress=lambda: ran.append(1),
                     overwrite=True, **other)
    assert len(ran) == 4
    for protocol in ({"move_cost_per_m": 0.5}, {"stop_gain_ratio": 0.5},
                     {"distance_budget_m": 1.0}, {"organ_weights": {"fruit": 5.0}}):
        changed = {**other, **protocol}  # another protocol: afresh
        evaluate_planner(world, "random", tmp_path, progress=lambda: ran.append(1),
                         overwrite=True, **changed)
        assert len(ran) == 8, protocol
        evaluate_planner(world, "random", tmp_path, progress=lambda: ran.append(1),
                         **changed)
        assert len(ran) == 8, protocol  # the same protocol again: nothing to run
        del ran[4:]
    evaluate_planner(world, "random", tmp_path, progress=lambda: ran.append(1),
                     redo=True, **changed)
    assert len(ran) == 8  # redo: the kept cycles are discarded


@pytest.mark.slow  # seven evaluations of two folds
def test_a_rerun_with_more_folds_runs_only_the_new_fold(tmp_path, world, toy_objs):
    """Adding a fold (``experiment --folds``) keeps the cycles of the folds done, and
    the merged results equal a run of all the folds from scratch."""
    two = replace(world, plants=tuple(toy_objs), folds=((toy_objs[0],), (toy_objs[1],)))
    ran = []
    for folds, new in (([1], 2), ([1, 2], 2), ([2], 0), ([1, 2], 0)):
        config = EvalConfig(folds=folds, reps=2, seed=3, execution=Execution(workers=1))
        run_evaluation(two, "random", tmp_path / "grown", config, progress=lambda: ran.append(1))
        assert len(ran) == new, folds  # fold 1 kept while fold 2 ran alone, and back
        ran.clear()
    run_evaluation(two, "random", tmp_path / "fresh", config)
    assert _cycles(tmp_path / "grown" / "runs.csv") == _cycles(tmp_path / "fresh" / "runs.csv")
    run_evaluation(two, "random", tmp_path / "grown", replace(config, seed=4, overwrite=True),
                   progress=lambda: ran.append(1))
    assert len(ran) == 4  # another job: every fold afresh


@pytest.mark.slow  # two evaluations with Voxel-NBV (a torn record's rerun stays in make check)
def test_a_resumed_run_keeps_what_a_record_holds(tmp_path, world):
    """records.jsonl keeps distance, best gain and organ ratios: a rerun that reads every
    cycle back writes the runs.csv of the run that ran them (timing aside)."""
    options = {"plants": ("toy",), "reps": 2, "seed": 5, "workers": 1,
               "move_cost_per_m": 0.2, "stop_gain_ratio": 0.3}
    evaluate_planner(world, "voxel", tmp_path, **options)
    first = (tmp_path / "runs.csv").read_text()
    ran = []
    evaluate_planner(world, "voxel", tmp_path, progress=lambda: ran.append(1), **options)
    assert not ran and (tmp_path / "runs.csv").read_text() == first


def _cycles_text(text: str) -> list[list[str]]:
    """Rows of a runs.csv text without its timing column (plan_time_s)."""
    rows = [line.split(",") for line in text.splitlines()]
    at = rows[0].index("plan_time_s")
    return [r[:at] + r[at + 1:] for r in rows]


def _cycles(path) -> list[list[str]]:
    return _cycles_text(path.read_text())
