"""Reconstruction cycles for evaluation and K-fold cross-validation (section 2.3.1).

Episodes (plant, placement, start view, sensor seed) are drawn from ``(seed, fold, rep)``
alone, never from the planner, so every planner meets the same poses and start views:
differences between planners are paired, not luck.
"""

from __future__ import annotations

import csv
import json
import os
import time
from collections.abc import Callable, Iterable
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from multiprocessing import get_context
from pathlib import Path

import numpy as np

from sslnbv.env.cycle import CycleState, ReconstructionCycle
from sslnbv.env.factory import CycleFactory, dataset_placements
from sslnbv.evaluation.stats import summarize
from sslnbv.planners.base import (
    Planner,
    PlannerFactory,
    make_planner,
    planner_factory,
    register_planner,
)
from sslnbv.world.scenarios import Placement, Scenario


@dataclass(frozen=True)
class Episode:
    """One evaluation cycle, fixed before any planner runs."""

    fold: int
    rep: int
    plant: str
    placement: Placement | str
    """A simulated placement, or a placement directory of a dataset."""
    start_view: int
    seed: int
    """Seeds the sensor noise and the planner's own generator."""


@dataclass
class CycleRecord:
    """What happened in one cycle."""

    episode: Episode
    views: list[int] = field(default_factory=list)
    ig: list[float] = field(default_factory=list)
    recon_ratio: list[float] = field(default_factory=list)
    plan_time_s: list[float] = field(default_factory=list)
    label: list[float] = field(default_factory=list)
    """The cycle's IG label of each view (equal to ``ig`` for Eq. 2's share)."""


def plan_episodes(scenario: Scenario, folds: dict[int, tuple[str, ...]], reps: int, seed: int,
                  dataset: Path | None = None) -> list[Episode]:
    """``reps`` episodes per fold; ``folds`` maps the paper's 1-based fold number to its
    test plants, and the fold number (not its position) seeds the episodes."""
    episodes = []
    for k, test_plants in folds.items():
        for r in range(reps):
            rng = np.random.default_rng([seed, k, r])
            plant = str(rng.choice(test_plants))
            placement: Placement | str = (
                str(rng.choice(dataset_placements(dataset, plant))) if dataset is not None
                else scenario.sample_placement(rng))
            start = int(rng.integers(scenario.n_candidates))
            episodes.append(Episode(k, r, plant, placement, start, int(rng.integers(2**62))))
    return episodes


def start_episode(factory: CycleFactory, episode: Episode,
                  planner: Planner) -> tuple[ReconstructionCycle, CycleState]:
    """The episode's cycle, ``planner`` reset on it and the start view observed."""
    seeds = np.random.SeedSequence(episode.seed).spawn(2)
    sensor_rng, planner_rng = (np.random.default_rng(s) for s in seeds)
    if isinstance(episode.placement, str):
        cycle = factory.replay(episode.plant, episode.placement)
    else:
        cycle = factory.simulate(episode.plant, episode.placement, sensor_rng)
    if cycle.ground_truth is None:
        raise ValueError(f"{episode.plant}: the sensor gives no ground truth, so R cannot be "
                         "measured; give the driver a ground_truth() method, use a scenario "
                         "that merges all views (--scenario rw), or record a dataset")
    planner.reset(cycle, planner_rng)
    return cycle, cycle.reset(planner.start_view(episode.start_view))


def run_episode(factory: CycleFactory, episode: Episode, planner: Planner) -> CycleRecord:
    """Start view, then n - 1 planner choices; R and planning time after every view."""
    cycle, state = start_episode(factory, episode, planner)
    record = CycleRecord(episode)
    while not cycle.done:
        t0 = time.perf_counter()
        view = planner.select(state)
        record.plan_time_s.append(time.perf_counter() - t0)
        state = cycle.step(view)
    record.views, record.ig, record.label = list(state.history), list(state.ig), list(state.label)
    record.recon_ratio = list(state.recon_ratio)
    return record


# -- parallel execution: one factory and planner per worker process ----------------------
MIN_EPISODES_PER_POOL = 8
"""Fewer episodes run in this process: starting workers (imports, plants) costs ~10 s."""
_WORKER: tuple[CycleFactory, Planner] | None = None


def _init_worker(factory: CycleFactory, planner_name: str, planner: PlannerFactory,
                 planner_kwargs: dict) -> None:
    """``planner`` comes pickled by reference, so a planner registered at run time (by a
    script or a test module) is registered in the worker too."""
    global _WORKER
    try:
        import torch

        torch.set_num_threads(1)  # workers already use every core
    except ImportError:
        pass
    register_planner(planner_name)(planner)
    _WORKER = (factory, make_planner(planner_name, **planner_kwargs))


