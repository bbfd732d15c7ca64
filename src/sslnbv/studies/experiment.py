"""Whole experiments of the paper (section 2.2): train, evaluate every planner, report.

* ``s1``: per fold, PC-NBV offline and SSL-NBV online on the training tomatoes, then
  every planner on the test plants (Q1, Fig. 7, Table 1), and SSL-NBV's networks at
  fixed ratios of PC-NBV's annotations against it (Fig. 8).
* ``s2``: the S1 networks on pepper, before and after fine-tuning (Q2, Q3, Fig. 9).
* ``rw``: simulated noisy captures of RW's own plants (RT1-RT3) collected as a dataset,
  networks pre-trained on all of S1's T1-T10 fine-tuned on it and every planner replayed
  on it (Q4, Fig. 10, Fig. 11).

Each training run (a method on a fold) is one task of the backend, side by side (on
``backend="ray"`` a Ray task), and then every planner's cycles are
(:mod:`~sslnbv.evaluation.ray_backend`).

Every report pairs each planner with SSL-NBV on the same cycles (AUC and R(final):
difference, 95 % CI, two-sided paired t-test), and runs Voxel-NBV both as the authors did
(``voxel-grid``) and as ours (``voxel``).

Budgets are named overrides: ``tiny`` (tests, minutes), ``fast`` (a CPU afternoon),
``paper`` (the paper's iterations, folds and repetitions).
"""

from __future__ import annotations

import csv
import json
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from sslnbv.evaluation.backends import get_backend
from sslnbv.evaluation.compare import comparison_markdown, comparison_rows
from sslnbv.evaluation.crossval import (
    EvalConfig,
    evaluate_planner,
    finish_evaluation,
    prepare_evaluation,
    run_jobs,
)
from sslnbv.evaluation.figures import plot_recon_curves
from sslnbv.geometry.camera import CameraIntrinsics
from sslnbv.learning.checkpoint import CHECKPOINT_NAME
from sslnbv.learning.config import TrainSpec
from sslnbv.learning.train import offline_annotations, train_method
from sslnbv.planners.base import PlannerSpec
from sslnbv.ray_support import Execution
from sslnbv.studies.config import Experiment
from sslnbv.studies.efficiency import (
    annotation_efficiency,
    efficiency_markdown,
    plot_efficiency,
    snapshot_iterations,
)
from sslnbv.studies.table1 import table1_markdown, time_table1
from sslnbv.studies.table1 import to_json as table1_json
from sslnbv.world.scenarios import Scenario, get_scenario

BASELINES = ("random", "predefined", "voxel", "voxel-grid", "ig-oracle", "oracle")
"""``voxel-grid`` is Voxel-NBV as the authors ran it (gain over the whole grid, the paper's
baseline), ``voxel`` ours (gain near the surface)."""
TIMED = ("sslnbv", "pcnbv", "voxel", "voxel-grid")
"""Planners of Table 1 (IG-prediction time), where an experiment ran them."""
TIMING_REPS = 5
"""Cycles per planner timed again on the CPU where the evaluation ran on a GPU."""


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
    """Learned planners trained (PC-NBV's offline labels are the costly part):
    ``sslnbv`` (the paper's Eq. 2 label), ``pcnbv``, and ``sslnbv:LABEL``, SSL-NBV on
    another label of :data:`~sslnbv.geometry.metrics.LABELS` (S1 only)."""
    redo: bool = False
    """Run every stage again (``--force``). Otherwise a rerun skips what a previous run
    finished and continues what it left half done: a training run is resumed from its
    checkpoint, an evaluation's cycles kept in its ``records.jsonl`` are read back
    (:mod:`~sslnbv.evaluation.journal`). With it, training starts afresh and the
    journals are discarded."""


BUDGETS = {
    "tiny": Budget("tiny", (1,), 2, None, 24, CameraIntrinsics(160, 120),
                   ("random", "predefined", "oracle"), ("sslnbv", "sslnbv:count", "pcnbv")),
    "fast": Budget("fast", (1,), 50, 5000, 2000, methods=("sslnbv", "sslnbv:log_count", "pcnbv")),
    "paper": Budget("paper", None, 50, None, None),
}


