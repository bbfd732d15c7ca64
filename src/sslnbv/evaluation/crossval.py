"""K-fold cross-validation of a planner (sections 2.2.1, 2.2.2, 2.3.1)."""

from __future__ import annotations

import hashlib
import json
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from sslnbv.env.factory import CycleFactory
from sslnbv.evaluation.backends import EpisodeBatch, get_backend
from sslnbv.evaluation.harness import (
    CycleRecord,
    Episode,
    StopRule,
    plan_episodes,
    write_results,
)
from sslnbv.evaluation.journal import JOURNAL_NAME, Journal
from sslnbv.files import RunDirectory
from sslnbv.learning.checkpoint import checkpoint_label, load_checkpoint
from sslnbv.planners.base import check_planner
from sslnbv.world.dataset import read_dataset_meta
from sslnbv.world.plants import plant_label
from sslnbv.world.scenarios import Scenario


def fold_sets(scenario: Scenario, folds: Sequence[int] | None,
              plants: tuple[str, ...] | None) -> dict[int, tuple[str, ...]]:
    """Test plants by fold number: the scenario's sets, a selection of them, or ``plants``
    as a single fold 1."""
    if plants:
        return {1: plants}
    chosen = folds or list(range(1, len(scenario.folds) + 1))
    return {k: scenario.test_plants(k) for k in chosen}


@dataclass(frozen=True)
class EvalConfig:
    """What ``sslnbv evaluate`` runs besides the scenario and the planner.

    ``checkpoint`` may contain ``{fold}``: each fold then loads its own network, trained
    without its test plants. ``label`` is the IG label the cycles measure (``runs.csv``
    column ``label``) and the one ``ig-oracle`` maximises; default: the checkpoint's
    training label, else Eq. 2's ``share``. ``sensor``: a robot driver's
    ``module:factory`` (:mod:`sslnbv.world.robot`) capturing the views, in one process.
    A checkpoint trained on one of its fold's test plants is refused unless
    ``allow_seen_plants`` (a deliberate check on training plants).

    The last four fields go beyond the paper's protocol (its section 4.2): their defaults
    are the paper's (no movement cost, n views a cycle, every point counted alike).
    """

    checkpoint: Path | None = None
    """Checkpoint of a learned planner."""
    folds: Sequence[int] | None = None
    """The folds to run (default: all of the scenario's)."""
    reps: int = 50
    """Cycles per fold."""
    plants: tuple[str, ...] | None = None
    """Test plants instead of the folds' (one fold of these)."""
    dataset: Path | None = None
    """Replay this pre-collected dataset instead of simulating."""
    seed: int = 0
    """Seed of the episodes: poses and start views, paired across planners."""
    workers: int | None = None
    """Worker processes (default: all cores)."""
    units: str | None = None
    """m or mm, where a mesh file does not say."""
    label: str | None = None
    """The IG label measured (see above)."""
    sensor: str | None = None
    """A robot driver instead of the simulator."""
    allow_seen_plants: bool = False
    """Evaluate a checkpoint on plants it was trained on (see above)."""
    device: str | None = None
    """Torch device of a planner that takes one (the learned ones, Voxel-NBV's); default
    the planner's own choice (a CUDA GPU where there is one)."""
    move_cost_per_m: float = 0.0
    """lambda: a scoring planner's utility is its gain (over the best one) minus lambda x
    the camera's path length in m (:func:`~sslnbv.planners.base.movement_utility`)."""
    stop_gain_ratio: float | None = None
    """End a cycle when the best gain falls under this share of the cycle's peak best
    gain so far (:class:`~sslnbv.evaluation.harness.StopRule`)."""
    distance_budget_m: float | None = None
    """End a cycle rather than move the camera past this path length."""
    organ_weights: dict[str, float] | None = None
    """Weight of a captured point in the IG label by its organ, e.g. ``{"fruit": 5}``
    (others 1): what ``ig-oracle`` maximises (and the ``label`` column measures)."""
    votes: int = 1
    """A learned planner's prediction averaged over this many turns of the world on a
    full-cylinder view set (:class:`~sslnbv.learning.planner.LearnedPlanner`)."""
    mirror: bool = False
    """Each of a learned planner's votes also predicts on the mirrored world (S1, S2)."""
    backend: str = "local"
    """Where the cycles run: ``local`` (a process pool of ``workers``) or ``ray`` (a Ray
    task each, :mod:`sslnbv.evaluation.ray_backend`); the results are the same."""
    ray_address: str | None = None
    """The Ray cluster of ``backend="ray"`` (``HOST:PORT`` or ``auto``; default: a local
    instance)."""
    redo: bool = False
    """Discard the cycles kept in the output directory (``records.jsonl``) and run them
    all again, even where they answer the same question (``sslnbv experiment --force``)."""
    overwrite: bool = False
    """Replace the results of another job in the output directory (a different planner,
    seed, label, ...), refused otherwise. The old results are set aside and removed only
    once the new evaluation has finished (:class:`~sslnbv.files.RunDirectory`)."""

    @property
    def stop(self) -> StopRule:
        return StopRule(self.stop_gain_ratio, self.distance_budget_m)


