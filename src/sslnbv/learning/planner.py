"""The learned planners: argmax of the predicted IG among unvisited views.

Registered as ``"sslnbv"`` (online, weakly supervised) and ``"pcnbv"`` (offline, strongly
supervised) through the ``sslnbv.planners`` entry points of ``pyproject.toml``, so the
planners layer never imports this one; both run a trained
:class:`~sslnbv.learning.network.PCNBVNet` from a checkpoint and differ only in how that
checkpoint was trained::

    planner = make_planner("sslnbv", checkpoint="runs/s1/checkpoint.pt")
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import torch

from sslnbv.env import CycleState, ReconstructionCycle
from sslnbv.learning.augment import CandidateSymmetry, candidate_symmetry, turn_points
from sslnbv.learning.checkpoint import checkpoint_meta, load_checkpoint, network_from_checkpoint
from sslnbv.learning.network import network_points, pick_device, predict_ig
from sslnbv.planners.base import Planner


def vote_turns(votes: int, n: int) -> np.ndarray:
    """The turns (in steps of a candidate set with ``n`` turns) of ``votes`` votes,
    evenly spaced: each turn ``votes // n`` or one more times, in order."""
    return np.arange(votes) * n // votes


class LearnedPlanner(Planner):
    """Greedy next-best view from a trained DL-NBV network (step 2 without exploration).

    Parameters
    ----------
    checkpoint : path
        A checkpoint written by online (SSL-NBV) or offline (PC-NBV) training.
    device : torch.device, optional
        Default :func:`~sslnbv.learning.network.pick_device`.
    votes : int
        Ours, not the paper's: the predicted IG is the mean over this many turns of the
        world about the axis of a full-cylinder candidate set (evenly spaced among its
        symmetries, :func:`~sslnbv.learning.augment.candidate_symmetry`), each on its own
        sample of P^a. A turn maps candidates onto candidates, so every vote predicts the
        same M gains; 1 (default) is the paper's single prediction.
    mirror : bool
        Ours, not the paper's: each vote also predicts on the mirror image of its turned
        world (the cylinder is its own mirror image,
        :attr:`~sslnbv.learning.augment.CandidateSymmetry.mirror`), 2 x ``votes``
        predictions in all.

    A network with organ channels (``NetworkConfig.input_organs``) reads the labels the
    cycle's segmenter gives each capture; evaluation runs the checkpoint's own segmenter
    (:func:`~sslnbv.evaluation.crossval.prepare_evaluation`).
    """

    def __init__(self, checkpoint: str | Path | None = None,
                 device: torch.device | None = None, votes: int = 1,
                 mirror: bool = False) -> None:
        if checkpoint is None:
            raise ValueError("a learned planner needs a checkpoint: a training run's "
                             "checkpoint.pt, or a shipped network such as s1-fold1 (train "
                             "one with the SSL-NBV or PC-NBV trainer)")
        if votes < 1:
            raise ValueError(f"votes must be at least 1, got {votes}")
        self.votes, self.mirror = votes, mirror
        self.symmetry: CandidateSymmetry | None = None
        self.device = device or pick_device()
        ckpt = load_checkpoint(checkpoint, map_location=self.device)
        meta = checkpoint_meta(ckpt)
        self.method, self.label = meta.method, meta.label
        """The IG label the network predicts (a checkpoint's own, see geometry.metrics)."""
        self.gain_label = f"predicted IG ({self.label})"
        self.net = network_from_checkpoint(ckpt, self.device).eval()
        self.predict_times_s: list[float] = []
        """Wall time of every IG prediction (all M views at once), section 2.3.1."""

    def reset(self, cycle: ReconstructionCycle, rng: np.random.Generator) -> None:
        if cycle.n_candidates != self.net.n_candidates:
            raise ValueError(f"the checkpoint predicts {self.net.n_candidates} views, this "
                             f"cycle has {cycle.n_candidates}; use a checkpoint trained on "
                             f"this view set")
        if self.votes > 1 or self.mirror:
            self.symmetry = candidate_symmetry(cycle.candidates)
            if self.symmetry is None:
                asked = f"votes={self.votes}" + (" with mirror" if self.mirror else "")
                raise ValueError(f"{asked} needs candidates on a full cylinder (S1, S2); "
                                 f"this view set has no rotational symmetry: use votes=1"
                                 + (" without mirror" if self.mirror else ""))
            if self.mirror and self.symmetry.mirror is None:
                raise ValueError("mirror votes need a view set that is its own mirror "
                                 "image (S1, S2); this one is not: leave mirror off")
        super().reset(cycle, rng)

    def predict(self, state: CycleState) -> np.ndarray:
        """(M,) predicted IG for every candidate from (P^a_t, V_t)."""
        start = time.perf_counter()
        if self.symmetry is None:
            points = network_points(state, self.net.cfg, self.rng)
            ig = predict_ig(self.net, points, state.visited, self.device)
        else:
            ig = self._voted(state, self.symmetry)
        self.predict_times_s.append(time.perf_counter() - start)
        return ig

    def _voted(self, state: CycleState, sym: CandidateSymmetry) -> np.ndarray:
        """The mean prediction over :attr:`votes` turns (each also mirrored with
        :attr:`mirror`); in transformed world t, candidate j is the original candidate
        ``src[t, j]``."""
        turns = vote_turns(self.votes, len(sym.angles_rad))
        worlds = [(int(k), m) for m in (False, True)[:1 + self.mirror] for k in turns]
        points = np.stack([turn_points(network_points(state, self.net.cfg, self.rng), sym, k, m)
                           for k, m in worlds])
        src = np.stack([sym.transform_source(k, m) for k, m in worlds])  # (worlds, M)
        ig = np.zeros(len(state.visited), dtype=np.float64)
        np.add.at(ig, src, predict_ig(self.net, points.astype(np.float32), state.visited[src],
                                      self.device))  # one forward pass for all worlds
        return (ig / len(worlds)).astype(np.float32)

    def select(self, state: CycleState) -> int:
        return self.choose(state, self.predict(state))
