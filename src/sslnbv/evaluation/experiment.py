"""Whole experiments of the paper (section 2.2): train, evaluate every planner, report.

* ``s1``: per fold, SSL-NBV online and PC-NBV offline on the training tomatoes, then
  every planner on the test plants (Q1, Fig. 7, Fig. 8, Table 1).
* ``s2``: the S1 networks on pepper, before and after fine-tuning (Q2, Q3, Fig. 9).
* ``rw``: noisy captures collected as a dataset, the S1 networks fine-tuned on it and
  every planner replayed on it (Q4).

Budgets are named overrides: ``tiny`` (tests, minutes), ``fast`` (a CPU afternoon),
``paper`` (the paper's iterations, folds and repetitions).
"""

from __future__ import annotations

import csv
import json
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from sslnbv.evaluation.crossval import evaluate_planner
from sslnbv.evaluation.figures import plot_recon_curves
from sslnbv.evaluation.stats import views_to_text
from sslnbv.geometry.camera import CameraIntrinsics
from sslnbv.learning.train import train_method
from sslnbv.world.scenarios import Scenario, get_scenario

BASELINES = ("random", "predefined", "voxel", "ig-oracle", "oracle")


@dataclass(frozen=True)
class Budget:
    """How much of an experiment to run."""

    preset: str
    """Network / trainer preset (paper, fast, tiny)."""
    folds: tuple[int, ...] | None
    """Folds to run; None: all of the scenario's."""
    reps: int
    """Evaluation repetitions per fold."""
    iterations: int | None
    """SSL-NBV iterations T (None: the preset's, else the paper's)."""
    pcnbv_samples: int | None
    """PC-NBV's F (None: the preset's)."""
    camera: CameraIntrinsics | None = None
    """A smaller camera for quick budgets (None: the scenario's)."""
    baselines: tuple[str, ...] = BASELINES
    """Baseline planners evaluated beside the learned ones."""
    methods: tuple[str, ...] = ("sslnbv", "pcnbv")
    """Learned planners trained (PC-NBV's offline labels are the costly part)."""


BUDGETS = {
    "tiny": Budget("tiny", (1,), 2, None, 24, CameraIntrinsics(160, 120),
                   ("random", "predefined", "oracle")),
    "fast": Budget("fast", (1,), 50, 5000, 2000),
    "paper": Budget("paper", None, 50, None, None),
}


def run_experiment(name: str, out_dir: Path, budget: str = "fast", seed: int = 0,
                   workers: int | None = None, init: Path | None = None,
                   scenario: Scenario | None = None) -> Path:
    """Run experiment ``name`` (s1, s2, rw) and write ``out_dir/report.md``.

    ``scenario`` replaces the named scenario's world (its plants and folds, say) while
    keeping the experiment's protocol.
    """
    if budget not in BUDGETS:
        raise ValueError(f"unknown budget {budget!r}; choose one of {', '.join(BUDGETS)}")
    b = BUDGETS[budget]
    out_dir = Path(out_dir)
    scenario = scenario or get_scenario(name)
    if b.camera is not None:
        scenario = replace(scenario, camera=b.camera)
    runner = {"s1": _s1, "s2": _s2, "rw": _rw}[name]
    sections = runner(scenario, b, out_dir, seed, workers, init)
    return write_report(out_dir, scenario, budget, sections)


def _train(method: str, scenario: Scenario, b: Budget, out_dir: Path, fold: int, seed: int,
           init: Path | None = None, dataset: Path | None = None) -> dict:
    """``method`` trained at the budget's size: T iterations (SSL-NBV) or F samples."""
    return train_method(method, scenario, out_dir, fold=fold, preset=b.preset, seed=seed,
                        dataset=dataset, init=init,
                        iterations=b.iterations if method == "sslnbv" else None,
                        samples=b.pcnbv_samples if method == "pcnbv" else None)


def _train_pair(scenario: Scenario, b: Budget, out: Path, fold: int, seed: int) -> dict:
    return {m: _train(m, scenario, b, out / f"fold{fold}" / m, fold, seed) for m in b.methods}


def _evaluate_all(scenario: Scenario, b: Budget, out: Path, seed: int, workers: int | None,
                  learned: dict[str, Path], dataset: Path | None = None) -> list[dict]:
    """Every planner on the same episodes (paired seeds); learned ones per fold."""
    summaries = []
    runs = [(p, p, None) for p in b.baselines] + [(n, n.split(":")[0], c)
                                                   for n, c in learned.items()]
    for label, planner, ckpt in runs:
        s = evaluate_planner(scenario, planner, out / "eval" / label.replace(":", "-"),
                             checkpoint=ckpt, folds=list(_folds(scenario, b)), reps=b.reps,
                             dataset=dataset, seed=seed, workers=workers)
        s["label"] = label
        summaries.append(s)
    plot_recon_curves(summaries, out / "recon_ratio.png")
    return summaries


def _folds(scenario: Scenario, b: Budget) -> tuple[int, ...]:
    return b.folds or tuple(range(1, len(scenario.folds) + 1))


def _s1(scenario, b, out, seed, workers, init) -> dict:
    trained = {k: _train_pair(scenario, b, out, k, seed) for k in _folds(scenario, b)}
    tmpl = {m: out / "fold{fold}" / m / "checkpoint.pt" for m in b.methods}
    summaries = _evaluate_all(scenario, b, out, seed, workers, tmpl)
    learning_curve(out, _folds(scenario, b)[0], out / "learning_curve.png")
    return {"summaries": summaries, "training": trained}