def run_experiment(experiment: Experiment, out_dir: Path, scenario: Scenario | None = None
                   ) -> Path:
    """Run ``experiment`` and write ``out_dir/report.md``.

    ``scenario`` replaces the named scenario's world (its plants and folds, say) while
    keeping the experiment's protocol. The evaluations and the folds' training runs run
    on the experiment's ``execution`` backend (worker processes here, or Ray tasks on a
    cluster). A rerun into ``out_dir`` resumes: finished training runs and cycles are
    kept, unless ``force`` (:attr:`Budget.redo`).
    """
    name, budget, seed, folds = (experiment.name, experiment.budget, experiment.seed,
                                 experiment.folds)
    if budget not in BUDGETS:
        raise ValueError(f"unknown budget {budget!r}; choose one of {', '.join(BUDGETS)}")
    b = replace(BUDGETS[budget], redo=experiment.force)
    out_dir = Path(out_dir)
    scenario = scenario or get_scenario(name)
    if folds is not None:
        unknown = sorted(set(folds) - set(range(1, len(scenario.folds) + 1)))
        if unknown or not folds:
            raise ValueError(f"folds {','.join(map(str, folds))}: {name} has folds "
                             f"1-{len(scenario.folds)}")
        b = replace(b, folds=tuple(folds))
    if b.camera is not None:
        scenario = replace(scenario, camera=b.camera)
    runner = {"s1": _s1, "s2": _s2, "rw": _rw}[name]
    starts = {m: Path(c) for m, c in (("sslnbv", experiment.init),
                                      ("pcnbv", experiment.init_pcnbv)) if c}
    for method, ckpt in starts.items():
        _check_start(method, ckpt)
    sections = runner(scenario, b, out_dir, seed, experiment.execution, starts)
    return write_report(out_dir, scenario, budget, sections)


def _train(method: str, scenario: Scenario, b: Budget, out_dir: Path, fold: int, seed: int,
           init: Path | None = None, dataset: Path | None = None,
           snapshots: tuple[int, ...] = ()) -> dict:
    """``method`` trained at the budget's size: T iterations (SSL-NBV) or F samples;
    SSL-NBV keeps its network at the iterations ``snapshots``."""
    method, _, label = method.partition(":")
    keep = (f"snapshot_at={','.join(map(str, snapshots))}",) if snapshots else ()
    resume = not b.redo and (Path(out_dir) / CHECKPOINT_NAME).is_file()  # a rerun: go on
    job = TrainSpec(method, fold=fold, preset=b.preset, seed=seed, overwrite=not resume,
                    dataset=dataset, init=init, resume=resume,
                    settings=keep + ((f"label={label}",) if label else ()),
                    iterations=b.iterations if method == "sslnbv" else None,
                    samples=b.pcnbv_samples if method == "pcnbv" else None)
    return train_method(job, scenario, out_dir)


def _train_runs(scenario: Scenario, b: Budget, execution: Execution,
                runs: dict[tuple[int, str], Path], seed: int,
                init: dict[str, Path] | None = None,
                dataset: Path | None = None) -> dict[int, dict[str, dict]]:
    """Each (fold, method) of ``runs`` trained into its directory, each run one task of the
    backend, side by side. SSL-NBV keeps its network at the Figs. 8 / 11 ratios of
    PC-NBV's A_off, known before PC-NBV trains; returns fold -> method -> summary."""
    keep = snapshot_iterations(offline_annotations(scenario, b.preset, b.pcnbv_samples))
    calls = [(m, scenario, b, d, k, seed, (init or {}).get(m), dataset,
              keep if m == "sslnbv" else ()) for (k, m), d in runs.items()]
    trained: dict[int, dict[str, dict]] = {}
    for (k, m), summary in zip(runs, get_backend(execution).map(_train, calls), strict=True):
        trained.setdefault(k, {})[m] = summary
    return trained