def evaluate_planner(scenario: Scenario, planner: str, out_dir: Path, *,
                     compare: list[Path] | None = None,
                     progress: Callable[[], None] | None = None, **options: Any) -> dict:
    """:func:`run_evaluation` with the fields of :class:`EvalConfig` as keywords."""
    return run_evaluation(scenario, planner, out_dir, EvalConfig(**options), compare, progress)


def run_evaluation(scenario: Scenario, planner: str, out_dir: Path, config: EvalConfig,
                   compare: list[Path] | None = None,
                   progress: Callable[[], None] | None = None) -> dict:
    """Run ``config.reps`` cycles per fold and write the results (``summary.json``,
    ``runs.csv``, ``recon_ratio.png``; with ``compare``, ``compare.png`` of these and
    the other result directories). ``progress()`` is called after each cycle (default:
    a progress bar). Cycles are kept as they finish (:mod:`~sslnbv.evaluation.journal`):
    a rerun into ``out_dir`` runs only the ones missing."""
    job = prepare_evaluation(scenario, planner, out_dir, config)
    try:
        run_jobs([job], config, f"{planner} on {scenario.name}", progress)
        summary = finish_evaluation(job)
    except BaseException:
        job.release(failed=True)
        raise
    if compare:
        from sslnbv.evaluation.figures import plot_recon_curves

        plot_recon_curves([summary, *load_summaries(compare)], Path(out_dir) / "compare.png")
    return summary


@dataclass
class EvalJob:
    """One planner's evaluation, prepared: its episodes in batches, and what is done."""

    scenario: Scenario
    planner: str
    out_dir: Path
    config: EvalConfig
    sets: dict[int, tuple[str, ...]]
    label: str
    episodes: list[Episode]
    batches: list[EpisodeBatch]
    """The episodes not done yet, one batch per fold (each fold its own checkpoint)."""
    journal: Journal
    wall_time_s: float = 0.0
    """Wall time of its cycles: with other jobs interleaved, the share that ended in its."""
    run_dir: RunDirectory | None = None
    """``out_dir`` held for the job until :func:`finish_evaluation`."""

    def release(self, failed: bool = False) -> None:
        """Let go of ``out_dir``: the job finished (a run it replaced is removed) or
        ``failed`` (that run is put back)."""
        if self.run_dir is not None:
            self.run_dir.abort() if failed else self.run_dir.commit()
            self.run_dir = None


