"""Offline PC-NBV: strongly labelled samples (A_off = F x M), strong loss, resume."""

from __future__ import annotations

import csv

import numpy as np
import torch

from sslnbv.env import ReconstructionCycle
from sslnbv.learning.checkpoint import load_checkpoint
from sslnbv.learning.config import offline_config
from sslnbv.learning.offline import train_pcnbv
from test_learning_fakes import FakeCycle

CPU = torch.device("cpu")


class RecordingFactory:
    """Fake cycles that remember every (P^a, label) so labels can be checked."""

    def __init__(self) -> None:
        self.cycles: list[ReconstructionCycle] = []

    def __call__(self, rng: np.random.Generator) -> ReconstructionCycle:
        self.cycles.append(FakeCycle(rng))
        return self.cycles[-1]


def test_samples_carry_the_true_ig_of_every_view(tmp_path):
    cfg = offline_config("tiny", epochs=1, label="share")
    factory = RecordingFactory()
    ckpt = load_checkpoint(train_pcnbv(cfg, factory, tmp_path, 0, device=CPU))
    assert ckpt["method"] == "pcnbv"
    assert ckpt["annotations"] == 12 * 6  # A_off = F x M
    buf = ckpt["buffer"]
    assert len(buf["points"]) == 12 and torch.all(buf["mask"] == 1)
    # n = 4 views: 3 samples per cycle, taken after 1, 2 and 3 views
    assert buf["view_state"].sum(1).tolist() == [1.0, 2.0, 3.0] * 4
    # labels are Eq. 2 IG of all views: 0 for visited views of the fake plant, else in (0, 1]
    labels, visited = buf["target"], buf["view_state"] == 1
    assert torch.all(labels[visited] == 0) and torch.all(labels[~visited] > 0)
    # first sample of a cycle: IG of view v = share of its points not seen from the start
    first_cycle = factory.cycles[1]  # cycles[0] only told the trainer M
    start = int(buf["view_state"][0].argmax())
    seen = first_cycle.source.views[start]
    expected = [np.mean(~np.isin(first_cycle.source.views[v], seen)) for v in range(6)]
    np.testing.assert_allclose(labels[0].numpy(), expected, rtol=1e-6)


def test_training_lowers_the_strong_loss(tmp_path):
    cfg = offline_config("tiny", n_samples=24, epochs=30, batch_size=8)
    train_pcnbv(cfg, RecordingFactory(), tmp_path, 0, device=CPU)
    with open(tmp_path / "metrics.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    losses = [float(r["loss"]) for r in rows]
    assert len(rows) == 30 and int(rows[-1]["iteration"]) == 30 * 3
    assert np.mean(losses[-5:]) < 0.5 * np.mean(losses[:3])


def test_resume_equals_an_uninterrupted_run(tmp_path):
    straight = train_pcnbv(offline_config("tiny", epochs=4), RecordingFactory(),
                           tmp_path / "a", 2, device=CPU)
    train_pcnbv(offline_config("tiny", epochs=2), RecordingFactory(), tmp_path / "b", 2,
                device=CPU)
    resumed = train_pcnbv(offline_config("tiny", epochs=4), RecordingFactory(),
                          tmp_path / "b", 0, resume=True, device=CPU)
    a, b = load_checkpoint(straight), load_checkpoint(resumed)
    assert all(torch.equal(a["model"][k], b["model"][k]) for k in a["model"])
    assert a["iteration"] == b["iteration"] == 4 * 3


def test_offline_eval_column(tmp_path):
    cfg = offline_config("tiny", epochs=2, eval_every=1, eval_cycles=2)
    train_pcnbv(cfg, RecordingFactory(), tmp_path, 0, device=CPU)
    with open(tmp_path / "metrics.csv", newline="") as fh:
        scores = [float(r["eval_recon"]) for r in csv.DictReader(fh)]
    assert len(scores) == 2 and all(0 < s <= 1 for s in scores)


def test_pcnbv_labels_are_the_ground_truth_coverage_gains(tmp_path):
    factory = RecordingFactory()
    ckpt = load_checkpoint(train_pcnbv(offline_config("tiny", epochs=1), factory, tmp_path,
                                       0, device=CPU))
    assert ckpt["train_config"]["label"] == "coverage"
    labels, first_cycle = ckpt["buffer"]["target"], factory.cycles[1]
    plant, views = first_cycle.source.plant, first_cycle.source.views
    start = int(ckpt["buffer"]["view_state"][0].argmax())
    # fake views see subsets of P^o exactly: coverage gain = new plant points / |P^o|
    expected = [len(np.setdiff1d(views[v], views[start])) / len(plant) for v in range(6)]
    np.testing.assert_allclose(labels[0].numpy(), expected, rtol=1e-6)
    share = [np.mean(~np.isin(views[v], views[start])) for v in range(6)]
    assert not np.allclose(labels[0].numpy(), share)  # not Eq. 2's share
