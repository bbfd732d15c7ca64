"""The k-actor mode of online training (``train --actors K``), its actors in this process:
k = 1 is the sequential loop, k > 1 interleaves robots and records staleness."""

from __future__ import annotations

import csv

import pytest
import torch

from sslnbv.learning.actors import ActorConfig, actor_seed, train_actors
from sslnbv.learning.checkpoint import load_checkpoint
from sslnbv.learning.config import ssl_config
from sslnbv.learning.online import train_sslnbv
from test_learning_fakes import fake_factory

CPU = torch.device("cpu")


def rows_of(run_dir) -> list[dict]:
    with open(run_dir / "metrics.csv", newline="") as fh:
        return list(csv.DictReader(fh))


def same_weights(a, b) -> bool:
    ma, mb = load_checkpoint(a)["model"], load_checkpoint(b)["model"]
    return ma.keys() == mb.keys() and all(torch.equal(ma[k], mb[k]) for k in ma)


def test_one_actor_is_the_sequential_loop(tmp_path):
    cfg = ssl_config("tiny", iterations=16)
    seq = train_sslnbv(cfg, fake_factory, tmp_path / "seq", rng_seed=4, device=CPU)
    one = train_actors(cfg, ActorConfig(1), fake_factory, tmp_path / "k1", 4, device=CPU)
    assert same_weights(seq, one)
    columns = ("view", "loss", "epsilon", "label", "cycle")
    assert [[r[c] for c in columns] for r in rows_of(tmp_path / "seq")] == \
        [[r[c] for c in columns] for r in rows_of(tmp_path / "k1")]
    assert {r["staleness"] for r in rows_of(tmp_path / "k1")} == {"0"}


def test_one_actor_with_hindsight_is_the_sequential_loop(tmp_path):
    cfg = ssl_config("tiny", iterations=10, hindsight=True)
    seq = train_sslnbv(cfg, fake_factory, tmp_path / "seq", rng_seed=2, device=CPU)
    one = train_actors(cfg, ActorConfig(1), fake_factory, tmp_path / "k1", 2, device=CPU)
    assert same_weights(seq, one)


def test_three_actors_interleave_and_record_staleness(tmp_path):
    cfg = ssl_config("tiny", iterations=14)
    path = train_actors(cfg, ActorConfig(3, sync_every=2), fake_factory, tmp_path, 0,
                        device=CPU)
    rows = rows_of(tmp_path)
    assert [int(r["actor"]) for r in rows] == [0, 1, 2] * 4 + [0, 1]  # 14: a short round
    ckpt = load_checkpoint(path)
    assert ckpt["iteration"] == 14 and ckpt["annotations"] == 14
    assert ckpt["extra"]["actors"] == 3
    stale = [int(r["staleness"]) for r in rows]
    # updates start at iteration 5 (buffer > N = 4); weights refreshed every 2 rounds (6
    # motions), so a sample can be up to 2 rounds of updates old
    assert stale[:5] == [0] * 5 and max(stale) > 0 and max(stale) <= 6
    # each robot has its own cycles: distinct plants per actor from the same seed
    assert actor_seed(0, 0) == 0 and len({actor_seed(0, j) for j in range(3)}) == 3


@pytest.mark.parametrize("actors, change, message", [
    (ActorConfig(2), {"hindsight": True}, "hindsight labels need one actor"),
    (ActorConfig(0), {}, "at least 1"),
])
def test_bad_actor_settings_are_refused(tmp_path, actors, change, message):
    cfg = ssl_config("tiny", iterations=4, **change)
    with pytest.raises(ValueError, match=message):
        train_actors(cfg, actors, fake_factory, tmp_path, 0, device=CPU)


def test_resume_is_refused(tmp_path):
    with pytest.raises(ValueError, match="not available with actors"):
        train_actors(ssl_config("tiny"), ActorConfig(1), fake_factory, tmp_path, 0,
                     resume=True, device=CPU)
