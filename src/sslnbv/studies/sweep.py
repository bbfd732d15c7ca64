"""A grid of runs in one command: ``sslnbv sweep SPEC.toml`` (on Ray: ``--backend ray``).

The grid is every (scenario, method, label, preset, seed) of the spec. A learned method
(``sslnbv``, ``pcnbv``) is first trained on each fold's training plants at the preset,
every fold a task; then every point's evaluation runs at once (each cycle a task), and
one table compares each point with the ``baseline`` method of its (scenario, label,
preset, seed) on the same cycles: the reports' columns, with paired tests
(:mod:`~sslnbv.evaluation.compare`). A planner that is not trained does not depend on the
preset and is evaluated once for all presets. A rerun into the same folder resumes:
finished training runs and cycles are kept.

A spec, all keys optional but ``method``::

    scenario = ["s1"]
    method = ["random", "voxel", "sslnbv"]
    label = ["share"]          # the IG label: trained (sslnbv) and measured (all)
    preset = ["fast"]
    seed = [0, 1, 2]
    baseline = "random"        # default: the first method
    folds = [1, 2]             # default: all of the scenario's
    reps = 50
    iterations = 5000          # SSL-NBV's T (default: the preset's)
    samples = 2000             # PC-NBV's F (default: the preset's)
    camera_px = [160, 120]     # a smaller camera for quick sweeps
"""

from __future__ import annotations

import json
from dataclasses import dataclass, replace
from itertools import product
from pathlib import Path
from typing import Any

import tomllib

from sslnbv.evaluation.backends import get_backend
from sslnbv.evaluation.compare import comparison_markdown, comparison_rows
from sslnbv.evaluation.crossval import (
    EvalConfig,
    EvalJob,
    finish_evaluation,
    prepare_evaluation,
    run_jobs,
)
from sslnbv.geometry.camera import CameraIntrinsics
from sslnbv.geometry.metrics import get_label
from sslnbv.learning.checkpoint import CHECKPOINT_NAME
from sslnbv.learning.config import METHODS, TrainSpec, apply_overrides
from sslnbv.learning.train import train_method
from sslnbv.planners.base import PlannerSpec, check_planner
from sslnbv.ray_support import Execution
from sslnbv.world.scenarios import Scenario, get_scenario

AXES = ("scenario", "method", "label", "preset", "seed")
"""The grid's dimensions, in the order of the table's columns."""
GROUP = ("scenario", "label", "preset", "seed")
"""What a point shares with the baseline it is tested against."""


@dataclass(frozen=True)
class SweepSpec:
    """The grid of ``sslnbv sweep`` and the protocol of each of its points."""

    method: tuple[str, ...]
    """Planners (any registered name); ``sslnbv`` and ``pcnbv`` are trained first."""
    scenario: tuple[str, ...] = ("s1",)
    """Scenarios (s1, s2, rw)."""
    label: tuple[str, ...] = ("share",)
    """IG labels: the one SSL-NBV trains on and every evaluation measures (PC-NBV trains
    on its own, ground-truth coverage)."""
    preset: tuple[str, ...] = ("fast",)
    """Presets of the learned methods (paper, fast, tiny)."""
    seed: tuple[int, ...] = (0,)
    """Seeds of training and of the evaluation episodes."""
    baseline: str = ""
    """The method every other is tested against (default: the first)."""
    folds: tuple[int, ...] | None = None
    """Folds to run (default: all of the scenario's)."""
    reps: int = 50
    """Evaluation cycles per fold."""
    iterations: int | None = None
    """SSL-NBV's T (default: the preset's)."""
    samples: int | None = None
    """PC-NBV's F (default: the preset's)."""
    camera_px: tuple[int, ...] | None = None
    """(width, height) of a smaller camera for quick sweeps (default: the scenario's)."""


