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
from typing import Any

import numpy as np

from sslnbv.env.cycle import CycleState, ReconstructionCycle
from sslnbv.env.factory import CycleFactory, dataset_placements
from sslnbv.evaluation.stats import pad_curves, summarize
from sslnbv.planners.base import (
    Planner,
    PlannerFactory,
    make_planner,
    planner_factory,
    register_planner,
)
from sslnbv.world.mesh import ORGANS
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
    distance_m: list[float] = field(default_factory=list)
    """Camera path length travelled after each view (0.0 at the start view)."""
    organ_recon_ratio: dict[str, list[float]] = field(default_factory=dict)
    """R of each organ of the plant after each view (where the plant's organs are known)."""
    n_views: int = 0
    """The views the cycle could take (n); more than ``len(views)`` where it stopped."""
    best_gain: list[float] = field(default_factory=list)
    """The planner's best score (:func:`best_gain`) at the decision that led to each view
    after the start view; NaN for a planner that does not score views."""


@dataclass(frozen=True)
class StopRule:
    """When a cycle may end before its n views (ours; the paper's cycles always take n,
    and its section 4.2 names knowing when to stop as open). Both rules are off by
    default: the paper's fixed-n protocol."""

    gain_ratio: float | None = None
    """Stop when the planner's best gain among the unvisited views falls under this share
    of the largest such best gain of the cycle's decisions so far: a unit-free threshold
    on a predicted (learned), estimated (Voxel-NBV) or true (oracles) gain. The peak, not
    the first decision's, because Voxel-NBV's gain grows over the first views (the
    surface it counts near is found as they come). No effect on a planner that does not
    score views."""
    distance_budget_m: float | None = None
    """Stop rather than make a move that takes the camera's path past this length."""

    def __post_init__(self) -> None:
        for name in ("gain_ratio", "distance_budget_m"):
            value = getattr(self, name)
            if value is not None and value < 0:
                raise ValueError(f"{name} must be >= 0, got {value}")

    def stops(self, cycle: ReconstructionCycle, view: int, best: float | None,
              peak: float | None) -> bool:
        """Whether the cycle ends instead of moving to ``view``, the planner's choice;
        ``best`` is its best gain now, ``peak`` the largest one of the cycle so far."""
        if (self.gain_ratio is not None and best is not None and peak is not None
                and best < self.gain_ratio * peak):
            return True
        if self.distance_budget_m is None:
            return False
        return cycle.state.distance_m[-1] + cycle.travel_m(view) > self.distance_budget_m


def best_gain(planner: Planner) -> float | None:
    """The planner's best score of an unvisited view at its latest ``select``, or None for
    a planner that does not score views."""
    gains = planner.last_gains
    if gains is None or np.all(np.isnan(gains)):
        return None
    return float(np.nanmax(gains))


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
                         "that merges all views (the rw scenario), or record a dataset")
    planner.reset(cycle, planner_rng)
    return cycle, cycle.reset(planner.start_view(episode.start_view))


def run_episode(factory: CycleFactory, episode: Episode, planner: Planner,
                stop: StopRule | None = None) -> CycleRecord:
    """Start view, then n - 1 planner choices, or fewer where ``stop`` ends the cycle;
    R, distance travelled and planning time after every view."""
    cycle, state = start_episode(factory, episode, planner)
    record = CycleRecord(episode, n_views=cycle.n_views)
    peak: float | None = None
    while not cycle.done:
        t0 = time.perf_counter()
        view = planner.select(state)
        elapsed = time.perf_counter() - t0
        best = best_gain(planner)
        peak = best if peak is None or best is None else max(peak, best)
        if stop is not None and stop.stops(cycle, view, best, peak):
            break
        record.plan_time_s.append(elapsed)
        record.best_gain.append(np.nan if best is None else best)
        state = cycle.step(view)
    record.views, record.ig, record.label = list(state.history), list(state.ig), list(state.label)
    record.recon_ratio, record.distance_m = list(state.recon_ratio), list(state.distance_m)
    record.organ_recon_ratio = {k: list(v) for k, v in state.organ_recon_ratio.items()}
    return record


# -- parallel execution: every batch's factory and planner in each worker process -------
MIN_EPISODES_PER_POOL = 8
"""Fewer episodes run in this process: starting workers (imports, plants) costs ~10 s."""


@dataclass(frozen=True)
class EpisodeBatch:
    """Episodes run by one planner, built with ``planner_kwargs`` (``move_cost_per_m``
    included), on ``factory``; ``stop`` may end their cycles early."""

    factory: CycleFactory
    planner: str
    episodes: list[Episode]
    planner_kwargs: dict[str, Any] = field(default_factory=dict)
    stop: StopRule | None = None


_WORKER: list[tuple[CycleFactory, str, dict, StopRule | None]] = []
_PLANNERS: dict[int, Planner] = {}  # a worker's planner of each batch, built on first use


