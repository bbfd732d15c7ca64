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
from sslnbv.learning.checkpoint import load_checkpoint, network_from_checkpoint
from sslnbv.learning.network import pick_device, predict_ig, sample_points
from sslnbv.planners.base import Planner


class LearnedPlanner(Planner):
    """Greedy next-best view from a trained DL-NBV network (step 2 without exploration).

    Parameters
    ----------
    checkpoint : path
        A checkpoint written by online (SSL-NBV) or offline (PC-NBV) training.
    device : torch.device, optional
        Default :func:`~sslnbv.learning.network.pick_device`.
    """

    def __init__(self, checkpoint: str | Path | None = None,
                 device: torch.device | None = None) -> None:
        if checkpoint is None:
            raise ValueError("a learned planner needs a checkpoint: pass checkpoint=PATH "
                             "(train one with the SSL-NBV or PC-NBV trainer)")
        self.device = device or pick_device()
        ckpt = load_checkpoint(checkpoint, map_location=self.device)
        self.method = str(ckpt["method"])
        self.label = str(ckpt["train_config"].get("label", "share"))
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
        super().reset(cycle, rng)

    def predict(self, state: CycleState) -> np.ndarray:
        """(M,) predicted IG for every candidate from (P^a_t, V_t)."""
        points = sample_points(state.accumulated, self.net.cfg.n_points, self.rng)
        start = time.perf_counter()
        ig = predict_ig(self.net, points, state.visited, self.device)
        self.predict_times_s.append(time.perf_counter() - start)
        return ig

    def select(self, state: CycleState) -> int:
        return self.choose(state, self.predict(state))