def read_spec(path: Path) -> SweepSpec:
    """The spec of a TOML file (module docstring), checked before any work.

    Raises
    ------
    ValueError
        Naming the file, the key and the value: a file that is not TOML, an unknown key,
        a value of the wrong type or out of range, an empty axis, an unknown planner,
        scenario, preset or label, or a baseline not among the methods.
    """
    with open(path, "rb") as fh:
        try:
            data = tomllib.load(fh)
        except (tomllib.TOMLDecodeError, UnicodeDecodeError) as err:
            raise ValueError(f"{path}: not a valid TOML file ({err})") from None
    if "method" not in data:
        raise ValueError(f"{path}: a sweep needs `method = [...]`, the planners to run")
    for axis in AXES:  # a single value is a one-value axis
        if axis in data and not isinstance(data[axis], list):
            data[axis] = [data[axis]]
    try:
        _check_values(data)
        spec = apply_overrides(SweepSpec(method=()), data)
        spec = replace(spec, baseline=spec.baseline or spec.method[0])
        for method in spec.method:
            check_planner(method)
        for label in spec.label:
            get_label(label)
        for name in spec.scenario:
            get_scenario(name)
    except (ValueError, KeyError) as err:
        text = str(err.args[0]) if isinstance(err, KeyError) and err.args else str(err)
        raise ValueError(f"{path}: {text}") from None
    if spec.baseline not in spec.method:
        raise ValueError(f"{path}: baseline {spec.baseline!r} is not one of the methods "
                         f"{', '.join(spec.method)}")
    return spec


_TEXT_AXES = ("method", "scenario", "label", "preset")
_COUNTS = {"reps": 1, "iterations": 1, "samples": 1}
"""Keys holding one whole number, and its least value."""


def _check_values(data: dict[str, Any]) -> None:
    """Raise ValueError naming the first key of a spec whose value has the wrong type or
    range (``key = value: why``)."""
    from sslnbv.learning.config import PRESETS

    def bad(key: str, why: str) -> ValueError:
        return ValueError(f"{key} = {json.dumps(data[key])}: {why}")

    def whole(v: Any, low: int) -> bool:
        return isinstance(v, int) and not isinstance(v, bool) and v >= low

    for key in (*_TEXT_AXES, "seed"):
        if key in data and not data[key]:
            raise bad(key, "an axis needs at least one value")
    for key in _TEXT_AXES:
        if key in data and not all(isinstance(v, str) and v for v in data[key]):
            raise bad(key, "expected names (text), e.g. [\"random\", \"sslnbv\"]")
    for preset in data.get("preset", ()):
        if preset not in PRESETS["ssl"]:
            raise bad("preset", f"unknown preset {preset!r}; choose from "
                                f"{', '.join(PRESETS['ssl'])}")
    if "seed" in data and not all(whole(v, 0) for v in data["seed"]):
        raise bad("seed", "expected whole numbers of at least 0, e.g. [0, 1, 2]")
    if "baseline" in data and not isinstance(data["baseline"], str):
        raise bad("baseline", "expected the name of one of the methods")
    for key, low in _COUNTS.items():
        if key in data and not whole(data[key], low):
            raise bad(key, f"expected a whole number of at least {low}")
    if "folds" in data and not (isinstance(data["folds"], list) and data["folds"]
                                and all(whole(v, 1) for v in data["folds"])):
        raise bad("folds", "expected a list of fold numbers (1, 2, ...), e.g. [1, 2]")
    if "camera_px" in data and not (isinstance(data["camera_px"], list)
                                    and len(data["camera_px"]) == 2
                                    and all(whole(v, 1) for v in data["camera_px"])):
        raise bad("camera_px", "expected [width, height] in pixels, e.g. [160, 120]")


@dataclass(frozen=True)
class Point:
    """One cell of the grid."""

    scenario: str
    method: str
    label: str
    preset: str
    seed: int

    @property
    def trained(self) -> bool:
        return self.method in METHODS

    def folder(self, out: Path) -> Path:
        """Its evaluation folder (an untrained planner's is shared by all presets)."""
        name = f"{self.method}-{self.preset}" if self.trained else self.method
        return out / self.scenario / self.label / f"seed{self.seed}" / name

    def run_folder(self, out: Path, fold: int | str) -> Path:
        """Its training run on ``fold``."""
        return self.folder(out).parent / "train" / f"{self.method}-{self.preset}" / f"fold{fold}"

    def checkpoints(self, out: Path) -> Path:
        """Its networks, one per fold (``{fold}``, as ``evaluate --checkpoint`` takes)."""
        return self.run_folder(out, "{fold}") / CHECKPOINT_NAME


