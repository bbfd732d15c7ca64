"""How well a planner's scores rank the candidate views against the truth (ours).

The reconstruction curves of section 2.3.1 say how well a planner does; this says why.
For states reached by random views (the same states for every planner), each planner's
scores of the unvisited views (``last_gains``, the predicted IG of the learned planners,
the estimated gain of Voxel-NBV) are compared with the true number of new points each
view would add (the ``count`` label, captured but not fused: the ranking that
``count``, ``log_count`` and ``growth`` share, and that greedy choice on it turns into
the IG-oracle's curve). Per planner:

* ``spearman``: rank correlation of scores and truth within a state, averaged over
  states (1 = a perfect IG predictor's ranking, 0 = none);
* ``top1`` / ``top3``: how often the truly best view is the planner's first choice / among
  its first three;
* ``gain_ratio``: the new points of the planner's choice over the best view's; ``random``
  gives what a uniformly random choice would get.

A few states are enough to compare IG predictors without running whole evaluations::

    sslnbv ranking --scenario s1 --fold 1 --planners voxel,sslnbv@s1-fold1
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from scipy import stats

from sslnbv.env import CycleState
from sslnbv.env.factory import CycleFactory
from sslnbv.evaluation.harness import plan_episodes
from sslnbv.evaluation.protocol import Ranking
from sslnbv.evaluation.stats import mean_ci95
from sslnbv.planners.base import Planner
from sslnbv.world.scenarios import Scenario

METRICS = ("spearman", "top1", "top3", "gain_ratio")
"""The per-state measures, in table order."""


def state_measures(scores: np.ndarray, truth: np.ndarray) -> dict[str, float]:
    """The measures of one state: ``scores`` and ``truth`` over its unvisited views (n,)."""
    best = truth.max()
    order = np.argsort(-scores, kind="stable")
    rho = stats.spearmanr(scores, truth)[0] if np.ptp(scores) > 0 and np.ptp(truth) > 0 \
        else 0.0
    return {"spearman": float(rho),
            "top1": float(truth[order[0]] >= best),
            "top3": float(truth[order[:3]].max() >= best),
            "gain_ratio": float(truth[order[0]] / best) if best > 0 else 1.0}


def _scores(planner: Planner, state: CycleState) -> np.ndarray:
    planner.select(state)
    gains = getattr(planner, "last_gains", None)
    if gains is None:
        raise ValueError(f"planner {planner.name!r} scores no views (it sets no last_gains): "
                         "only planners that predict or estimate a gain can be ranked")
    return np.asarray(gains, dtype=np.float64)


def ranking_quality(scenario: Scenario, ranking: Ranking) -> dict:
    """Rank measures of every planner of ``ranking`` on the same states of its ``reps``
    cycles of its ``fold``'s test plants, each after 1 .. ``steps`` random views.

    Returns ``{"planners": {label: {metric: mean, metric_ci95: half-width}}, "random":
    {"gain_ratio": ...}, "states": int}``; the learned planners' checkpoints must not have
    been trained on the fold's test plants (checked as ``evaluate`` does).
    """
    from sslnbv.evaluation.crossval import check_unseen

    specs, fold, reps, seed = ranking.planners, ranking.fold, ranking.reps, ranking.seed
    test = scenario.test_plants(fold)
    for spec in specs:
        if spec.checkpoint:
            check_unseen(Path(spec.fold_checkpoint(fold) or ""), test)
    planners = [spec.build(fold) for spec in specs]
    factory = CycleFactory(scenario, test, label="count")
    steps = ranking.steps or scenario.n_views - 1
    rows: dict[str, list[dict[str, float]]] = {spec.label: [] for spec in specs}
    chance = []
    for episode in plan_episodes(scenario, {fold: test}, reps, seed):
        rng = np.random.default_rng(episode.seed)
        cycle = factory.simulate(episode.plant, episode.placement, rng)
        for planner in planners:
            planner.reset(cycle, np.random.default_rng(episode.seed))
        state = cycle.reset(episode.start_view)
        for _ in range(steps):
            views = np.flatnonzero(~state.visited)
            truth = np.array([cycle.candidate_label(int(v)) for v in views])
            for spec, planner in zip(specs, planners, strict=True):
                rows[spec.label].append(state_measures(_scores(planner, state)[views], truth))
            chance.append(truth.mean() / truth.max() if truth.max() > 0 else 1.0)
            state = cycle.step(int(rng.choice(views)))  # the same states for every planner
    return {"planners": {k: _means(v) for k, v in rows.items()},
            "random": {"gain_ratio": float(np.mean(chance))}, "states": len(chance),
            "fold": fold, "reps": reps, "steps": steps, "seed": seed,
            "scenario": scenario.name}


def _means(rows: list[dict[str, float]]) -> dict[str, float]:
    out = {}
    for key in METRICS:
        mean, ci = mean_ci95(np.array([[r[key]] for r in rows]))
        out[key], out[f"{key}_ci95"] = float(mean[0]), float(ci[0, 1] - mean[0])
    return out


def ranking_markdown(result: dict) -> list[str]:
    """The result as a markdown table (mean ± 95 % CI half-width)."""
    lines = [f"| planner | {' | '.join(METRICS)} |", "|---" * (len(METRICS) + 1) + "|"]
    for label, m in result["planners"].items():
        cells = [f"{m[k]:.3f} ± {m[k + '_ci95']:.3f}" for k in METRICS]
        lines.append(f"| {label} | {' | '.join(cells)} |")
    lines.append(f"| random choice | | | | {result['random']['gain_ratio']:.3f} |")
    lines += ["", f"{result['states']} states: {result['reps']} cycles of "
              f"{result['scenario'].upper()} fold {result['fold']}'s test plants, after 1 to "
              f"{result['steps']} random views (seed {result['seed']}); truth: the count of "
              "new points of every unvisited view."]
    return lines


def write_ranking(result: dict, out_dir: Path | None = None) -> str:
    """The markdown table of ``result``; also ``ranking.json`` and ``ranking.md`` in
    ``out_dir`` when given."""
    import json

    table = "\n".join(ranking_markdown(result)) + "\n"
    if out_dir is not None:
        out_dir.mkdir(parents=True, exist_ok=True)
        (out_dir / "ranking.json").write_text(json.dumps(result, indent=1))
        (out_dir / "ranking.md").write_text(table)
    return table
