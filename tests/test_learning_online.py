"""The online SSL-NBV loop on a fake cycle: mechanics, metrics, exact resume."""

from __future__ import annotations

import csv

import numpy as np
import pytest
import torch

from sslnbv.learning.checkpoint import load_checkpoint
from sslnbv.learning.config import ssl_config
from sslnbv.learning.online import train_sslnbv
from test_learning_fakes import FakeCycle, fake_factory

CPU = torch.device("cpu")


def _rows(out_dir):
    with open(out_dir / "metrics.csv", newline="") as fh:
        return list(csv.DictReader(fh))


def test_tiny_run_trains_and_logs(tmp_path):
    cfg = ssl_config("tiny", iterations=12, eval_every=6, eval_cycles=2)
    path = train_sslnbv(cfg, fake_factory, tmp_path, rng_seed=0, device=CPU)
    ckpt = load_checkpoint(path)
    assert ckpt["iteration"] == 12 and ckpt["annotations"] == 12
    assert ckpt["method"] == "sslnbv" and ckpt["n_candidates"] == 6
    rows = _rows(tmp_path)
    assert [int(r["iteration"]) for r in rows] == list(range(1, 13))
    # n = 4 views per cycle: 3 iterations per cycle, a new plant every 3
    assert [int(r["cycle"]) for r in rows] == [1, 1, 1, 2, 2, 2, 3, 3, 3, 4, 4, 4]
    # step 7 starts once the buffer holds more than N = 4 samples: iteration 5
    assert [r["loss"] != "" for r in rows] == [False] * 4 + [True] * 8
    assert [r["eval_recon"] != "" for r in rows] == [i in (6, 12) for i in range(1, 13)]
    assert all(0 <= float(r["ig"]) <= 1 for r in rows)
    eps = [float(r["epsilon"]) for r in rows]
    assert eps[0] == 1.0 and eps[1] == pytest.approx(0.95) and eps == sorted(eps, reverse=True)
    # each stored target is one-hot at a view that was unvisited in its V_t
    buf = ckpt["buffer"]
    assert torch.equal(buf["mask"].sum(1), torch.ones(12))  # 12 samples, capacity 16
    executed = buf["mask"].argmax(1)
    assert torch.all(buf["view_state"][torch.arange(12), executed] == 0)
    assert torch.all(buf["target"][buf["mask"] == 0] == 0)


def test_weights_change_only_through_updates(tmp_path):
    cfg = ssl_config("tiny", iterations=4)  # buffer never exceeds N = 4: no update
    before = train_sslnbv(cfg, fake_factory, tmp_path / "a", rng_seed=1, device=CPU)
    cfg2 = ssl_config("tiny", iterations=6)
    after = train_sslnbv(cfg2, fake_factory, tmp_path / "b", rng_seed=1, device=CPU)
    m0, m1 = load_checkpoint(before)["model"], load_checkpoint(after)["model"]
    init = train_sslnbv(ssl_config("tiny", iterations=1), fake_factory, tmp_path / "c",
                        rng_seed=1, device=CPU)
    mi = load_checkpoint(init)["model"]
    assert all(torch.equal(m0[k], mi[k]) for k in m0)
    assert not all(torch.equal(m1[k], mi[k]) for k in m1)


def test_updates_per_iteration_spend_adam_steps_not_annotations(tmp_path):
    """k updates per motion: k Adam steps on each iteration that trains (5..12 with
    N = 4), still one annotation per motion; fewer than 1 is refused."""
    steps = {}
    for k in (1, 3):
        cfg = ssl_config("tiny", iterations=12, updates_per_iteration=k)
        ckpt = load_checkpoint(train_sslnbv(cfg, fake_factory, tmp_path / str(k), rng_seed=2,
                                            device=CPU))
        assert ckpt["annotations"] == 12
        steps[k] = {int(s["step"]) for s in ckpt["optimizer"]["state"].values()}
    assert steps == {1: {8}, 3: {24}}
    with pytest.raises(ValueError, match="updates_per_iteration must be at least 1"):
        ssl_config("tiny", updates_per_iteration=0)


