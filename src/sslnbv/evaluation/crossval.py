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
    plan_episodes,
    write_results,
)
from sslnbv.evaluation.journal import JOURNAL_NAME, Journal
from sslnbv.evaluation.protocol import EvalConfig
from sslnbv.files import RunDirectory, git_commit
from sslnbv.learning.checkpoint import CheckpointMeta, checkpoint_meta
from sslnbv.planners.base import PlannerSpec, check_planner
from sslnbv.spec import build_specs, recorded
from sslnbv.world.dataset import read_dataset_meta
from sslnbv.world.plants import plant_label
from sslnbv.world.scenarios import Scenario
from sslnbv.world.semantics import Segmentation


def fold_sets(scenario: Scenario, folds: Sequence[int] | None,
              plants: tuple[str, ...] | None) -> dict[int, tuple[str, ...]]:
    """Test plants by fold number: the scenario's sets, a selection of them, or ``plants``
    as a single fold 1."""
    if plants:
        return {1: plants}
    chosen = folds or list(range(1, len(scenario.folds) + 1))
    return {k: scenario.test_plants(k) for k in chosen}


def evaluate_planner(scenario: Scenario, planner: str, out_dir: Path, *,
                     compare: list[Path] | None = None,
                     progress: Callable[[], None] | None = None, **options: Any) -> dict:
    """:func:`run_evaluation` with the fields of :class:`~sslnbv.planners.base.PlannerSpec`
    and :class:`EvalConfig` (its :class:`~sslnbv.ray_support.Execution` included) as
    keywords."""
    spec, config = build_specs((PlannerSpec, EvalConfig), {"name": planner, **options})
    return run_evaluation(scenario, spec, out_dir, config, compare, progress)


def run_evaluation(scenario: Scenario, planner: PlannerSpec | str, out_dir: Path,
                   config: EvalConfig,
                   compare: list[Path] | None = None,
                   progress: Callable[[], None] | None = None) -> dict:
    """Run ``config.reps`` cycles per fold and write the results (``summary.json``,
    ``runs.csv``, ``recon_ratio.png``; with ``compare``, ``compare.png`` of these and
    the other result directories). ``progress()`` is called after each cycle (default:
    a progress bar). Cycles are kept as they finish (:mod:`~sslnbv.evaluation.journal`):
    a rerun into ``out_dir`` runs only the ones missing."""
    others = load_summaries(compare or [])  # a missing one fails before any work
    job = prepare_evaluation(scenario, planner, out_dir, config)
    try:
        run_jobs([job], config, f"{job.planner.name} on {scenario.name}", progress)
        summary = finish_evaluation(job)
    except BaseException:
        job.release(failed=True)
        raise
    if compare:
        from sslnbv.evaluation.figures import plot_recon_curves

        plot_recon_curves([summary, *others], Path(out_dir) / "compare.png")
    return summary


@dataclass
class EvalJob:
    """One planner's evaluation, prepared: its episodes in batches, and what is done."""

    scenario: Scenario
    planner: PlannerSpec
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
    target: str | None = None
    """The organ whose R is reported beside the whole plant's (the config's or the
    checkpoint's)."""
    segmentation: Segmentation | None = None
    """The segmenter the cycles ran (:func:`segmentation_of`), recorded in the summary."""

    def release(self, failed: bool = False) -> None:
        """Let go of ``out_dir``: the job finished (a run it replaced is removed) or
        ``failed`` (that run is put back)."""
        if self.run_dir is not None:
            self.run_dir.abort() if failed else self.run_dir.commit()
            self.run_dir = None


def prepare_evaluation(scenario: Scenario, planner: PlannerSpec | str, out_dir: Path,
                       config: EvalConfig) -> EvalJob:
    """Check everything and plan the episodes of :func:`run_evaluation`, running none."""
    planner = PlannerSpec(planner) if isinstance(planner, str) else planner
    check_planner(planner.name)
    scenario = scenario.with_views(config.views)  # its hash in the job key: views too
    if config.dataset is not None:
        read_dataset_meta(config.dataset)  # fails clearly when it is not a dataset
    sets = fold_sets(scenario, config.folds, config.plants)
    all_plants = tuple(sorted({p for s in sets.values() for p in s}))
    if planner.checkpoint and not config.allow_seen_plants:
        for fold, test in sets.items():
            check_unseen(_fold_checkpoint(planner, fold), test)
    trained = (checkpoint_meta(_fold_checkpoint(planner, next(iter(sets))))
               if planner.checkpoint else None)
    label = config.label or (trained.cycle_label if trained else "share")
    target = config.target or (trained.target if trained else None)
    weights = config.organ_weights or (trained.organ_weights if trained else None)
    stop = config.stop  # bad values fail here, before any work
    factory = CycleFactory(scenario, all_plants, dataset=config.dataset, units=config.units,
                           label=label, sensor=config.sensor, organ_weights=weights,
                           target=target, segmentation=segmentation_of(config, trained))
    factory.check_plants(reads_organs=trained.input_organs if trained else ())
    episodes = plan_episodes(scenario, sets, config.reps, config.seed, config.dataset)
    key = {**_job_key(scenario, planner, config, label), **_semantic_key(factory)}
    run_dir = hold_results(Path(out_dir), key, config.overwrite)
    try:
        journal_path = Path(out_dir) / JOURNAL_NAME
        if config.redo and journal_path.is_file():
            journal_path.unlink()
        journal = Journal(Path(out_dir), key, _fold_keys(planner, sets))
    except BaseException:
        run_dir.abort()
        raise
    batches = []
    for fold in sets:
        todo = [e for e in episodes if e.fold == fold and e not in journal.done]
        if todo:
            batches.append(EpisodeBatch(factory, planner.name, todo, planner.kwargs(fold),
                                        stop))
    return EvalJob(scenario, planner, Path(out_dir), config, sets, label, episodes, batches,
                   journal, run_dir=run_dir, target=target, segmentation=factory.segmentation)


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