def _fold_runs(out: Path, folds: tuple[int, ...], methods: tuple[str, ...],
               suffix: str = "") -> dict[tuple[int, str], Path]:
    """Each method on each fold into ``out/fold<k>/<name><suffix>``."""
    return {(k, m): out / f"fold{k}" / f"{_dir_name(m)}{suffix}" for k in folds for m in methods}


def _dir_name(method: str) -> str:
    """``sslnbv:log_count`` trains in ``sslnbv-log_count``."""
    return method.replace(":", "-")


def _evaluate_all(scenario: Scenario, b: Budget, out: Path, seed: int,
                  execution: Execution, learned: dict[str, Path],
                  dataset: Path | None = None) -> list[dict]:
    """Every planner on the same episodes (paired seeds); learned ones per fold. All
    planners' cycles run at once (on Ray: interleaved tasks), each kept as it finishes."""
    runs = [(p, p, None) for p in b.baselines] + [(n, n.split(":")[0], c)
                                                   for n, c in learned.items()]
    config = EvalConfig(folds=_folds(scenario, b), reps=b.reps, dataset=dataset,
                        seed=seed, redo=b.redo, execution=execution)
    jobs = [prepare_evaluation(scenario, PlannerSpec(planner, ckpt and str(ckpt)),
                               out / "eval" / _dir_name(label), config)
            for label, planner, ckpt in runs]
    run_jobs(jobs, config, f"{len(jobs)} planners on {scenario.name}")
    summaries = []
    for (label, _, _), job in zip(runs, jobs, strict=True):
        s = finish_evaluation(job)
        s["label"], s["eval_dir"] = label, str(job.out_dir)
        summaries.append(s)
    plot_recon_curves(summaries, out / "recon_ratio.png")
    return summaries


def _folds(scenario: Scenario, b: Budget) -> tuple[int, ...]:
    return b.folds or tuple(range(1, len(scenario.folds) + 1))


def _s1(scenario, b, out, seed, execution, init) -> dict:
    trained = _train_runs(scenario, b, execution, _fold_runs(out, _folds(scenario, b), b.methods),
                          seed)
    tmpl = {m: out / "fold{fold}" / _dir_name(m) / "checkpoint.pt" for m in b.methods}
    summaries = _evaluate_all(scenario, b, out, seed, execution, tmpl)
    learning_curve(out, _folds(scenario, b)[0], out / "learning_curve.png")
    return {"summaries": summaries, "training": trained,
            "cpu_timing": _cpu_timing(scenario, summaries, out, b, seed),
            **_split_timing(scenario, b, seed, tmpl.get("sslnbv")),
            **_efficiency(scenario, b, out, seed, execution, trained, "sslnbv", "Fig. 8")}


def _cpu_timing(scenario: Scenario, summaries: list[dict], out: Path, b: Budget,
                seed: int) -> list[dict]:
    """Table 1 on the CPU too where the evaluation ran on a GPU (else it already is)."""
    import torch

    if not torch.cuda.is_available():
        return []
    return retime(scenario, summaries, out / "timing", "cpu", min(b.reps, TIMING_REPS), seed)


def _split_timing(scenario: Scenario, b: Budget, seed: int,
                  checkpoint: Path | None) -> dict:
    """Table 1 like for like (:mod:`~sslnbv.studies.table1`): IG prediction, map
    integration and the whole decision timed apart on ``TIMING_REPS`` cycles of the
    first fold; nothing where the budget runs no ``voxel-grid``."""
    if "voxel-grid" not in b.baselines:
        return {}
    k = _folds(scenario, b)[0]
    ckpt = Path(str(checkpoint).format(fold=k)) if checkpoint is not None else None
    rows = time_table1(scenario, k, min(b.reps, TIMING_REPS), seed,
                       ckpt if ckpt is not None and ckpt.is_file() else None)
    return {"table1_split": {"fold": k, "markdown": table1_markdown(rows),
                             "rows": table1_json(rows)}}


