"""The learned planners in the registry, and a smoke run on the real environment."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from sslnbv.learning.checkpoint import load_checkpoint
from sslnbv.learning.config import offline_config, ssl_config
from sslnbv.learning.offline import train_pcnbv
from sslnbv.learning.online import train_sslnbv
from sslnbv.planners import make_planner, planner_names
from test_learning_fakes import FakeCycle, fake_factory

CPU = torch.device("cpu")


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory):
    out = tmp_path_factory.mktemp("run")
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        return train_sslnbv(ssl_config("tiny", iterations=6), fake_factory, out, 0, device=CPU)
    finally:
        torch.set_num_threads(threads)


def test_registered_under_both_names(checkpoint):
    assert {"sslnbv", "pcnbv"} <= set(planner_names())
    planner = make_planner("sslnbv", checkpoint=checkpoint, device=CPU)
    assert planner.name == "sslnbv" and planner.method == "sslnbv"
    with pytest.raises(ValueError, match="needs a checkpoint"):
        make_planner("pcnbv")


def test_select_is_argmax_of_predictions_among_unvisited(checkpoint):
    planner = make_planner("pcnbv", checkpoint=checkpoint, device=CPU)
    cycle = FakeCycle(np.random.default_rng(4))
    planner.reset(cycle, np.random.default_rng(0))
    state = cycle.reset(2)
    seen = [2]
    while state.step < 6:
        view = planner.select(state)
        assert view not in seen
        # the same points (same rng) give the same prediction: the pick is its argmax
        planner.rng = np.random.default_rng(state.step)
        pred = planner.predict(state)
        planner.rng = np.random.default_rng(state.step)
        assert planner.select(state) == view
        assert view == max((v for v in range(6) if v not in seen), key=lambda v: pred[v])
        state = cycle.step(view)
        seen.append(view)
    assert len(planner.predict_times_s) > 0


def test_view_count_mismatch_is_refused(checkpoint):
    planner = make_planner("sslnbv", checkpoint=checkpoint, device=CPU)
    with pytest.raises(ValueError, match="trained on this view set"):
        planner.reset(FakeCycle(np.random.default_rng(0), n_candidates=5),
                      np.random.default_rng(0))


def test_smoke_real_environment(make_cycle, tmp_path):
    """Online and offline training, then planning, on the toy plant in small S1."""

    def factory(rng):
        return make_cycle(int(rng.integers(2**31)))

    cfg = ssl_config("tiny", iterations=5, eval_every=5, eval_cycles=1)
    ckpt = train_sslnbv(cfg, factory, tmp_path / "ssl", 0, device=CPU)
    loaded = load_checkpoint(ckpt)
    assert loaded["n_candidates"] == 33 and loaded["iteration"] == 5
    off = train_pcnbv(offline_config("tiny", n_samples=3, epochs=1), factory,
                      tmp_path / "off", 0, device=CPU)
    assert load_checkpoint(off)["annotations"] == 3 * 33
    for name, path in (("sslnbv", ckpt), ("pcnbv", off)):
        planner = make_planner(name, checkpoint=path, device=CPU)
        cycle = make_cycle(7)
        planner.reset(cycle, np.random.default_rng(0))
        state = cycle.reset(0)
        for _ in range(3):
            state = cycle.step(planner.select(state))
        assert len(set(state.history)) == 4 and 0 < state.recon_ratio[-1] <= 1