def test_resume_equals_an_uninterrupted_run(tmp_path):
    """2 x 6 iterations with a resume in between == 12 straight, weights exactly.

    With n = 4 (3 iterations a cycle) a break at 6 falls at a cycle end; a break at 7
    falls mid-cycle, where resume must rebuild the cycle in progress."""
    straight = train_sslnbv(ssl_config("tiny", iterations=12), fake_factory,
                            tmp_path / "straight", rng_seed=3, device=CPU)
    for split in (6, 7):
        out = tmp_path / f"split{split}"
        train_sslnbv(ssl_config("tiny", iterations=split), fake_factory, out, rng_seed=3,
                     device=CPU)
        resumed = train_sslnbv(ssl_config("tiny", iterations=12), fake_factory, out,
                               rng_seed=999, resume=True, device=CPU)
        a, b = load_checkpoint(straight), load_checkpoint(resumed)
        assert all(torch.equal(a["model"][k], b["model"][k]) for k in a["model"])
        assert torch.equal(a["buffer"]["points"], b["buffer"]["points"])
        assert a["annotations"] == b["annotations"] == 12
        ra, rb = _rows(tmp_path / "straight"), _rows(out)
        drop = ("wall_time_s",)
        assert [{k: v for k, v in r.items() if k not in drop} for r in ra] == [
            {k: v for k, v in r.items() if k not in drop} for r in rb]


def test_resume_without_checkpoint_says_what_to_do(tmp_path):
    with pytest.raises(FileNotFoundError, match="no checkpoint"):
        train_sslnbv(ssl_config("tiny"), fake_factory, tmp_path, 0, resume=True, device=CPU)


def test_init_checkpoint_fine_tunes_from_weights(tmp_path):
    first = train_sslnbv(ssl_config("tiny", iterations=6), fake_factory, tmp_path / "s1", 0,
                         device=CPU)
    s2 = ssl_config("tiny", "S2", iterations=1)
    second = train_sslnbv(s2, fake_factory, tmp_path / "s2", 5, init_checkpoint=first,
                          device=CPU)
    a, b = load_checkpoint(first), load_checkpoint(second)
    assert all(torch.equal(a["model"][k], b["model"][k]) for k in a["model"])  # no update
    assert b["epsilon"] == 0.2 and b["iteration"] == 1

    def seven_views(rng):
        return FakeCycle(rng, n_candidates=7)

    with pytest.raises(ValueError, match="same view count"):
        train_sslnbv(s2, seven_views, tmp_path / "bad", 5, init_checkpoint=first, device=CPU)


def test_progress_and_epsilon_per_cycle(tmp_path):
    rows = []
    cfg = ssl_config("tiny", iterations=7, epsilon_decay_unit="cycle")
    train_sslnbv(cfg, fake_factory, tmp_path, 0, progress=rows.append, device=CPU)
    assert len(rows) == 7
    assert [r["epsilon"] for r in rows] == pytest.approx([1.0] * 3 + [0.95] * 3 + [0.95 ** 2])


def test_seed_changes_the_run(tmp_path):
    a = train_sslnbv(ssl_config("tiny", iterations=6), fake_factory, tmp_path / "a", 0,
                     device=CPU)
    b = train_sslnbv(ssl_config("tiny", iterations=6), fake_factory, tmp_path / "b", 1,
                     device=CPU)
    assert not np.array_equal(load_checkpoint(a)["buffer"]["points"].numpy(),
                              load_checkpoint(b)["buffer"]["points"].numpy())


def test_resume_with_another_config_warns(tmp_path, caplog):
    train_sslnbv(ssl_config("tiny", iterations=3), fake_factory, tmp_path, 0, device=CPU)
    with caplog.at_level("WARNING"):
        train_sslnbv(ssl_config("tiny", iterations=4, lr=0.1), fake_factory, tmp_path, 0,
                     resume=True, device=CPU)
    assert "changed config (lr)" in caplog.text
    caplog.clear()
    with caplog.at_level("WARNING"):
        train_sslnbv(ssl_config("tiny", iterations=5, lr=0.1), fake_factory, tmp_path, 0,
                     resume=True, device=CPU)
    assert "changed config" not in caplog.text  # iterations alone may change


def test_a_field_added_since_the_checkpoint_is_no_change(caplog):
    """A checkpoint written before a config field existed resumes without a warning."""
    from sslnbv.learning.trainer import warn_config_change

    with caplog.at_level("WARNING"):
        warn_config_change({"lr": 0.001}, {"lr": 0.001, "hindsight": False})
    assert "changed config" not in caplog.text
    with caplog.at_level("WARNING"):
        warn_config_change({"lr": 0.001, "hindsight": True}, {"lr": 0.001, "hindsight": False})
    assert "changed config (hindsight)" in caplog.text


def test_a_cycle_needs_two_views(tmp_path):
    with pytest.raises(ValueError, match="at least 2 views"):
        train_sslnbv(ssl_config("tiny", views_per_cycle=1), fake_factory, tmp_path, 0,
                     device=CPU)