def prepare_evaluation(scenario: Scenario, planner: str, out_dir: Path,
                       config: EvalConfig) -> EvalJob:
    """Check everything and plan the episodes of :func:`run_evaluation`, running none."""
    check_planner(planner)
    if config.dataset is not None:
        read_dataset_meta(config.dataset)  # fails clearly when it is not a dataset
    sets = fold_sets(scenario, config.folds, config.plants)
    all_plants = tuple(sorted({p for s in sets.values() for p in s}))
    if config.checkpoint and not config.allow_seen_plants:
        for fold, test in sets.items():
            check_unseen(_fold_checkpoint(config, fold), test)
    label = config.label
    if label is None:
        label = (checkpoint_label(_fold_checkpoint(config, next(iter(sets))))
                 if config.checkpoint else "share")
    stop = config.stop  # bad values fail here, before any work
    factory = CycleFactory(scenario, all_plants, dataset=config.dataset, units=config.units,
                           label=label, sensor=config.sensor, organ_weights=config.organ_weights)
    factory.check_plants()
    episodes = plan_episodes(scenario, sets, config.reps, config.seed, config.dataset)
    key = _job_key(scenario, planner, config, label)
    run_dir = hold_results(Path(out_dir), key, config.overwrite)
    try:
        journal_path = Path(out_dir) / JOURNAL_NAME
        if config.redo and journal_path.is_file():
            journal_path.unlink()
        journal = Journal(Path(out_dir), key, _fold_keys(config, sets))
    except BaseException:
        run_dir.abort()
        raise
    batches = []
    for fold in sets:
        todo = [e for e in episodes if e.fold == fold and e not in journal.done]
        if todo:
            batches.append(EpisodeBatch(factory, planner, todo, _planner_kwargs(config, fold),
                                        stop))
    return EvalJob(scenario, planner, Path(out_dir), config, sets, label, episodes, batches,
                   journal, run_dir=run_dir)


RESULT_FILES = (JOURNAL_NAME, "summary.json", "runs.csv", "recon_ratio.png",
                "recon_distance.png", "compare.png")
"""What an evaluation writes into its directory: what ``overwrite`` replaces."""


def hold_results(out_dir: Path, key: dict[str, Any], overwrite: bool) -> RunDirectory:
    """``out_dir`` held for the evaluation job ``key`` (:class:`~sslnbv.files.RunDirectory`):
    results of the same job (the code's commit aside: the journal starts those afresh) are
    continued, another job's refused unless ``overwrite``."""
    identity = {k: v for k, v in key.items() if k != "code"}

    def journal_job(path: Path) -> dict[str, Any] | None:  # results without a job file
        lines = (path / JOURNAL_NAME).read_text(errors="replace").splitlines()[:1] \
            if (path / JOURNAL_NAME).is_file() else []
        try:
            job = json.loads(lines[0]).get("job") if lines else None
        except (ValueError, AttributeError):
            return None
        return {k: v for k, v in job.items() if k != "code"} if isinstance(job, dict) \
            else None

    return RunDirectory(out_dir, "evaluate", identity, RESULT_FILES, overwrite=overwrite,
                        resume=not overwrite, adopt=journal_job).open()


def _planner_kwargs(config: EvalConfig, fold: int) -> dict[str, Any]:
    kwargs: dict[str, Any] = ({"checkpoint": _fold_checkpoint(config, fold),
                               "votes": config.votes, "mirror": config.mirror}
                              if config.checkpoint else {})
    if config.device is not None:
        kwargs["device"] = config.device
    kwargs["move_cost_per_m"] = config.move_cost_per_m
    return kwargs


def _job_key(scenario: Scenario, planner: str, config: EvalConfig,
             label: str) -> dict[str, Any]:
    """What fixes the records of every fold of a job: a rerun that differs in any of it
    starts afresh."""
    world = hashlib.sha256(repr(scenario).encode()).hexdigest()
    from sslnbv.learning.train import git_commit

    return {"scenario": world, "code": git_commit(), "planner": planner, "label": label,
            "seed": config.seed, "dataset": str(config.dataset), "units": config.units,
            "device": config.device, "sensor": config.sensor,
            "move_cost_per_m": config.move_cost_per_m,
            "stop_gain_ratio": config.stop_gain_ratio,
            "distance_budget_m": config.distance_budget_m,
            "organ_weights": config.organ_weights, "votes": config.votes,
            "mirror": config.mirror}