def one_thread() -> None:
    """This process computes on one thread: its pool's workers already use every core
    (k-d tree queries and torch alike)."""
    os.environ["OMP_NUM_THREADS"] = "1"
    try:
        import torch

        torch.set_num_threads(1)
    except ImportError:
        pass


def _init_worker(specs: list[tuple[CycleFactory, str, PlannerFactory, dict, StopRule | None]]
                 ) -> None:
    """Each planner comes pickled by reference, so a planner registered at run time (by a
    script or a test module) is registered in the worker too."""
    global _WORKER
    one_thread()
    for _, name, planner, _, _ in specs:
        register_planner(name)(planner)
    _WORKER = [(factory, name, kwargs, stop) for factory, name, _, kwargs, stop in specs]


def _run_in_worker(task: tuple[int, Episode]) -> CycleRecord:
    batch, episode = task
    factory, name, kwargs, stop = _WORKER[batch]
    if batch not in _PLANNERS:
        _PLANNERS[batch] = make_planner(name, **kwargs)
    return run_episode(factory, episode, _PLANNERS[batch], stop)


Done = Callable[[int, CycleRecord], None]
"""Called with (batch index, record) for every finished cycle (a backend's callback)."""


def run_batches(batches: list[EpisodeBatch], workers: int | None = None,
                done: Done | None = None
                ) -> list[list[CycleRecord]]:
    """Every episode of every batch over one pool of ``workers`` processes (default: all
    cores), ``done(batch index, record)`` after each. Each batch's records come back in
    episode order whatever the number of workers.

    One pool for all the planners of a comparison: a pool costs ~10 s to start and leaves
    cores idle over its last cycles, once per call instead of once per planner.
    """
    planners = [make_planner(b.planner, **b.planner_kwargs)  # bad names and paths fail here
                for b in batches]
    tasks = [(i, e) for i, b in enumerate(batches) for e in b.episodes]
    workers = min(workers or os.cpu_count() or 1, len(tasks)) or 1
    if any(b.factory.sensor is not None for b in batches):
        workers = 1  # one robot
    records: list[list[CycleRecord]] = [[] for _ in batches]

    def keep(i: int, record: CycleRecord) -> None:
        records[i].append(record)
        if done is not None:
            done(i, record)

    if workers == 1 or len(tasks) < MIN_EPISODES_PER_POOL:
        for i, e in tasks:
            keep(i, run_episode(batches[i].factory, e, planners[i], batches[i].stop))
        return records
    specs = [(b.factory, b.planner, planner_factory(b.planner), b.planner_kwargs, b.stop)
             for b in batches]
    ctx = get_context("spawn")  # fork is unsafe with torch / Open3D threads
    with ProcessPoolExecutor(workers, ctx, _init_worker, (specs,)) as ex:
        for (i, _), record in zip(tasks, ex.map(_run_in_worker, tasks, chunksize=1),
                                  strict=True):
            keep(i, record)
    return records


def run_episodes(factory: CycleFactory, planner_name: str, episodes: list[Episode],
                 planner_kwargs: dict | None = None, workers: int | None = None,
                 progress: Callable[[], None] | None = None,
                 stop: StopRule | None = None,
                 on_record: Callable[[CycleRecord], None] | None = None) -> list[CycleRecord]:
    """Run ``episodes`` with a planner, over ``workers`` processes (default: all cores);
    ``progress()`` and ``on_record(record)`` are called after each episode, ``stop`` may
    end cycles early. ``planner_kwargs`` go to :func:`~sslnbv.planners.base.make_planner`
    (``move_cost_per_m`` included). One batch of :func:`run_batches`.
    """
    batch = EpisodeBatch(factory, planner_name, episodes, planner_kwargs or {}, stop)
    return run_batches([batch], workers, lambda _, r: _done(r, progress, on_record))[0]


def _done(record: CycleRecord, progress: Callable[[], None] | None,
          on_record: Callable[[CycleRecord], None] | None = None) -> None:
    if on_record is not None:
        on_record(record)
    if progress is not None:
        progress()


# -- results ------------------------------------------------------------------------------
def summary_of(records: list[CycleRecord], scenario: str, planner: str,
               target: str | None = None) -> dict:
    """The ``summary.json`` figures of ``records``, and with a ``target`` organ those of
    its R (:func:`organ_summary`). A cycle that stopped early is held at its last R and
    distance up to n views (:func:`~sslnbv.evaluation.stats.pad_curves`)."""
    n = max((max(r.n_views, len(r.recon_ratio)) for r in records), default=0)
    recon = pad_curves([r.recon_ratio for r in records], n)
    times = np.concatenate([r.plan_time_s for r in records]) if records else np.zeros(0)
    per_fold = {}
    for k in sorted({r.episode.fold for r in records}):
        fold_recon = pad_curves([r.recon_ratio for r in records if r.episode.fold == k], n)
        per_fold[str(k)] = summarize(fold_recon, np.zeros(0))["recon_ratio_mean"]
    distance = pad_curves([r.distance_m for r in records], n)
    return {"scenario": scenario, "planner": planner, **summarize(recon, times),
            "recon_ratio_mean_per_fold": per_fold,
            "views_used_mean": round(float(np.mean([len(r.views) for r in records])), 4),
            "distance_m_mean": round(float(distance[:, -1].mean()), 6),
            "distance_m_mean_per_view": distance.mean(axis=0).round(6).tolist(),
            "organ_final_recon_ratio": organ_final_ratios(records), "target": target,
            **({} if target is None else {"target_organ": organ_summary(records, target, n)})}


