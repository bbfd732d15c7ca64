"""Table 1 like for like: IG prediction, map integration and the whole decision, apart.

The paper's Table 1 times "the time taken to predict the IG for all 33 candidate views"
(section 2.3.1): the network's forward pass, and Voxel-NBV's ray casting through its
map. A planner's decision holds more than that. Voxel-NBV must first integrate the latest
scan into its occupancy grid; the learned planners sample P^a down to the network's
points. This module times each part on the same states, so the paper's column can be
compared with ours and the rest is shown beside it:

* **IG prediction** (the paper's measure): the learned nets' sampling of P^a and forward
  pass for all M views; Voxel-NBV's scoring of all M candidates on the map as it stands
  (the map given: no integration inside the timing).
* **Scoring the unvisited views**: what a Voxel-NBV decision actually casts.
* **Map integration**: Voxel-NBV's ray casting of the latest scan into the grid (the
  learned planners keep no map of their own: P^a is fused by the environment for every
  planner, and timed for none, as in the paper).
* **Whole decision**: ``Planner.select`` timed on its own, by a second planner instance
  fed the same observations, so ``integration + scoring`` and ``whole`` are measured
  independently and their agreement is a check.

The states are those of cycles driven by the authors' Voxel-NBV (``voxel-grid``, the
paper's baseline) on the evaluation's episodes (same plants, poses and start views as
``sslnbv evaluate --seed S --folds K``). A network's time does not depend on its weights,
so the paper-sized net is timed untrained (no paper-budget network is trained here); the
``fast`` net is the shipped one where a checkpoint is given.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from sslnbv.env import CycleState
from sslnbv.env.factory import CycleFactory
from sslnbv.evaluation.harness import plan_episodes, start_episode
from sslnbv.learning.checkpoint import load_checkpoint, network_from_checkpoint
from sslnbv.learning.config import ssl_config
from sslnbv.learning.exploration import argmax_unvisited
from sslnbv.learning.network import PCNBVNet, predict_ig, resolve_precision, sample_points
from sslnbv.planners.base import make_planner, unvisited
from sslnbv.planners.voxel import VoxelNBVPlanner, candidate_gains
from sslnbv.world.scenarios import Scenario

PARTS = ("prediction", "scoring_unvisited", "integration", "whole")
"""The timed parts of a decision (seconds per decision); a planner has those that apply."""
PAPER_TABLE1_S = {"cpu": {"learned": (0.03, 0.0047), "voxel": (22.0, 1.8)},
                  "gpu": {"learned": (0.0039, 0.00047), "voxel": (3.19, 0.0038)}}
"""The paper's Table 1 (mean, std), seconds: IG prediction for all 33 views."""


@dataclass
class Timed:
    """Per-decision times of one planner, seconds, one list per part."""

    name: str
    kind: str
    """``learned`` or ``voxel``."""
    note: str = ""
    times: dict[str, list[float]] = field(default_factory=dict)
    """Wall time of each part, seconds per decision."""
    cpu_times: dict[str, list[float]] = field(default_factory=dict)
    """CPU time of the process in each part: the work done, whatever else shares the cores
    (equal to the wall time on an idle core with one thread)."""

    def add(self, part: str, start: np.ndarray, end: np.ndarray) -> None:
        """Keep the part timed from ``start`` to ``end`` (two :func:`_clock` readings)."""
        self.times.setdefault(part, []).append(float(end[0] - start[0]))
        self.cpu_times.setdefault(part, []).append(float(end[1] - start[1]))


def _clock() -> np.ndarray:
    """(wall, process CPU) time now, seconds."""
    return np.array([time.perf_counter(), time.process_time()])