def _job_key(scenario: Scenario, planner: PlannerSpec, config: EvalConfig,
             label: str) -> dict[str, Any]:
    """What fixes the records of every fold of a job (the fields recorded as ``key``):
    a rerun that differs in any of it starts afresh."""
    world = hashlib.sha256(repr(scenario).encode()).hexdigest()
    return {"scenario": world, "code": git_commit(), "planner": planner.name,
            **recorded(planner, "key"),
            **recorded(config, "key"), "label": label}


def segmentation_of(config: EvalConfig, trained: CheckpointMeta | None) -> Segmentation:
    """The segmenter an evaluation's cycles run: the config's where it names one (a
    robustness check of a network against another segmenter), else, for a network that
    reads organ channels (``NetworkConfig.input_organs``), the one it was trained with,
    its errors included, as recorded in its checkpoint, so that the planner sees the
    labels it learnt from; else the default (perfect) one."""
    if config.segmentation.changed() or trained is None or not trained.input_organs:
        return config.segmentation
    return Segmentation(**(trained.segmentation or {}))


def _semantic_key(factory: CycleFactory) -> dict[str, Any]:
    """What fixes the records besides :func:`_job_key`: the target organ, organ weights
    and segmenter where they are not the defaults (so that results written before they
    existed keep their job)."""
    chosen = {"target": factory.target, "organ_weights": factory.organ_weights}
    return {**{k: v for k, v in chosen.items() if v}, **factory.segmentation.changed()}


def _fold_keys(planner: PlannerSpec, sets: dict[int, tuple[str, ...]]) -> dict[int, Any]:
    """What fixes one fold's records: its test plants and its checkpoint's checksum."""
    return {k: {"plants": list(plants), "checkpoint": _checksum(_fold_checkpoint(planner, k))
                if planner.checkpoint else None} for k, plants in sets.items()}


def _checksum(path: Path) -> str:
    from sslnbv.learning.checkpoint import resolve_checkpoint

    return hashlib.sha256(resolve_checkpoint(path).read_bytes()).hexdigest()


def run_jobs(jobs: list[EvalJob], config: EvalConfig, description: str,
             progress: Callable[[], None] | None = None) -> None:
    """Run the cycles of every job not done yet on ``config``'s backend, all at once
    (the Ray backend interleaves the jobs' tasks), each kept as it finishes."""
    from sslnbv.progress import progress_bar

    batches = [(job, b) for job in jobs for b in job.batches]
    backend = get_backend(config.execution)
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
    records = [job.journal.done[e] for e in job.episodes]
    extra = {"folds": list(job.sets), "test_plants": [list(s) for s in job.sets.values()],
             "wall_time_s": round(job.wall_time_s, 2), "ig_label": job.label,
             **recorded(job.planner, "summary"), **recorded(job.config, "summary"),
             **({} if job.segmentation is None else recorded(job.segmentation, "summary"))}
    summary = write_results(job.out_dir, records, job.scenario.name, job.planner.name, extra,
                            job.target)
    job.release()
    return summary


def _fold_checkpoint(planner: PlannerSpec, fold: int) -> Path:
    return Path(planner.fold_checkpoint(fold) or "")


def check_unseen(checkpoint: Path, test_plants: tuple[str, ...]) -> None:
    """Refuse a checkpoint whose network saw one of ``test_plants`` in training (its
    provenance; checkpoints without one cannot be checked)."""
    seen = checkpoint_meta(checkpoint).plants_seen
    overlap = sorted(seen & {plant_label(p) for p in test_plants})
    if overlap:
        raise ValueError(f"{checkpoint} was trained on {', '.join(overlap)}, a test plant "
                         f"here: evaluate it on plants it never saw, or pass "
                         f"allow_seen_plants for a deliberate check")


def load_summaries(dirs: list[Path]) -> list[dict]:
    """``summary.json`` of each result directory, with a clear error for a missing one."""
    out = []
    for d in dirs:
        path = Path(d) / "summary.json"
        if not path.is_file():
            raise FileNotFoundError(f"{d} holds no summary.json: run `sslnbv evaluate` first")
        out.append(json.loads(path.read_text()))
    return out