def _efficiency(scenario: Scenario, b: Budget, out: Path, seed: int,
                execution: Execution, trained: dict, run_name: str, figure: str,
                dataset: Path | None = None) -> dict:
    """Figs. 8 / 11 on the first fold: SSL-NBV's kept networks against PC-NBV on its test
    plants; nothing where the budget trains only one of them."""
    k = _folds(scenario, b)[0]
    if not {"sslnbv", "pcnbv"} <= set(trained.get(k, {})):
        return {}
    result = annotation_efficiency(scenario, out / f"fold{k}" / run_name, out / "eval" / "pcnbv",
                                   out / "efficiency", k, trained[k]["pcnbv"]["annotations"],
                                   final_eval=out / "eval" / "sslnbv", reps=b.reps, seed=seed,
                                   dataset=dataset, redo=b.redo, execution=execution)
    plot_efficiency(result, out / "annotation_efficiency.png",
                    f"{figure}: annotation efficiency, {scenario.name.upper()} fold {k}")
    return {"efficiency": result, "efficiency_figure": figure}


def _check_start(method: str, ckpt: Path) -> None:
    """A start network given for ``method`` must be one of its: a PC-NBV row that is an
    SSL-NBV network (or the reverse) would be reported under the wrong name."""
    from sslnbv.learning.checkpoint import checkpoint_meta

    trained = checkpoint_meta(ckpt).method  # a clear error where there is none
    if trained != method:
        option = "init" if method == "sslnbv" else "init_pcnbv"
        other = "init_pcnbv" if method == "sslnbv" else "init"
        raise ValueError(f"{option} {ckpt} is a {trained} network, not {method}: give it "
                         f"as {other}, or leave {option} out to train {method} first")


def _s1_checkpoints(out: Path, b: Budget, seed: int, execution: Execution,
                    init: dict[str, Path], all_plants: bool = False) -> dict[str, Path]:
    """The S1 networks to start from: those of ``init``, the others trained at this budget
    on fold 1's training plants, or on all of T1-T10 (``all_plants``: RW, whose plants
    RT1-RT3 are none of them)."""
    missing = tuple(m for m in ("sslnbv", "pcnbv") if m not in init)
    s1 = replace(get_scenario("s1"), camera=b.camera) if b.camera else get_scenario("s1")
    if all_plants:  # one fold without test plants: every S1 plant trains
        s1 = replace(s1, folds=((),))
    if missing:
        _train_runs(s1, b, execution, _fold_runs(out / "s1", (1,), missing), seed)
    return {m: init.get(m, out / "s1" / "fold1" / m / "checkpoint.pt")
            for m in ("sslnbv", "pcnbv")}


def _finetune(scenario, b, out, seed, execution, base: dict[str, Path],
              methods: tuple[str, ...], dataset=None) -> dict:
    runs = _fold_runs(out, _folds(scenario, b), methods, "-finetuned")
    return _train_runs(scenario, b, execution, runs, seed, base, dataset)


def _s2(scenario, b, out, seed, execution, init) -> dict:
    base = _s1_checkpoints(out, b, seed, execution, init)
    # Fig. 9: only SSL-NBV adapts online; PC-NBV would need S2's ground truth.
    trained = _finetune(scenario, b, out, seed, execution, base, ("sslnbv",))
    learned = {"sslnbv:s1-only": base["sslnbv"], "pcnbv:s1-only": base["pcnbv"],
               "sslnbv:fine-tuned": out / "fold{fold}" / "sslnbv-finetuned" / "checkpoint.pt"}
    return {"summaries": _evaluate_all(scenario, b, out, seed, execution, learned),
            "training": trained}


def _rw(scenario, b, out, seed, execution, init) -> dict:
    from sslnbv.env.factory import CycleFactory
    from sslnbv.world.dataset import collect_dataset

    dataset = out / "dataset"
    if not (dataset / "views.json").is_file():
        factory = CycleFactory(scenario, scenario.plants)
        rng = np.random.default_rng(seed)
        sources = {(p, pl.label()): factory.source(p, pl, rng)
                   for p in scenario.plants for pl in scenario.placements()}
        collect_dataset(dataset, scenario, sources)
    base = _s1_checkpoints(out, b, seed, execution, init, all_plants=True)
    trained = _finetune(scenario, b, out, seed, execution, base, ("sslnbv", "pcnbv"),
                        dataset)
    learned = {m: out / "fold{fold}" / f"{m}-finetuned" / "checkpoint.pt"
               for m in ("sslnbv", "pcnbv")}
    summaries = _evaluate_all(scenario, b, out, seed, execution, learned, dataset)
    return {"summaries": summaries, "training": trained,
            **_efficiency(scenario, b, out, seed, execution, trained, "sslnbv-finetuned",
                          "Fig. 11", dataset)}