@pytest.mark.parametrize("hindsight", [False, pytest.param(True, marks=pytest.mark.slow)])
def test_resume_is_exact_on_the_real_environment(make_cycle, tmp_path, hindsight):
    """The toy plant in small S1: a break at 4 (mid-cycle) and a resume to 8 == 8 straight,
    with hindsight labels too (the resumed cycle relabels the samples stored before)."""

    def factory(rng):
        return make_cycle(int(rng.integers(2**31)))

    def config(iterations):
        return ssl_config("tiny", iterations=iterations, hindsight=hindsight)

    straight = train_sslnbv(config(8), factory, tmp_path / "a", 0, device=CPU)
    train_sslnbv(config(4), factory, tmp_path / "b", 0, device=CPU)
    resumed = train_sslnbv(config(8), factory, tmp_path / "b", 0, resume=True, device=CPU)
    a, b = load_checkpoint(straight), load_checkpoint(resumed)
    assert a["n_candidates"] == 33
    assert all(torch.equal(a["model"][k], b["model"][k]) for k in a["model"])


def test_snapshots_are_the_run_at_their_iteration(tmp_path):
    cfg = ssl_config("tiny", iterations=10, snapshot_at=(3, 7, 50))
    train_sslnbv(cfg, fake_factory, tmp_path / "long", rng_seed=2, device=CPU)
    kept = sorted(p.name for p in (tmp_path / "long").glob("checkpoint-*.pt"))
    assert kept == ["checkpoint-3.pt", "checkpoint-7.pt"]  # 50 is beyond T = 10
    snap = load_checkpoint(tmp_path / "long" / "checkpoint-7.pt")
    assert snap["iteration"] == 7 and snap["annotations"] == 7
    short = load_checkpoint(train_sslnbv(ssl_config("tiny", iterations=7), fake_factory,
                                         tmp_path / "short", rng_seed=2, device=CPU))
    assert all(torch.equal(snap["model"][k], short["model"][k]) for k in short["model"])


def test_hindsight_labels_each_sample_with_every_later_view_of_its_cycle(make_cycle, tmp_path):
    """cfg.hindsight: the sample of the k-th state of a cycle is labelled at the views taken
    after it in that cycle, each with its true label against that state's cloud; the
    annotations stay one per motion."""
    seeds = []

    def factory(rng):
        seeds.append(int(rng.integers(2**31)))
        return make_cycle(seeds[-1])

    cfg = ssl_config("tiny", iterations=6, hindsight=True, label="share")
    ckpt = load_checkpoint(train_sslnbv(cfg, factory, tmp_path, 0, device=CPU))
    assert ckpt["annotations"] == 6
    buf = ckpt["buffer"]
    # n = 4 views: 3 samples per cycle, labelled at 3, 2 and 1 views
    assert buf["mask"].sum(1).tolist() == [3, 2, 1, 3, 2, 1]
    for c, seed in enumerate(seeds[:2]):
        samples = range(3 * c, 3 * c + 3)
        # the cycle's views from its samples: V grows by one view per state
        visited = [set(np.flatnonzero(buf["view_state"][s].numpy())) for s in samples]
        views = [*visited[0], *((visited[k + 1] - visited[k]).pop() for k in range(2)),
                 int(np.flatnonzero(buf["mask"][3 * c + 2].numpy())[0])]
        cycle = make_cycle(seed)
        cycle.reset(views[0])
        for view in views[1:]:
            cycle.step(view)
        for k, s in enumerate(samples):
            assert set(np.flatnonzero(buf["mask"][s].numpy())) == set(views[k + 1:])
            for view in views[k + 1:]:
                assert float(buf["target"][s, view]) == pytest.approx(
                    cycle.earlier_labels(view)[k], abs=1e-6)
    assert views == ckpt["extra"]["history"]  # the last cycle, as the checkpoint has it


def test_a_diverged_update_stops_with_a_clear_error_and_leaves_the_weights():
    from sslnbv.learning.buffer import ReplayBatch
    from sslnbv.learning.network import build_network
    from sslnbv.learning.trainer import make_optimizer, optimisation_step

    cfg = ssl_config("tiny")
    net = build_network(cfg.network, 6, torch.device("cpu"), torch.Generator().manual_seed(0))
    optimizer, scheduler = make_optimizer(net, 1e-3, 0.0, 0, 0.95)
    g = torch.Generator().manual_seed(1)
    points = torch.randn(4, cfg.network.n_points, 3, generator=g)
    target = torch.zeros(4, 6)
    target[:, 0] = torch.nan  # a label that should never have reached the buffer
    batch = ReplayBatch(points, torch.zeros(4, 6), target, torch.ones(4, 6))
    before = [p.detach().clone() for p in net.parameters()]
    with pytest.raises(FloatingPointError, match="diverged.*lower learning rate"):
        optimisation_step(net, optimizer, scheduler, batch, weak=True)
    assert all(torch.equal(a, b) for a, b in zip(before, net.parameters(), strict=True))
    target[:, 0] = 0.5  # the same batch, finite: an ordinary update
    assert np.isfinite(optimisation_step(net, optimizer, scheduler, batch, weak=True))