def _fold_keys(config: EvalConfig, sets: dict[int, tuple[str, ...]]) -> dict[int, Any]:
    """What fixes one fold's records: its test plants and its checkpoint's checksum."""
    return {k: {"plants": list(plants), "checkpoint": _checksum(_fold_checkpoint(config, k))
                if config.checkpoint else None} for k, plants in sets.items()}


def _checksum(path: Path) -> str:
    from sslnbv.learning.checkpoint import resolve_checkpoint

    return hashlib.sha256(resolve_checkpoint(path).read_bytes()).hexdigest()


def run_jobs(jobs: list[EvalJob], config: EvalConfig, description: str,
             progress: Callable[[], None] | None = None) -> None:
    """Run the cycles of every job not done yet on ``config``'s backend, all at once
    (the Ray backend interleaves the jobs' tasks), each kept as it finishes."""
    from sslnbv.progress import progress_bar

    batches = [(job, b) for job in jobs for b in job.batches]
    backend = get_backend(config.backend, config.workers, config.ray_address)
    clock = [time.perf_counter()]
    with progress_bar(description, sum(len(b.episodes) for _, b in batches)) as bar:
        def done(i: int, record: CycleRecord) -> None:
            job, now = batches[i][0], time.perf_counter()
            job.journal.append(record)
            job.wall_time_s += now - clock[0]  # the wall time up to each of its cycles
            clock[0] = now
            (progress or bar)()

        backend.run([b for _, b in batches], done)


def finish_evaluation(job: EvalJob) -> dict:
    """Write the results of a job whose cycles are all done; its summary."""
    config = job.config
    records = [job.journal.done[e] for e in job.episodes]
    extra = {"folds": list(job.sets), "test_plants": [list(s) for s in job.sets.values()],
             "wall_time_s": round(job.wall_time_s, 2), "seed": config.seed,
             "checkpoint": str(config.checkpoint) if config.checkpoint else None,
             "ig_label": job.label, "dataset": str(config.dataset) if config.dataset else None,
             "move_cost_per_m": config.move_cost_per_m,
             "stop_gain_ratio": config.stop_gain_ratio,
             "distance_budget_m": config.distance_budget_m,
             "organ_weights": config.organ_weights, "votes": config.votes,
             "mirror": config.mirror}
    summary = write_results(job.out_dir, records, job.scenario.name, job.planner, extra)
    job.release()
    return summary


def _fold_checkpoint(config: EvalConfig, fold: int) -> Path:
    return Path(str(config.checkpoint).format(fold=fold))


def check_unseen(checkpoint: Path, test_plants: tuple[str, ...]) -> None:
    """Refuse a checkpoint whose network saw one of ``test_plants`` in training (its
    provenance; checkpoints without one cannot be checked)."""
    seen = set(load_checkpoint(checkpoint).get("provenance", {}).get("plants_seen", []))
    overlap = sorted(seen & {plant_label(p) for p in test_plants})
    if overlap:
        raise ValueError(f"{checkpoint} was trained on {', '.join(overlap)}, a test plant "
                         f"here: evaluate it on plants it never saw, or pass "
                         f"--allow-seen-plants for a deliberate check")


def load_summaries(dirs: list[Path]) -> list[dict]:
    """``summary.json`` of each result directory, with a clear error for a missing one."""
    out = []
    for d in dirs:
        path = Path(d) / "summary.json"
        if not path.is_file():
            raise FileNotFoundError(f"{d} holds no summary.json: run `sslnbv evaluate` first")
        out.append(json.loads(path.read_text()))
    return out