class _VoxelPair:
    """One Voxel-NBV variant as two planners on the same observations: ``split`` timed
    part by part, ``whole`` timed through ``select`` alone."""

    def __init__(self, name: str, device: str, options: dict[str, Any]) -> None:
        self.name = name
        self.split = make_planner(name, device=device, **options)
        self.whole = make_planner(name, device=device, **options)
        if not isinstance(self.split, VoxelNBVPlanner):
            raise ValueError(f"{name} is not a Voxel-NBV planner")
        self.timed = Timed(name, "voxel", f"{self.split.backend} backend")

    def reset(self, cycle, rng_seed: int) -> None:
        self.split.reset(cycle, np.random.default_rng(rng_seed))
        self.whole.reset(cycle, np.random.default_rng(rng_seed))

    def decide(self, state: CycleState, keep: bool) -> int:
        p = self.split
        assert isinstance(p, VoxelNBVPlanner)
        t0 = _clock()
        p.integrate(state)
        t1 = _clock()
        todo = unvisited(state)
        gains = np.full(len(p.ray_origins_m), np.nan)
        gains[todo] = candidate_gains(p.grid, p.ray_origins_m[todo], p.ray_directions[todo],
                                      p.cycle_config, p.backend, p.device)
        t2 = _clock()
        view = p.choose(state, gains)
        t3 = _clock()
        candidate_gains(p.grid, p.ray_origins_m, p.ray_directions, p.cycle_config, p.backend,
                        p.device)  # every candidate: the paper's "all 33 views"
        t4 = _clock()
        whole_view = self.whole.select(state)
        t5 = _clock()
        if whole_view != view:
            raise RuntimeError(f"{self.name}: the two planners on the same observations "
                               f"chose {view} and {whole_view}")
        if keep:
            self.timed.add("integration", t0, t1)
            self.timed.add("scoring_unvisited", t1, t2)
            self.timed.add("choose", t2, t3)
            self.timed.add("prediction", t3, t4)
            self.timed.add("whole", t4, t5)
        return view


class _Net:
    """A network timed as a learned planner decides: sample P^a, forward pass, argmax."""

    def __init__(self, name: str, net: PCNBVNet, device: torch.device, note: str) -> None:
        self.net, self.device = net.eval(), device
        precision = resolve_precision(net.cfg.precision, device)
        self.timed = Timed(name, "learned", f"{note}; {net.cfg.n_points} points, {precision}")
        self.rng = np.random.default_rng(0)

    def decide(self, state: CycleState, keep: bool) -> int:
        t0 = _clock()
        points = sample_points(state.accumulated, self.net.cfg.n_points, self.rng)
        ig = predict_ig(self.net, points, state.visited, self.device)
        t1 = _clock()
        view = argmax_unvisited(ig, state.visited)
        t2 = _clock()
        if keep:
            self.timed.add("prediction", t0, t1)
            self.timed.add("whole", t0, t2)
        return view


def paper_net(n_candidates: int, preset: str = "paper") -> PCNBVNet:
    """The network of ``preset`` (``paper``: the sizes of section 2.1.2), untrained."""
    torch.manual_seed(0)
    return PCNBVNet(ssl_config(preset).network, n_candidates)