def _run_in_worker(episode: Episode) -> CycleRecord:
    assert _WORKER is not None
    return run_episode(_WORKER[0], episode, _WORKER[1])


def run_episodes(factory: CycleFactory, planner_name: str, episodes: list[Episode],
                 planner_kwargs: dict | None = None, workers: int | None = None,
                 progress: Callable[[], None] | None = None,
                 on_record: Callable[[CycleRecord], None] | None = None) -> list[CycleRecord]:
    """Run ``episodes`` with a planner, over ``workers`` processes (default: all cores);
    ``progress()`` and ``on_record(record)`` are called after each episode.

    Results come back in episode order whatever the number of workers.
    """
    kwargs = planner_kwargs or {}
    workers = min(workers or os.cpu_count() or 1, len(episodes)) or 1
    if factory.sensor is not None:
        workers = 1  # one robot
    planner = make_planner(planner_name, **kwargs)  # here: bad names and paths fail clearly
    if workers == 1 or len(episodes) < MIN_EPISODES_PER_POOL:
        return [_done(run_episode(factory, e, planner), progress, on_record)
                for e in episodes]
    ctx = get_context("spawn")  # fork is unsafe with torch / Open3D threads
    init = (factory, planner_name, planner_factory(planner_name), kwargs)
    with ProcessPoolExecutor(workers, ctx, _init_worker, init) as ex:
        return [_done(r, progress, on_record)
                for r in ex.map(_run_in_worker, episodes, chunksize=1)]


def _done(record: CycleRecord, progress: Callable[[], None] | None,
          on_record: Callable[[CycleRecord], None] | None = None) -> CycleRecord:
    if on_record is not None:
        on_record(record)
    if progress is not None:
        progress()
    return record


# -- results ------------------------------------------------------------------------------
def summary_of(records: list[CycleRecord], scenario: str, planner: str) -> dict:
    recon = np.array([r.recon_ratio for r in records])
    times = np.concatenate([r.plan_time_s for r in records]) if records else np.zeros(0)
    per_fold = {}
    for k in sorted({r.episode.fold for r in records}):
        fold_recon = np.array([r.recon_ratio for r in records if r.episode.fold == k])
        per_fold[str(k)] = summarize(fold_recon, np.zeros(0))["recon_ratio_mean"]
    return {"scenario": scenario, "planner": planner, **summarize(recon, times),
            "recon_ratio_mean_per_fold": per_fold}


def write_results(out_dir: Path, records: list[CycleRecord], scenario: str, planner: str,
                  extra: dict | None = None) -> dict:
    """Write ``summary.json``, ``runs.csv`` and ``recon_ratio.png`` (docs/dataset-format.md)."""
    from sslnbv.evaluation.figures import plot_recon_curves

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    summary = {**summary_of(records, scenario, planner), **(extra or {})}
    (out_dir / "summary.json").write_text(json.dumps(summary, indent=1))
    write_runs_csv(out_dir / "runs.csv", records)
    plot_recon_curves([summary], out_dir / "recon_ratio.png")
    return summary


RUN_COLUMNS = ("fold", "rep", "plant", "placement", "start_view", "step", "view", "ig",
               "label", "recon_ratio", "plan_time_s")


def write_runs_csv(path: Path, records: Iterable[CycleRecord]) -> None:
    """One row per view of every cycle (long format)."""
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(RUN_COLUMNS)
        for r in records:
            e = r.episode
            place = e.placement if isinstance(e.placement, str) else e.placement.label()
            times = [0.0, *r.plan_time_s]  # the start view is not planned
            for i, view in enumerate(r.views):
                w.writerow([e.fold, e.rep, e.plant, place, e.start_view, i + 1, view,
                            f"{r.ig[i]:.6f}", f"{r.label[i]:.6f}", f"{r.recon_ratio[i]:.6f}",
                            f"{times[i]:.6f}"])


def read_runs_csv(path: Path) -> dict[tuple[int, int], list[float]]:
    """R curves of a ``runs.csv`` keyed by (fold, rep), for paired comparisons."""
    curves: dict[tuple[int, int], list[float]] = {}
    with open(path) as f:
        for row in csv.DictReader(f):
            curves.setdefault((int(row["fold"]), int(row["rep"])), []).append(
                float(row["recon_ratio"]))
    return curves