def organ_summary(records: list[CycleRecord], organ: str, n: int) -> dict | None:
    """The summary figures of ``organ``'s R over the cycles whose plant has it (mean and
    CI per view, views to 0.8 and 0.9, final R, AUC; ``cycles``: how many), or None where
    none has (ours, issue #35: a fruit-targeted planner's own measure)."""
    curves = [r.organ_recon_ratio[organ] for r in records if r.organ_recon_ratio.get(organ)]
    if not curves:
        return None
    figures = summarize(pad_curves(curves, n), np.zeros(0))
    return {"organ": organ, "cycles": len(curves),
            **{k: v for k, v in figures.items() if not k.startswith("plan_time")}}


def organ_final_ratios(records: list[CycleRecord]) -> dict[str, dict[str, float]]:
    """Per organ: the mean final R over the cycles whose plant has it, and their number."""
    out = {}
    for organ in ORGANS:
        final = [r.organ_recon_ratio[organ][-1] for r in records if r.organ_recon_ratio.get(organ)]
        if final:
            out[organ] = {"mean": round(float(np.mean(final)), 6), "cycles": len(final)}
    return out


def write_results(out_dir: Path, records: list[CycleRecord], scenario: str, planner: str,
                  extra: dict | None = None, target: str | None = None) -> dict:
    """Write ``summary.json``, ``runs.csv``, ``recon_ratio.png`` (docs/dataset-format.md;
    with a ``target`` organ, its R curve too) and ``recon_distance.png`` (R against views
    and against distance travelled)."""
    from sslnbv.evaluation.figures import plot_recon_and_distance, plot_recon_curves

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    summary = {**summary_of(records, scenario, planner, target), **(extra or {})}
    (out_dir / "summary.json").write_text(json.dumps(summary, indent=1))
    write_runs_csv(out_dir / "runs.csv", records)
    organ = summary.get("target_organ")
    curves = [summary] if organ is None else [
        summary, {**organ, "label": f"{planner}: {organ['organ']} ({organ['cycles']} cycles)"}]
    plot_recon_curves(curves, out_dir / "recon_ratio.png")
    plot_recon_and_distance([summary], out_dir / "recon_distance.png")
    return summary


RUN_COLUMNS = ("fold", "rep", "plant", "placement", "start_view", "step", "view", "ig",
               "label", "recon_ratio", "plan_time_s", "distance_m", "best_gain",
               *(f"recon_ratio_{organ}" for organ in ORGANS))
"""``runs.csv``'s columns; ``best_gain`` is empty at the start view and for planners that
do not score views, ``recon_ratio_<organ>`` where the plant has no such organ or its
organs are unknown."""


def write_runs_csv(path: Path, records: Iterable[CycleRecord]) -> None:
    """One row per view of every cycle (long format)."""
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(RUN_COLUMNS)
        for r in records:
            e = r.episode
            place = e.placement if isinstance(e.placement, str) else e.placement.label()
            times = [0.0, *r.plan_time_s]  # the start view is not planned
            best = [np.nan, *r.best_gain]
            for i, view in enumerate(r.views):
                organs = [_cell(r.organ_recon_ratio.get(o), i) for o in ORGANS]
                w.writerow([e.fold, e.rep, e.plant, place, e.start_view, i + 1, view,
                            f"{r.ig[i]:.6f}", f"{r.label[i]:.6f}", f"{r.recon_ratio[i]:.6f}",
                            f"{times[i]:.6f}", _cell(r.distance_m, i), _cell(best, i),
                            *organs])


def _cell(values: list[float] | None, i: int) -> str:
    """A number of ``values[i]`` for runs.csv: empty where there is none (or NaN)."""
    ok = values is not None and i < len(values) and not np.isnan(values[i])
    return f"{values[i]:.6f}" if ok and values is not None else ""


def read_runs_csv(path: Path, column: str = "recon_ratio") -> dict[tuple[int, int], list[float]]:
    """Curves of one ``runs.csv`` column (default R) keyed by (fold, rep), for paired
    comparisons; a cycle that stopped early gives a shorter curve."""
    curves: dict[tuple[int, int], list[float]] = {}
    with open(path) as f:
        for row in csv.DictReader(f):
            if column not in row:
                raise ValueError(f"{path} has no column {column!r} (written by an older "
                                 f"sslnbv?)")
            curves.setdefault((int(row["fold"]), int(row["rep"])), []).append(
                float(row[column] or "nan"))
    return curves