def time_table1(scenario: Scenario, fold: int = 1, reps: int = 5, seed: int = 0,
                checkpoint: str | Path | None = None, voxels: tuple[str, ...] = (
                    "voxel-grid", "voxel"), nets: tuple[str, ...] = ("paper", "fast"),
                device: str = "cpu", warmup: int = 1,
                voxel_options: dict[str, Any] | None = None,
                progress: Callable[[str], None] | None = None) -> list[Timed]:
    """Every part of a decision of each planner, on the same states.

    Parameters
    ----------
    scenario : Scenario
    fold, reps, seed
        The evaluation's episodes (``plan_episodes``): the first ``reps`` of ``fold``.
    checkpoint : path, optional
        A trained network timed as ``fast (shipped)``; its sizes must be the ``fast``
        preset's to stand for that row. Without it the ``fast`` net is timed untrained.
    voxels : Voxel-NBV planner names
        The first drives the cycles (its choice is the next view).
    nets : presets whose untrained networks are timed (``paper``, ``fast``).
    device : ``cpu`` or a CUDA device; Voxel-NBV scores on torch there, numba on the CPU.
    warmup : decisions at the start of the first cycle run but not kept (numba's
        compilation, torch's first call).
    voxel_options : fields of ``VoxelNBVConfig`` set on every Voxel-NBV planner (tests).

    Returns
    -------
    One :class:`Timed` per planner, the voxel variants first.
    """
    if not voxels:
        raise ValueError("Table 1 needs a Voxel-NBV planner to drive the cycles")
    dev = torch.device(device)
    m = scenario.n_candidates
    pairs = [_VoxelPair(v, device, voxel_options or {}) for v in voxels]
    learned: list[_Net] = []
    trained_fast = False
    if checkpoint is not None:
        net = network_from_checkpoint(load_checkpoint(checkpoint, map_location=dev), dev)
        trained_fast = net.cfg == ssl_config("fast").network
        learned.append(_Net("fast (trained)" if trained_fast else "trained", net, dev,
                            f"weights of {Path(str(checkpoint)).name}"))
    for preset in nets:
        if preset == "fast" and trained_fast:
            continue
        learned.append(_Net(preset, paper_net(m, preset).to(dev), dev, "untrained weights"))
    test = scenario.test_plants(fold)
    factory = CycleFactory(scenario, test)
    episodes = plan_episodes(scenario, {fold: test}, reps, seed)
    done = 0
    for e in episodes:
        cycle, state = start_episode(factory, e, pairs[0].split)
        pairs[0].whole.reset(cycle, np.random.default_rng(e.seed))
        for p in pairs[1:]:
            p.reset(cycle, e.seed)
        while not cycle.done:
            keep = done >= warmup
            view = pairs[0].decide(state, keep)
            for p in pairs[1:]:
                p.decide(state, keep)
            for n in learned:
                n.decide(state, keep)
            done += 1
            state = cycle.step(view)
        if progress is not None:
            progress(f"cycle {e.rep + 1}/{reps} ({e.plant}): {done} decisions")
    return [p.timed for p in pairs] + [n.timed for n in learned]


def _cell(values: list[float] | None) -> str:
    if not values:
        return "–"
    a = np.asarray(values)
    std = float(np.std(a, ddof=1)) if len(a) > 1 else 0.0
    return f"{_fmt(float(a.mean()))} ± {_fmt(std)}"


def _fmt(x: float) -> str:
    return f"{x:.3g}" if x >= 1e-3 else f"{x:.2g}"


def table1_markdown(rows: list[Timed], device: str = "cpu", cpu: bool = False) -> list[str]:
    """Table 1 with the paper's column beside ours: mean ± std (s) over the decisions, of
    the wall time, or with ``cpu`` of the process's CPU time."""
    paper = PAPER_TABLE1_S["gpu" if device.startswith("cuda") else "cpu"]
    lines = ["| planner | IG prediction, all M views (the paper's measure) | paper | "
             "scoring the unvisited views | map integration | whole decision | decisions |",
             "|---|---|---|---|---|---|---|"]
    for r in rows:
        ref, t = paper[r.kind], r.cpu_times if cpu else r.times
        lines.append(f"| {r.name} ({r.note}) | {_cell(t.get('prediction'))} | "
                     f"{ref[0]:g} ± {ref[1]:g} | {_cell(t.get('scoring_unvisited'))} | "
                     f"{_cell(t.get('integration'))} | {_cell(t.get('whole'))} | "
                     f"{len(t.get('whole', []))} |")
    return lines


def to_json(rows: list[Timed]) -> list[dict]:
    """The raw times, for the record."""
    return [{"name": r.name, "kind": r.kind, "note": r.note, "times_s": r.times,
             "cpu_times_s": r.cpu_times} for r in rows]
