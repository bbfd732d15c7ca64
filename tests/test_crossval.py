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
