"""The protocol of an evaluation (sections 2.2.1, 2.2.2, 2.3.1) as a spec: which cycles,
what they measure, where they run; and the specs of what is read from evaluations (a
comparison, a ranking of views, one cycle drawn). Light to import: the command line
builds its options from them."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from sslnbv.planners.base import PlannerSpec
from sslnbv.ray_support import Execution
from sslnbv.spec import Spec, ints, items, option, organ_weights
from sslnbv.world.semantics import TARGETS, Segmentation

if TYPE_CHECKING:
    from sslnbv.evaluation.harness import StopRule


@dataclass(frozen=True)
class EvalConfig(Spec):
    """The protocol of an evaluation besides the scenario and the planner (sections
    2.2.1, 2.2.2, 2.3.1): which cycles, what they measure, where they run.

    A checkpoint trained on one of its fold's test plants is refused unless
    ``allow_seen_plants`` (a deliberate check on training plants). The stopping rules and
    ``organ_weights`` go beyond the paper's protocol (its section 4.2): their defaults
    are the paper's (n views a cycle, every point counted alike).
    """

    folds: tuple[int, ...] | None = option(None, low=1, parse=ints)
    """Folds to run, e.g. 1,3 (default: all of the scenario's)."""
    reps: int = option(50, low=1)
    """Cycles per fold."""
    views: int | None = option(None, low=1)
    """Views a cycle, the start view included (default: the scenario's n, 10 in S1 and
    S2, 15 in RW)."""
    plants: tuple[str, ...] | None = option(None, parse=items)
    """Test plants instead of the folds' (ids or mesh files): one fold of these."""
    dataset: Path | None = option(None, record="both")
    """Replay this pre-collected dataset instead of simulating."""
    seed: int = option(0, low=0, record="both")
    """Seed of the episodes: plant poses and start views, paired across planners."""
    units: str | None = option(None, choices=("m", "mm"), record="key")
    """m or mm, where a mesh file does not say."""
    label: str | None = option(None, record="key")
    """IG label the cycles measure (runs.csv column label) and ig-oracle maximises: share
    (Eq. 2), count, log_count, growth, roi (needs target); default: the checkpoint's, else
    share."""
    target: str | None = option(None, choices=TARGETS)  # summary.json: the one used
    """Report this organ's R beside the whole plant's (views to 0.8 / 0.9, AUC) and count
    it in the roi label, e.g. fruit; default: the checkpoint's, else none."""
    sensor: str | None = option(None, record="key")
    """A robot instead of the simulator: module:factory or file.py:factory, factory
    (scenario) -> a driver with move_to(pose) and capture() (docs: sensor.md)."""
    allow_seen_plants: bool = False
    """Evaluate a checkpoint on plants it was trained on (refused otherwise)."""
    stop_gain_ratio: float | None = option(None, low=0.0, high=1.0, record="both")
    """End a cycle early when the planner's best gain falls under this share of the
    cycle's peak (e.g. 0.8; :class:`~sslnbv.evaluation.harness.StopRule`)."""
    distance_budget_m: float | None = option(None, low=0.0, flag="distance-budget",
                                             record="both")
    """End a cycle rather than move the camera past this path length (m)."""
    organ_weights: dict[str, float] | None = option(None, parse=organ_weights, record="both")
    """Weight captured points by organ in the IG label, e.g. fruit=5 (others 1; what
    ig-oracle maximises); by the segmenter's labels."""
    segmentation: Segmentation = option(default_factory=Segmentation)
    """Which segmenter labels the captures' organs (for roi and organ weights)."""
    execution: Execution = option(default_factory=Execution)
    """Where the cycles run."""
    overwrite: bool = False
    """Replace the results of another job in the output directory (a different planner,
    seed, label, ...), refused otherwise. The old results are set aside and removed only
    once the new evaluation has finished (:class:`~sslnbv.files.RunDirectory`)."""
    redo: bool = option(False, cli=False)
    """Discard the cycles kept in the output directory (``records.jsonl``) and run them
    all again, even where they answer the same question (``sslnbv experiment --force``)."""

    @property
    def stop(self) -> StopRule:
        from sslnbv.evaluation.harness import StopRule

        return StopRule(self.stop_gain_ratio, self.distance_budget_m)


@dataclass(frozen=True)
class Comparison(Spec):
    """Result directories of ``sslnbv evaluate`` side by side, each paired with one of them
    (``sslnbv compare``, ``sslnbv plot``)."""

    dirs: tuple[Path, ...] = option(argument=True)
    """Result directories of `sslnbv evaluate`; one with {fold} in it, e.g.
    'runs/f{fold}-sslnbv', stands for one per fold."""
    names: tuple[str, ...] = option((), multiple=True)
    """A name per directory: --names ours,random, or once per directory (--names 'ours,
    SWA' --names random)."""
    folds: tuple[int, ...] | None = option(None, parse=ints)
    """Only these folds' cycles, e.g. 1 or 1,3."""
    column: str = "recon_ratio"
    """The runs.csv curve, e.g. recon_ratio_fruit."""
    against: int = option(0, low=0)
    """Index of the directory tested against."""

    def __post_init__(self) -> None:
        super().__post_init__()
        if len(self.names) == 1 and len(self.dirs) > 1:  # one text of names for them all
            object.__setattr__(self, "names", items(self.names[0]))
        if self.names and len(self.names) != len(self.dirs):
            raise ValueError(f"names gives {len(self.names)} names for {len(self.dirs)} "
                             f"directories")
        if self.against >= len(self.dirs):
            raise ValueError(f"against must index one of the {len(self.dirs)} directories")


def planner_list(text: str) -> tuple[PlannerSpec, ...]:
    """``voxel,sslnbv@s1-fold1`` -> a :class:`PlannerSpec` of each."""
    return tuple(PlannerSpec(name) for name in items(text))


@dataclass(frozen=True)
class Ranking(Spec):
    """The states :func:`~sslnbv.evaluation.ranking.ranking_quality` ranks the views in
    (``sslnbv ranking``)."""

    planners: tuple[PlannerSpec, ...] = option(parse=planner_list)
    """Planners that score views, e.g. voxel,sslnbv@s1-fold1 (NAME@CHECKPOINT)."""
    fold: int = option(1, low=1)
    """Fold whose test plants give the states."""
    reps: int = option(12, low=1)
    """Cycles; each gives n - 1 states."""
    steps: int | None = option(None, low=1, cli=False)
    """States per cycle: after 1 .. steps random views (default n - 1)."""
    seed: int = option(0, low=0)
    """Seed of the run."""


@dataclass(frozen=True)
class Show(Spec):
    """The cycle :func:`~sslnbv.evaluation.show.show_cycle` draws (``sslnbv show``);
    ``seed`` picks the plant pose, the start view and the planner's generator."""

    plant: str = option()
    """Built-in id (T3), toy, or a mesh file."""
    views: int | None = None
    """Views of the cycle (default: n)."""
    seed: int = option(0, low=0)
    """Seed of the run."""
    units: str | None = None
    """m or mm, where a mesh file does not say."""
    rerun: Path | None = None
    """Also log to this Rerun .rrd."""
