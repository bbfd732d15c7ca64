"""``sslnbv demo`` (what ``make demo`` runs): a newcomer sees the learned planner work.

Three parts, a few minutes on two CPU cores, all written to ``OUT/report.md``:

1. the shipped SSL-NBV network of S1 fold 1 against Random, Pre-defined and Voxel-NBV on
   that fold's test plants (never seen in training), on the same cycles (paired);
2. online fine-tuning of that network on a new scenario (S2, peppers) with the weak,
   self-supervised labels, and its learning curve;
3. pictures of one scan by the learned planner.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from sslnbv.env.factory import CycleFactory
from sslnbv.evaluation.figures import plot_recon_curves
from sslnbv.evaluation.harness import (
    EpisodeBatch,
    plan_episodes,
    run_batches,
    summary_of,
)
from sslnbv.evaluation.stats import mean_ci95, paired_comparison, views_to_text
from sslnbv.learning.checkpoint import checkpoint_label
from sslnbv.progress import progress_bar
from sslnbv.studies.config import DemoConfig
from sslnbv.world.scenarios import get_scenario

COMMITTED_CURVE = Path(__file__).with_name("adaptation-s2-fold1.json")
"""The long run's learning curve on S2 fold 1 (``scripts/adaptation_curve.py`` made it from
the runs of ``scripts/adaptation.sh``; docs/results/adaptation.md)."""


def run_demo(out_dir: Path, cfg: DemoConfig | None = None) -> Path:
    """Run the three parts of the demo and write ``out_dir/report.md``."""
    cfg = cfg or DemoConfig()
    seed, workers = cfg.seed, cfg.workers or None
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    comparison = compare_planners(cfg, out_dir, seed, workers)
    adaptation = finetune_s2(cfg, out_dir, seed, workers)
    pictures = scan_pictures(cfg, out_dir, seed)
    return write_demo_report(out_dir, cfg, comparison, adaptation, pictures)


def compare_planners(cfg: DemoConfig, out_dir: Path, seed: int, workers: int | None) -> dict:
    """The shipped network and every baseline on the same cycles of the fold's test plants."""
    s1 = get_scenario("s1")
    test = s1.test_plants(cfg.fold)
    episodes = plan_episodes(s1, {cfg.fold: test}, cfg.cycles, seed)
    factory = CycleFactory(s1, test, label=checkpoint_label(cfg.network))
    batches = [EpisodeBatch(factory, "sslnbv", episodes, {"checkpoint": cfg.network})] + [
        EpisodeBatch(factory, b, episodes) for b in cfg.baselines]
    with progress_bar("demo: planners on S1 test plants", len(batches) * len(episodes)) as tick:
        results = run_batches(batches, workers, lambda *_: tick())
    recon, summaries = {}, []
    for batch, records in zip(batches, results, strict=True):
        name = batch.planner
        recon[name] = np.array([r.recon_ratio for r in records])
        summaries.append({**summary_of(records, "s1", name),
                          "label": "SSL-NBV (shipped)" if name == "sslnbv" else name})
    plot_recon_curves(summaries, out_dir / "recon_ratio.png",
                      f"S1 fold {cfg.fold} test plants {', '.join(test)}: {cfg.cycles} "
                      "paired cycles, mean and 95 % CI")
    paired = {b: paired_comparison(recon["sslnbv"], recon[b]) for b in cfg.baselines}
    return {"test_plants": list(test), "summaries": summaries, "paired": paired}


