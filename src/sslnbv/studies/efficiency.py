"""Annotation efficiency (Figs. 8 and 11, section 2.3.2): SSL-NBV at fixed ratios of
PC-NBV's annotations, each network against PC-NBV on the same test cycles.

A_ssl is SSL-NBV's robot motions (its iterations), A_off = F x M PC-NBV's labels; both
are the ``annotations`` of their checkpoints. The online trainer keeps a copy of its
network at each ratio (``SSLConfig.snapshot_at``); each copy is evaluated on a fold's test
plants with the cycles PC-NBV ran there, and tested against it with a paired two-sided
t-test on R(final). The first ratio where p > 0.05 is where the paper reads "similar to
PC-NBV" (9 % in S1, 21 % in RW).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from sslnbv.evaluation.compare import comparison_rows
from sslnbv.evaluation.crossval import evaluate_planner
from sslnbv.learning.checkpoint import CHECKPOINT_NAME, load_checkpoint
from sslnbv.learning.trainer import snapshot_name

RATIOS = (0.02, 0.05, 0.09, 0.21, 0.5, 1.0)
"""A_ssl / A_off at which SSL-NBV's network is kept (the paper's 9 % and 21 % included)."""
ALPHA = 0.05
"""Significance level: p above it reads as no difference from PC-NBV."""


def snapshot_iterations(a_off: int, ratios: tuple[float, ...] = RATIOS) -> tuple[int, ...]:
    """SSL-NBV iterations at which A_ssl reaches ``ratios`` of ``a_off`` (at least 1)."""
    if a_off < 1:
        raise ValueError(f"A_off must be a positive annotation count, got {a_off}")
    return tuple(sorted({max(1, round(r * a_off)) for r in ratios}))


def snapshots(run_dir: Path) -> list[Path]:
    """A run's networks in order of annotations: the copies its config asked for before
    its last iteration, then its final checkpoint."""
    final = load_checkpoint(Path(run_dir) / CHECKPOINT_NAME)
    kept = [i for i in final["train_config"].get("snapshot_at", ()) if i < final["iteration"]]
    return [Path(run_dir) / snapshot_name(i) for i in kept] + [Path(run_dir) / CHECKPOINT_NAME]


def annotation_efficiency(scenario: Any, run_dir: Path, pcnbv_eval: Path, out_dir: Path,
                          fold: int, a_off: int, final_eval: Path | None = None,
                          **options: Any) -> dict:
    """Evaluate every network of SSL-NBV run ``run_dir`` on ``fold`` (``options``: reps,
    seed, workers, dataset of :class:`~sslnbv.evaluation.crossval.EvalConfig`, the ones
    PC-NBV's evaluation ``pcnbv_eval`` used) and test each against PC-NBV there.
    ``final_eval``: an evaluation of the final network already run with those options."""
    ckpts = snapshots(run_dir)
    dirs = [Path(out_dir) / c.stem for c in ckpts]
    n_new = len(ckpts) - (final_eval is not None)
    for ckpt, d in zip(ckpts[:n_new], dirs[:n_new], strict=True):
        evaluate_planner(scenario, "sslnbv", d, checkpoint=ckpt, folds=[fold], **options)
    if final_eval is not None:
        dirs[-1] = Path(final_eval)
    rows = comparison_rows([Path(pcnbv_eval), *dirs], against=0, folds=[fold])
    points = [_point(load_checkpoint(c)["annotations"], a_off, row)
              for c, row in zip(ckpts, rows[1:], strict=True)]
    first = next((p["ratio"] for p in points if not p["significant"]), None)
    return {"fold": fold, "a_off": a_off, "pcnbv": _final(rows[0]["summary"]),
            "points": points, "first_similar": first, "cycles": int(rows[1]["paired"]["n"])}


def _final(summary: dict) -> dict:
    lo, hi = summary["recon_ratio_ci95"][-1]
    return {"final": summary["recon_ratio_mean"][-1], "ci95": [lo, hi]}


def _point(a_ssl: int, a_off: int, row: dict) -> dict:
    paired = row["paired"]
    return {"a_ssl": int(a_ssl), "ratio": a_ssl / a_off, **_final(row["summary"]),
            "d_final": paired["d_final"], "d_final_ci95": paired["d_final_ci95"],
            "p_final": paired["p_final"], "significant": paired["p_final"] <= ALPHA}


def plot_efficiency(result: dict, path: Path, title: str) -> Path:
    """R(final) of SSL-NBV against A_ssl / A_off with its 95 % CI, PC-NBV's as the
    reference band, crosses where p > 0.05, a dashed line at the first of them."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    pts, ref = result["points"], result["pcnbv"]
    x = [p["ratio"] for p in pts]
    fig, ax = plt.subplots(figsize=(6.4, 4.0), dpi=120)
    ax.axhline(ref["final"], color="tab:blue", label=f"PC-NBV (A_off = {result['a_off']})")
    ax.axhspan(*ref["ci95"], color="tab:blue", alpha=0.15)
    ax.plot(x, [p["final"] for p in pts], color="tab:red", marker="o", ms=3, label="SSL-NBV")
    ax.fill_between(x, [p["ci95"][0] for p in pts], [p["ci95"][1] for p in pts],
                    color="tab:red", alpha=0.15)
    similar = [p for p in pts if not p["significant"]]
    ax.plot([p["ratio"] for p in similar], [p["final"] for p in similar], "kx", ms=8,
            label=f"no significant difference (p > {ALPHA})")
    if result["first_similar"] is not None:
        ax.axvline(result["first_similar"], color="k", ls="--")
    ax.set_xlabel("annotations A_ssl / A_off")
    ax.set_ylabel("final reconstruction ratio")
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return Path(path)


def efficiency_markdown(result: dict) -> list[str]:
    """The table of :func:`annotation_efficiency` and where SSL-NBV's training stopped."""
    ref, a_off, last = result["pcnbv"], result["a_off"], result["points"][-1]["a_ssl"]
    lines = [f"Fold {result['fold']}'s test plants, the same {result['cycles']} cycles for "
             f"every network. "
             f"A_off = F x M = {a_off}; PC-NBV R(final) = {ref['final']:.3f} "
             f"(95 % CI {ref['ci95'][0]:.3f}-{ref['ci95'][1]:.3f}).", "",
             "| A_ssl / A_off | A_ssl | SSL-NBV R(final) (95 % CI) | "
             "PC-NBV - SSL-NBV: R(final) (95 % CI), p |", "|---|---|---|---|"]
    for p in result["points"]:
        mark = " **first p > 0.05**" if p["ratio"] == result["first_similar"] else ""
        lines.append(f"| {p['ratio']:.3f} | {p['a_ssl']} | {p['final']:.3f} "
                     f"({p['ci95'][0]:.3f}-{p['ci95'][1]:.3f}) | {p['d_final']:+.3f} ± "
                     f"{p['d_final_ci95']:.3f}, p = {p['p_final']:.2g}{mark} |")
    lines += ["", "p: two-sided paired t-test on each cycle's R(final)."]
    if result["first_similar"] is None:
        lines.append("SSL-NBV differs significantly from PC-NBV at every ratio measured.")
    if last < a_off:
        lines.append(f"SSL-NBV's training stops at A_ssl = {last} (T iterations), "
                     f"A_ssl / A_off = {last / a_off:.3f}: short of A_off (the paper trains "
                     f"on to A_ssl = A_off), so larger ratios are not measured.")
    return lines