def grid(spec: SweepSpec) -> list[Point]:
    """Every point of the spec, in the order of its axes."""
    return [Point(*values) for values in product(*(getattr(spec, a) for a in AXES))]


def run_sweep(spec: SweepSpec, out: Path, execution: Execution = Execution(),
              scenarios: dict[str, Scenario] | None = None) -> Path:
    """Train and evaluate every point of ``spec`` into ``out``; write ``sweep.md`` (the
    table) and ``sweep.json`` (its figures) and return the table's path. ``scenarios``
    replaces named scenarios' worlds (tests: toy plants)."""
    out = Path(out)
    worlds = {name: _world(name, spec, scenarios or {}) for name in spec.scenario}
    points = grid(spec)
    _train_all(points, spec, worlds, out, get_backend(execution))
    config = EvalConfig(folds=spec.folds or None, reps=spec.reps, execution=execution)
    jobs: dict[Path, EvalJob] = {}
    for p in points:
        if p.folder(out) not in jobs:
            jobs[p.folder(out)] = prepare_evaluation(
                worlds[p.scenario], PlannerSpec(p.method, p.checkpoints(out) if p.trained
                                                else None), p.folder(out),
                replace(config, seed=p.seed, label=p.label))
    run_jobs(list(jobs.values()), config, f"sweep: {len(jobs)} evaluations")
    for job in jobs.values():
        finish_evaluation(job)
    return write_table(out, points, spec.baseline)


def _world(name: str, spec: SweepSpec, scenarios: dict[str, Scenario]) -> Scenario:
    world = scenarios.get(name) or get_scenario(name)
    return replace(world, camera=CameraIntrinsics(*spec.camera_px)) if spec.camera_px else world


def _train_all(points: list[Point], spec: SweepSpec, worlds: dict[str, Scenario], out: Path,
               backend: Any) -> None:
    """Every learned point on every fold, each run a task of ``backend``."""
    calls = []
    for p in dict.fromkeys(q for q in points if q.trained):
        world = worlds[p.scenario]
        for fold in spec.folds or range(1, len(world.folds) + 1):
            calls.append((p, spec, world, p.run_folder(out, fold), fold))
    backend.map(train_point, calls)


def train_point(p: Point, spec: SweepSpec, world: Scenario, run_dir: Path, fold: int) -> dict:
    """Train point ``p`` on ``fold`` into ``run_dir``, going on from a run already there."""
    resume = (run_dir / CHECKPOINT_NAME).is_file()
    return train_method(TrainSpec(p.method, fold=fold, preset=p.preset, seed=p.seed,
                                  label=p.label if p.method == "sslnbv" else None,
                                  iterations=spec.iterations if p.method == "sslnbv" else None,
                                  samples=spec.samples if p.method == "pcnbv" else None,
                                  resume=resume, overwrite=not resume), world, run_dir)


def write_table(out: Path, points: list[Point], baseline: str) -> Path:
    """``sweep.md``: one table of every point, each group (:data:`GROUP`) tested against
    its baseline; ``sweep.json``: the same figures."""
    rows: list[dict[str, Any]] = []
    for key in dict.fromkeys(tuple(getattr(p, a) for a in GROUP) for p in points):
        group = [p for p in points if tuple(getattr(p, a) for a in GROUP) == key]
        against = next(i for i, p in enumerate(group) if p.method == baseline)
        found = comparison_rows([p.folder(out) for p in group], [p.method for p in group],
                                against)
        rows += [{**dict(zip(GROUP, key, strict=True)), **row} for row in found]
    table = comparison_markdown(rows, baseline, columns=GROUP)
    path = out / "sweep.md"
    path.write_text(f"# Sweep against {baseline}\n\n{table}")
    (out / "sweep.json").write_text(json.dumps(rows, indent=1))
    return path