def finetune_s2(cfg: DemoConfig, out_dir: Path, seed: int, workers: int | None
                ) -> dict:
    """Fine-tune the shipped network online on S2 fold 1's training peppers, keeping a copy
    every ``finetune_eval_every`` iterations, and score each copy and the start network on
    the same ``finetune_eval_cycles`` cycles of the test pepper, never trained on. Returns
    the live curve as (iteration, mean AUC, 95 % CI half-width), the last copy's paired
    difference from the start network, and the committed curve of the long run
    (:data:`COMMITTED_CURVE`)."""
    import torch

    from sslnbv.learning.config import ssl_config
    from sslnbv.learning.online import train_sslnbv
    from sslnbv.learning.train import provenance
    from sslnbv.learning.trainer import snapshot_name

    s2 = get_scenario("s2")
    label = checkpoint_label(cfg.network)
    every = cfg.finetune_eval_every
    ssl = ssl_config("fast", "S2", iterations=cfg.finetune_iterations, label=label,
                     views_per_cycle=s2.n_views, eval_every=0,
                     checkpoint_every=cfg.finetune_iterations,
                     snapshot_at=tuple(range(every, cfg.finetune_iterations + 1, every)))
    run = out_dir / "finetune-s2"
    with progress_bar("demo: online fine-tuning on S2 peppers", ssl.iterations) as tick:
        train_sslnbv(ssl, CycleFactory(s2, s2.training_plants(1), label=label), run, seed,
                     init_checkpoint=cfg.network, progress=lambda row: tick(),
                     device=torch.device("cpu"),
                     provenance=provenance(s2, 1, s2.training_plants(1), Path(cfg.network)))
    test = s2.test_plants(1)
    episodes = plan_episodes(s2, {1: test}, cfg.finetune_eval_cycles, seed)
    factory = CycleFactory(s2, test, label=label)
    points = [(0, cfg.network)] + [(i, str(run / snapshot_name(i))) for i in ssl.snapshot_at]
    batches = [EpisodeBatch(factory, "sslnbv", episodes, {"checkpoint": c}) for _, c in points]
    with progress_bar("demo: scoring the fine-tuned networks on P1",
                      len(batches) * len(episodes)) as tick:
        results = run_batches(batches, workers, lambda *_: tick())
    recon = [np.array([r.recon_ratio for r in records]) for records in results]
    curve = []
    for (iteration, _), r in zip(points, recon, strict=True):
        mean, ci = mean_ci95(r.mean(axis=1, keepdims=True))
        curve.append((iteration, float(mean[0]), float(ci[0, 1] - mean[0])))
    committed = json.loads(COMMITTED_CURVE.read_text())
    plot_learning_curve(curve, committed, out_dir / "finetune_s2.png", test)
    return {"curve": curve, "gain": paired_comparison(recon[-1], recon[0]),
            "committed": committed}


def plot_learning_curve(curve: list[tuple[int, float, float]], committed: dict, path: Path,
                        test: tuple[str, ...]) -> Path:
    """Test-plant AUC (95 % CI bars) against fine-tuning iterations: the live run and,
    beside it, the committed long run on the same test plant."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.0, 3.6), dpi=120)
    its, auc, half = zip(*curve, strict=True)
    ax.errorbar(its, auc, yerr=half, marker="o", capsize=3,
                label=f"this demo, live ({len(curve) and curve[-1][0]} motions)")
    pts = committed["points"]
    ax.errorbar([p["iteration"] for p in pts], [p["auc"] for p in pts],
                yerr=[p["auc_ci95"] for p in pts], marker="s", ls="--", capsize=3, alpha=0.7,
                label=f"committed run ({committed['cycles']} cycles a point)")
    ax.set_xlabel("online iterations on S2 (robot motions)")
    ax.set_ylabel(f"AUC on test pepper {', '.join(test)}")
    ax.set_title("Fine-tuning the S1 network on peppers (S2), self-supervised")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path


def scan_pictures(cfg: DemoConfig, out_dir: Path, seed: int) -> list[str]:
    """PNGs of one scan of a test plant by the shipped network (``sslnbv show``)."""
    from sslnbv.evaluation.show import Show, show_cycle

    s1 = get_scenario("s1")
    shown = show_cycle(s1, Show(s1.test_plants(cfg.fold)[0], seed=seed), "sslnbv",
                       out_dir / "scan", Path(cfg.network))
    return [f"scan/{name}" for name in shown["pictures"].values()]


def _verdict(gain: dict) -> str:
    """A paired AUC difference in words: p < 0.05 counts as ahead or behind."""
    if gain["p_auc"] >= 0.05:
        return "level with"
    return "ahead of" if gain["d_auc"] > 0 else "behind"


def _adaptation_lines(cfg: DemoConfig, adaptation: dict) -> list[str]:
    """The second act in words: the live run's gain, then the committed run beside it."""
    curve, gain, committed = adaptation["curve"], adaptation["gain"], adaptation["committed"]
    (_, start, _), (last, end, _) = curve[0], curve[-1]
    pts = committed["points"]
    best = max(pts[1:], key=lambda p: p["d_auc"])
    return [
        f"**Live, in this demo.** The same network keeps learning on peppers (scenario S2) "
        f"from its own captures: {last} robot motions, each labelled by what it added to "
        f"the cloud (the `{checkpoint_label(cfg.network)}` IG label), no human label. On "
        f"the same {cfg.finetune_eval_cycles} scans of the test pepper, never trained on, "
        f"its AUC goes from {start:.3f} to {end:.3f}: {gain['d_auc']:+.3f} ± "
        f"{gain['d_auc_ci95']:.3f} (95 % CI, paired), p = {gain['p_auc']:.2g}, so it is "
        f"{_verdict(gain)} the network it started from.", "",
        f"**Committed, the long run** (dashed; {committed['cycles']} scans a point, the "
        f"same settings and test pepper; {committed['made_by']}): "
        + ", ".join(f"{p['auc']:.3f} after {p['iteration']}" for p in pts)
        + f" motions; the largest gain over the start network {best['d_auc']:+.3f} "
        f"(p = {best['p_auc']:.2g}) after {best['iteration']}. The live run is the first "
        f"{last} motions of it, scored on fewer scans; docs/results/adaptation.md has all "
        "three folds and the commands.", ""]