def _s1_checkpoints(out: Path, b: Budget, seed: int, init: Path | None) -> dict[str, Path]:
    """The S1 networks to start from: ``init`` for both, or S1 trained at this budget."""
    if init is not None:
        return {"sslnbv": init, "pcnbv": init}
    s1 = replace(get_scenario("s1"), camera=b.camera) if b.camera else get_scenario("s1")
    _train_pair(s1, b, out / "s1", 1, seed)
    return {m: out / "s1" / "fold1" / m / "checkpoint.pt" for m in ("sslnbv", "pcnbv")}


def _finetune(scenario, b, out, seed, base: dict[str, Path], methods: tuple[str, ...],
              dataset=None) -> dict:
    trained = {}
    for k in _folds(scenario, b):
        trained[k] = {m: _train(m, scenario, b, out / f"fold{k}" / f"{m}-finetuned", k, seed,
                                init=base[m], dataset=dataset) for m in methods}
    return trained


def _s2(scenario, b, out, seed, workers, init) -> dict:
    base = _s1_checkpoints(out, b, seed, init)
    # Fig. 9: only SSL-NBV adapts online; PC-NBV would need S2's ground truth.
    trained = _finetune(scenario, b, out, seed, base, ("sslnbv",))
    learned = {"sslnbv:s1-only": base["sslnbv"], "pcnbv:s1-only": base["pcnbv"],
               "sslnbv:fine-tuned": out / "fold{fold}" / "sslnbv-finetuned" / "checkpoint.pt"}
    return {"summaries": _evaluate_all(scenario, b, out, seed, workers, learned),
            "training": trained}


def _rw(scenario, b, out, seed, workers, init) -> dict:
    from sslnbv.env.factory import CycleFactory
    from sslnbv.world.dataset import collect_dataset

    dataset = out / "dataset"
    if not (dataset / "views.json").is_file():
        factory = CycleFactory(scenario, scenario.plants)
        rng = np.random.default_rng(seed)
        sources = {(p, pl.label()): factory.source(p, pl, rng)
                   for p in scenario.plants for pl in scenario.placements()}
        collect_dataset(dataset, scenario, sources)
    base = _s1_checkpoints(out, b, seed, init)
    trained = _finetune(scenario, b, out, seed, base, ("sslnbv", "pcnbv"), dataset)
    learned = {m: out / "fold{fold}" / f"{m}-finetuned" / "checkpoint.pt"
               for m in ("sslnbv", "pcnbv")}
    summaries = _evaluate_all(scenario, b, out, seed, workers, learned, dataset)
    return {"summaries": summaries, "training": trained}


def learning_curve(out: Path, fold: int, path: Path) -> Path | None:
    """Fig. 8: SSL-NBV's held-out R against its annotations, PC-NBV's A_off marked."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    metrics = out / f"fold{fold}" / "sslnbv" / "metrics.csv"
    with open(metrics) as f:
        rows = [r for r in csv.DictReader(f) if r.get("eval_recon")]
    if not rows:
        return None
    fig, ax = plt.subplots(figsize=(6.4, 4.0), dpi=120)
    ax.plot([int(r["annotations"]) for r in rows], [float(r["eval_recon"]) for r in rows],
            marker="o", ms=3, label="SSL-NBV (validation R after n views)")
    ax.set_xlabel("annotations A_ssl (robot motions)")
    ax.set_ylabel("reconstruction ratio")
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path


def write_report(out_dir: Path, scenario: Scenario, budget: str, sections: dict) -> Path:
    """``report.md``: the curves' figures, a planner table and the annotation counts."""
    lines = [f"# Experiment {scenario.name.upper()} (budget `{budget}`)", "",
             "![reconstruction ratio](recon_ratio.png)", ""]
    if (out_dir / "learning_curve.png").is_file():
        lines += ["![learning curve](learning_curve.png)", ""]
    lines += ["| planner | views to 0.8 | views to 0.9 | final R | AUC | plan time (s, median) |",
              "|---|---|---|---|---|---|"]
    for s in sections["summaries"]:
        lines.append(f"| {s.get('label', s['planner'])} | {views_to_text(s, 0.8)} | "
                     f"{views_to_text(s, 0.9)} | "
                     f"{s['final_recon_ratio']:.3f} | {s['auc']:.3f} | "
                     f"{s['plan_time_s_median']:.4f} |")
    lines += ["", "## Training", "", "| fold | method | iterations | annotations | wall time (s) |",
              "|---|---|---|---|---|"]
    for fold, runs in sections["training"].items():
        for r in runs.values():
            lines.append(f"| {fold} | {r['method']} ({Path(r['checkpoint']).parent.name}) | "
                         f"{r['iterations']} | {r['annotations']} | {r['wall_time_s']} |")
    lines += ["", f"Test plants per fold: {json.dumps(sections['summaries'][0]['test_plants'])}; "
              f"{sections['summaries'][0]['repetitions']} cycles per planner on the same "
              "poses and start views (paired seeds)."]
    path = Path(out_dir) / "report.md"
    path.write_text("\n".join(lines) + "\n")
    (Path(out_dir) / "experiment.json").write_text(json.dumps(sections, indent=1, default=str))
    return path
