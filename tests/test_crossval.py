"""``evaluate``'s worker pool (its default) gives what one process gives."""

from __future__ import annotations

from sslnbv.evaluation import harness
from sslnbv.evaluation.crossval import EvalConfig, run_evaluation
from sslnbv.evaluation.harness import read_runs_csv


def test_two_workers_give_the_cycles_of_one(tmp_path, small_s1, monkeypatch):
    monkeypatch.setattr(harness, "MIN_EPISODES_PER_POOL", 2)  # a pool for 4 cycles
    done = []
    summaries = {}
    for workers in (1, 2):
        config = EvalConfig(plants=("toy",), reps=4, seed=3, workers=workers)
        summaries[workers] = run_evaluation(small_s1, "random", tmp_path / str(workers),
                                            config, progress=lambda: done.append(1))
    assert len(done) == 8  # progress() once per cycle, in the pool too
    assert summaries[1]["recon_ratio_mean"] == summaries[2]["recon_ratio_mean"]
    one, two = (read_runs_csv(tmp_path / w / "runs.csv") for w in ("1", "2"))
    assert len(one) == 4 and one == two
    assert len({tuple(c) for c in one.values()}) > 1  # different cycles, not one repeated


def test_reuse_reads_back_only_the_same_question(tmp_path, small_s1):
    """EvalConfig.reuse returns a finished result run with the same settings, and runs
    again when a setting (here the cycles, the seed) differs."""
    from dataclasses import replace

    world = replace(small_s1, plants=("toy",), folds=(("toy",),))
    first = run_evaluation(world, "random", tmp_path, EvalConfig(reps=2, seed=1, workers=1))
    stamp = (tmp_path / "runs.csv").stat().st_mtime_ns
    again = run_evaluation(world, "random", tmp_path,
                           EvalConfig(reps=2, seed=1, workers=1, reuse=True))
    assert again == first and (tmp_path / "runs.csv").stat().st_mtime_ns == stamp
    for changed in (EvalConfig(reps=3, seed=1, workers=1, reuse=True),
                    EvalConfig(reps=3, seed=2, workers=1, reuse=True)):
        result = run_evaluation(world, "random", tmp_path, changed)
        assert (result["repetitions"], result["seed"]) == (3, changed.seed)