def write_demo_report(out_dir: Path, cfg: DemoConfig, comparison: dict, adaptation: dict,
                      pictures: list[str]) -> Path:
    """``report.md`` in plain words, with the figures and the paired table."""
    s = {x["planner"]: x for x in comparison["summaries"]}
    ours = s["sslnbv"]
    lines = [
        "# sslnbv demo: a robot that learned where to look", "",
        f"A simulated depth camera scans tomato plants it never saw in training "
        f"({', '.join(comparison['test_plants'])}, S1 fold {cfg.fold}), "
        f"{ours['views']} views per scan. The learned planner is the shipped "
        f"network `{cfg.network}`: the PC-NBV network trained online, without any human "
        f"label, on the other eight tomatoes (SSL-NBV). Every planner meets the same "
        f"{cfg.cycles} plant poses and start views.", "",
        "![reconstruction ratio per view](recon_ratio.png)", "",
        "| planner | R after 2 / 4 / 6 / 10 views | views to 0.8 / 0.9 | AUC | "
        "SSL-NBV's AUC gain (95 % CI) | p (paired t-test) |",
        "|---|---|---|---|---|---|"]
    for name, summ in s.items():
        r = summ["recon_ratio_mean"]
        gain = comparison["paired"].get(name)
        cells = ("-", "-") if gain is None else (
            f"{gain['d_auc']:+.3f} ± {gain['d_auc_ci95']:.3f}", f"{gain['p_auc']:.2g}")
        lines.append(f"| {summ['label']} | {r[1]:.3f} / {r[3]:.3f} / {r[5]:.3f} / "
                     f"{r[-1]:.3f} | {views_to_text(summ, 0.8)} / {views_to_text(summ, 0.9)}"
                     f" | {summ['auc']:.3f} | {cells[0]} | {cells[1]} |")
    verdict = {b: _verdict(g) for b, g in comparison["paired"].items()}
    said = "; ".join(f"{v} {', '.join(b for b in verdict if verdict[b] == v)}"
                     for v in ("ahead of", "level with", "behind") if v in verdict.values())
    lines += ["", f"**What it shows.** The learned planner reaches "
              f"{ours['recon_ratio_mean'][3]:.0%} of the plant's surface after 4 views. "
              f"On these scans it is {said} (p < 0.05 counts as ahead or behind). AUC is the "
              "mean R over the views of a scan (higher: faster reconstruction).", "",
              "## Learning on a new crop, online", "",
              "![fine-tuning learning curve](finetune_s2.png)", ""]
    lines += _adaptation_lines(cfg, adaptation)
    lines += ["## One scan, step by step", ""]
    lines += [f"![{Path(p).stem}]({p})" for p in pictures]
    lines += ["", "## Going further", "",
              "- the paper's experiments: `sslnbv experiment s1 --budget fast --out runs/s1`",
              "- train your own network: `sslnbv train --method sslnbv --scenario s1 --fold 2 "
              "--preset fast --label log_count --out runs/fold2`",
              "- any planner on any fold: `sslnbv evaluate --scenario s1 --planner sslnbv "
              "--checkpoint 's1-fold{fold}' --out runs/eval`",
              "- pictures of a scan: `sslnbv show --scenario s1 --plant T3 --planner sslnbv "
              "--checkpoint s1-fold1 --out show`", ""]
    path = out_dir / "report.md"
    path.write_text("\n".join(lines))
    (out_dir / "demo.json").write_text(json.dumps(
        {"comparison": comparison, "finetune_curve": adaptation["curve"],
         "finetune_gain": adaptation["gain"], "pictures": pictures}, indent=1))
    return path