def learning_curve(out: Path, fold: int, path: Path) -> Path | None:
    """SSL-NBV's validation score during training against its annotations A_ssl.

    The score is the trainer's ``eval_recon``: mean final R of greedy cycles on fixed
    validation cycles of the *training* plants, not the fold's test plants; the paper's
    Fig. 8 on the test plants is :func:`~sslnbv.studies.efficiency.plot_efficiency`.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    metrics = out / f"fold{fold}" / "sslnbv" / "metrics.csv"
    if not metrics.is_file():  # a budget that trains no SSL-NBV
        return None
    with open(metrics) as f:
        rows = [r for r in csv.DictReader(f) if r.get("eval_recon")]
    if not rows:
        return None
    fig, ax = plt.subplots(figsize=(6.4, 4.0), dpi=120)
    ax.plot([int(r["annotations"]) for r in rows], [float(r["eval_recon"]) for r in rows],
            marker="o", ms=3, label="SSL-NBV (validation R, training plants)")
    ax.set_xlabel("annotations A_ssl (robot motions)")
    ax.set_ylabel("reconstruction ratio")
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path


def write_report(out_dir: Path, scenario: Scenario, budget: str, sections: dict) -> Path:
    """``report.md``: the curves, the planners with SSL-NBV's paired differences, the
    IG-prediction times (Table 1), the annotation efficiency (Figs. 8 / 11), training."""
    out_dir = Path(out_dir)
    summaries = sections["summaries"]
    lines = [f"# Experiment {scenario.name.upper()} (budget `{budget}`)", "",
             "![reconstruction ratio](recon_ratio.png)", "", "## Planners", "",
             *_planner_tables(summaries), "## IG-prediction time (Table 1)", "",
             *timing_markdown(summaries + sections.get("cpu_timing", []),
                              summaries[_references(summaries)[0]]["label"])]
    if "table1_split" in sections:
        split = sections["table1_split"]
        lines += ["", "### Like for like: each part of a decision (s, mean ± std)", "",
                  *split["markdown"], "",
                  f"Fold {split['fold']}, the same states for every planner (cycles driven "
                  "by `voxel-grid`), on the CPU. IG prediction is the paper's measure: the "
                  "network's forward pass (with sampling P^a), Voxel-NBV's scoring of all M "
                  "views on the map as it stands; map integration is Voxel-NBV's alone; "
                  "the whole decision is `select` timed on its own "
                  "(`sslnbv.studies.table1`, `scripts/table1.py`)."]
    if "efficiency" in sections:
        lines += ["", f"## Annotation efficiency ({sections['efficiency_figure']})", "",
                  "![annotation efficiency](annotation_efficiency.png)", "",
                  *efficiency_markdown(sections["efficiency"])]
    if (out_dir / "learning_curve.png").is_file():
        lines += ["", "![learning curve](learning_curve.png)", "",
                  "Training curve: SSL-NBV's validation score (final R of fixed cycles of "
                  "the training plants, not the test fold) against its annotations."]
    lines += ["", *_training_table(sections["training"]), "",
              f"Test plants per fold: {json.dumps(summaries[0]['test_plants'])}; "
              f"{summaries[0]['repetitions']} cycles per planner on the same poses and start "
              "views (paired seeds)."]
    path = out_dir / "report.md"
    path.write_text("\n".join(lines) + "\n")
    (out_dir / "experiment.json").write_text(json.dumps(sections, indent=1, default=str))
    return path


def _references(summaries: list[dict]) -> list[int]:
    """Indices of the SSL-NBVs the others are tested against: each one this experiment
    trained (one per label; not S2's S1-only start network), else the first planner."""
    hits = [i for i, s in enumerate(summaries)
            if s["label"].startswith("sslnbv") and not s["label"].endswith(":s1-only")]
    return hits or [0]


def _planner_tables(summaries: list[dict]) -> list[str]:
    """Every planner's figures and its paired difference from each SSL-NBV (compare.py):
    one table per reference, titled by it where there are several."""
    refs = _references(summaries)
    lines = []
    for ref in refs:
        rows = comparison_rows([Path(s["eval_dir"]) for s in summaries],
                               [s["label"] for s in summaries], ref)
        title = [f"### Against {rows[ref]['name']}", ""] if len(refs) > 1 else []
        table = comparison_markdown(rows, rows[ref]["name"]).rstrip("\n").split("\n")
        lines += [*title, *table, ""]
    return lines


def timing_markdown(summaries: list[dict], reference: str) -> list[str]:
    """Table 1: time per planner decision (mean ± std over every decision of the
    evaluation) of the learned and voxel planners on each device they were timed on
    (a summary's ``device``, default the evaluation's), and its ratio to ``reference``'s
    on the same device."""
    timed = [s for s in summaries if s["label"].split(":")[0] in TIMED]
    lines = ["| device | planner | time per decision (s), mean ± std | decisions | "
             f"ratio to {reference} |", "|---|---|---|---|---|"]
    for s in timed:
        device = s.get("device")
        ref = next((r["plan_time_s_mean"] for r in timed
                    if r["label"] == reference and r.get("device") == device), 0.0)
        ratio = f"{s['plan_time_s_mean'] / ref:.3g}" if ref > 0 else "-"
        lines.append(f"| {_device(device)} | {s['label']} | {s['plan_time_s_mean']:.3g} ± "
                     f"{s['plan_time_s_std']:.2g} | {s['repetitions'] * (s['views'] - 1)} | "
                     f"{ratio} |")
    if not any(s["label"].startswith("voxel") for s in timed):
        lines += ["", "Voxel-NBV was not run at this budget: no Voxel / SSL-NBV ratio."]
    return lines + ["", "Measured in the evaluation's cycles. A decision: sampling P^a and "
                    "the network's forward pass for all M views (learned); integrating the "
                    "latest view into the grid and scoring every unvisited view (Voxel-NBV). "
                    "Not the paper's measure, which times the IG prediction alone: the "
                    "like-for-like split follows where this budget runs `voxel-grid`."]


def retime(scenario: Scenario, summaries: list[dict], out: Path, device: str,
           reps: int = TIMING_REPS, seed: int = 0) -> list[dict]:
    """Table 1's planners of ``summaries`` again on ``reps`` cycles of their first fold,
    each planner on ``device``: the CPU rows where the evaluation ran on a GPU."""
    again = []
    for s in summaries:
        planner = s["label"].split(":")[0]
        if planner not in TIMED:
            continue
        r = evaluate_planner(scenario, planner, out / f"{_dir_name(s['label'])}-{device}",
                             checkpoint=s["checkpoint"], folds=s["folds"][:1], reps=reps,
                             dataset=s["dataset"] and Path(s["dataset"]), seed=seed,
                             execution=Execution(workers=1), device=device)
        again.append({**r, "label": s["label"], "device": device})
    return again


def _device(device: str | None = None) -> str:
    """A Table 1 device: ``cpu``, or by default where the evaluation ran the networks and
    Voxel-NBV's scoring, the CUDA GPU when there is one (both pick it), else the CPU."""
    from sslnbv.evaluation.timing import machine

    info = machine()
    if device is None and "gpu" in info:
        return f"GPU ({info['gpu']})"
    return f"CPU ({info['cpu']})"


def _training_table(training: dict) -> list[str]:
    lines = ["## Training", "", "| fold | method | iterations | annotations | wall time (s) |",
             "|---|---|---|---|---|"]
    for fold, runs in training.items():
        for r in runs.values():
            lines.append(f"| {fold} | {r['method']} ({Path(r['checkpoint']).parent.name}) | "
                         f"{r['iterations']} | {r['annotations']} | {r['wall_time_s']} |")
    return lines
