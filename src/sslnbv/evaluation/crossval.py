"""K-fold cross-validation of a planner (sections 2.2.1, 2.2.2, 2.3.1)."""

from __future__ import annotations

import json
import time
from pathlib import Path

from sslnbv.env.factory import CycleFactory
from sslnbv.evaluation.harness import CycleRecord, plan_episodes, run_episodes, write_results
from sslnbv.learning.checkpoint import checkpoint_label, load_checkpoint
from sslnbv.planners.base import check_planner
from sslnbv.world.dataset import read_dataset_meta
from sslnbv.world.plants import plant_label
from sslnbv.world.scenarios import Scenario


def fold_sets(scenario: Scenario, folds: list[int] | None,
              plants: tuple[str, ...] | None) -> dict[int, tuple[str, ...]]:
    """Test plants by fold number: the scenario's sets, a selection of them, or ``plants``
    as a single fold 1."""
    if plants:
        return {1: plants}
    chosen = folds or list(range(1, len(scenario.folds) + 1))
    return {k: scenario.test_plants(k) for k in chosen}


def evaluate_planner(scenario: Scenario, planner: str, out_dir: Path, *,
                     checkpoint: Path | None = None, folds: list[int] | None = None,
                     reps: int = 50, plants: tuple[str, ...] | None = None,
                     dataset: Path | None = None, seed: int = 0, workers: int | None = None,
                     units: str | None = None, compare: list[Path] | None = None,
                     label: str | None = None, sensor: str | None = None,
                     allow_seen_plants: bool = False, on_done=None) -> dict:
    """Run ``reps`` cycles per fold and write the results (``summary.json``, ``runs.csv``,
    ``recon_ratio.png``).

    ``checkpoint`` may contain ``{fold}``: each fold then loads its own network, trained
    without its test plants. ``label`` is the IG label the cycles measure (``runs.csv``
    column ``label``) and the one ``ig-oracle`` maximises; default: the checkpoint's
    training label, else Eq. 2's ``share``. ``sensor``: a robot driver's
    ``module:factory`` (:mod:`sslnbv.world.robot`) capturing the views, in one process.
    A checkpoint trained on one of its fold's test plants is refused unless
    ``allow_seen_plants`` (a deliberate check on training plants).
    """
    from sslnbv.progress import progress_bar

    check_planner(planner)
    if dataset is not None:
        read_dataset_meta(dataset)  # fails clearly when it is not a dataset
    sets = fold_sets(scenario, folds, plants)
    all_plants = tuple(sorted({p for s in sets.values() for p in s}))
    if checkpoint and not allow_seen_plants:
        for fold, test in sets.items():
            check_unseen(Path(str(checkpoint).format(fold=fold)), test)
    if label is None:
        label = checkpoint_label(Path(str(checkpoint).format(fold=next(iter(sets))))
                                 ) if checkpoint else "share"
    factory = CycleFactory(scenario, all_plants, dataset=dataset, units=units, label=label,
                           sensor=sensor)
    factory.check_plants()
    episodes = plan_episodes(scenario, sets, reps, seed, dataset)
    t0 = time.perf_counter()
    records: list[CycleRecord] = []
    with progress_bar(f"{planner} on {scenario.name}", len(episodes)) as advance:
        for fold in sets:
            kwargs = {"checkpoint": Path(str(checkpoint).format(fold=fold))} if checkpoint else {}
            group = [e for e in episodes if e.fold == fold]
            records += run_episodes(factory, planner, group, kwargs, workers, on_done or advance)
    extra = {"folds": list(sets), "test_plants": [list(s) for s in sets.values()],
             "wall_time_s": round(time.perf_counter() - t0, 2), "seed": seed,
             "checkpoint": str(checkpoint) if checkpoint else None, "label": label,
             "dataset": str(dataset) if dataset else None}
    summary = write_results(Path(out_dir), records, scenario.name, planner, extra)
    if compare:
        from sslnbv.evaluation.figures import plot_recon_curves

        plot_recon_curves([summary, *load_summaries(compare)], Path(out_dir) / "compare.png")
    return summary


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
