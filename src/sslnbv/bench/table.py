"""The speed table of ``sslnbv bench`` as Rich renderables, from the JSON-ready result of
:func:`sslnbv.bench.measure.run_bench` (what is measured lives there)."""

from __future__ import annotations

from sslnbv.bench.measure import (
    ITERATION_STEPS,
    PAPER_T,
    PRESETS,
    QUICK_BATCH,
    RATIO_TARGETS,
    SHIPPED_NETWORK,
    SHIPPED_VOTES,
    TARGETS,
)


def machine_line(info: dict) -> str:
    """One line saying what ran the benchmark."""
    text = (f"{info['cpu']}, {info['cores']} cores, torch {info['torch']} "
            f"({info['torch_threads']} threads), Python {info['python']}")
    if "load_avg_1min" in info:
        text += f", load {info['load_avg_1min']}"
    return text + (f", GPU {info['gpu']}" if "gpu" in info else "")



STEP_LABELS = ("predict", "choose", "capture", "IG", "store", "fuse", "train")
"""Short column names of :data:`ITERATION_STEPS`."""


def _ms(x: float | None) -> str:
    """Seconds as milliseconds, three significant digits (the tables' unit)."""
    if x is None:
        return "-"
    ms = x * 1e3
    return f"{ms:.0f}" if ms >= 100 else f"{ms:.3g}" if ms >= 0.1 else "<0.1"


def _verdict(ok: bool | None) -> str:
    return {True: "[green]PASS[/]", False: "[red]FAIL[/]", None: "-"}[ok]


def _gpu(cuda: dict | None, key: str, preset: str | None = None) -> list[str]:
    """The GPU column's cell, or no cell when no GPU ran."""
    if cuda is None:
        return []
    value = cuda.get(key)
    return [_ms(value[preset] if isinstance(value, dict) and preset else value)]


def render_bench(result: dict) -> list:
    """Rich renderables of a :func:`run_bench` result: the speed table (with the paper's
    figure, the target and whether it holds, and each network figure's GFLOP/s and share
    of GEMM), the seven steps of one iteration per preset, and how costs grow."""
    from rich import box
    from rich.table import Table
    from rich.text import Text

    cuda = result.get("cuda")
    quick = ("\n--quick: 320x240 camera, fewer trials, training batch "
             f"{QUICK_BATCH}: not the table's figures") if result["quick"] else ""
    head = Text(f"{machine_line(result['machine'])}\nnetwork figures in "
                f"{result['precision']}; GEMM fp32 {result['gemm_gflops']:.0f} / bf16 "
                f"{result['gemm_gflops_bf16']:.0f} GFLOP/s CPU"
                + (f", {cuda['gemm_gflops']:.0f} GFLOP/s GPU" if cuda else "")
                + f"; bench took {result['bench_s']:.0f} s{quick}")
    table = Table(title="Speed, 33 candidates: median of trials after warm-up",
                  box=box.SIMPLE, caption="GFLOP/s: achieved (share of the GEMM rate). "
                  "Paper: Table 1, CPU/GPU. Iteration: steps 1-7 of section 2.1.1.")
    for col in ("figure", "CPU ms", *(["GPU ms"] if cuda else []), "GFLOP/s", "paper s",
                "target", "holds"):
        table.add_column(col)
    ok, gpu_cols = result["checks"], [""] if cuda else []

    def row(name: str, key: str, rate: str = "", preset: str | None = None) -> None:
        paper, target = TARGETS.get(key, ("-", None))
        value = result[key] if preset is None else result[key][preset]
        table.add_row(name, _ms(value), *_gpu(cuda, key, preset), rate, paper,
                      f"< {_ms(target)}" if target else "report", _verdict(ok.get(key)))

    row("PC-NBV IG, paper net", "ig_prediction_pcnbv_s",
        f"{result['ig_prediction_pcnbv_gflops']:.1f} "
        f"({result['ig_prediction_pcnbv_gemm_share']:.0%})")
    floor = result.get("prediction_floor_s", {})  # older bench.json files lack it
    table.add_row("  its FLOPs at the GEMM rate", _ms(floor.get("paper")),
                  *gpu_cols, "", "", "", "")
    for n, t in result.get("ig_prediction_pcnbv_by_threads", {}).items():
        table.add_row(f"  at {n} torch thread{'s' * (n != '1')}", _ms(t["median_s"]),
                      *gpu_cols, "", "", "", "")
    row("train N=32, paper", "train_step_paper_s")
    row("train N=32, fast", "train_step_fast_s")
    row("iteration, fast", "iteration_fast_s")
    if "ig_prediction_shipped_s" in result:  # older bench.json files lack them
        row(f"{SHIPPED_NETWORK} decision", "ig_prediction_shipped_s")
        row(f"{SHIPPED_NETWORK} decision, {SHIPPED_VOTES} votes",
            "ig_prediction_shipped_votes_s")
    row("Voxel-NBV IG, 3 mm", "ig_prediction_voxel_s")
    row(f"capture {result['camera']}", "capture_s")
    row("Eq. 2 IG 30k vs 100k", "novelty_s")
    for p in PRESETS:
        row(f"iteration, {p}", "iteration_s", preset=p)
    for p in PRESETS:
        row(f"train N={result['train_batch'][p]}, {p}", "train_step_s",
            f"{result['train_gflops'][p]:.1f} ({result['train_gemm_share'][p]:.0%})", p)

    steps = Table(title="One SSL-NBV iteration, steps 1-7, ms (CPU)", box=box.SIMPLE)
    steps.add_column("preset")
    for name in STEP_LABELS:
        steps.add_column(name)
    steps.add_column("total")
    for p in PRESETS:
        split = result["iteration_steps"][p]
        steps.add_row(p, *(_ms(split[s]) for s in ITERATION_STEPS), _ms(result["iteration_s"][p]))

    sc = result["scaling"]
    growth = Table(title="How costs grow, ms (CPU)", box=box.SIMPLE)
    for col in ("|P^a| points", "Eq. 2 IG query", "PC-NBV IG (sample + forward)"):
        growth.add_column(col)
    for n, t in sc["novelty_s_by_accumulated"].items():
        growth.add_row(f"{int(n):,}", _ms(t), _ms(sc["ig_prediction_pcnbv_s_by_accumulated"][n]))
    voxel = Table(title="Voxel-NBV IG against candidates, ms (CPU)", box=box.SIMPLE)
    voxel.add_column("candidates")
    voxel.add_column("ms")
    for c, t in sc["voxel_s_by_candidates"].items():
        voxel.add_row(c, _ms(t))
    precision = Table(title=f"Training step by precision, and T = {PAPER_T:,} iterations",
                      box=box.SIMPLE)
    for col in ("preset", "fp32 ms", "bf16 ms", "GFLOP/step", "GEMM floor ms",
                "of fp32 / bf16 GEMM", "T iterations, h"):
        precision.add_column(col)
    native = result.get("bf16_native", True)
    if not native:
        precision.caption = "bf16 ms: not timed, this CPU has no native bf16 (emulated)"
    for p in PRESETS:
        by = result["train_step_s_by_precision"].get(p, {})
        share = result["train_gemm_share_by_precision"][p]
        precision.add_row(p, _ms(by.get("fp32")), _ms(by.get("bf16")),
                          f"{result['train_gflop'][p]:.1f}",
                          _ms(result.get("train_step_floor_s", {}).get(p)),
                          f"{share['fp32']:.0%} / "
                          + (f"{share['bf16']:.0%}" if native else "-"),
                          f"{result['projected_T_s'][p] / 3600:.1f}")
    ratios = Table(title="Ratios of figures of this run (hold on any machine)", box=box.SIMPLE,
                   caption="floor ratio: the step's FLOPs at the GEMM rate measured between "
                   "the steps / its time (median); loop: a whole `fast` iteration / the "
                   "`fast` step")
    for col in ("figure", "value", "target", "holds"):
        ratios.add_column(col)
    labels = {"train_step_paper_floor_ratio": "paper step, floor / time",
              "train_step_fast_floor_ratio": "fast step, floor / time",
              "iteration_over_step": "fast iteration / step, overlapped"}
    for key, (how, bound) in RATIO_TARGETS.items():
        if result.get(key) is not None:
            ratios.add_row(labels.get(key, key), f"{result[key]:.2f}", f"{how} {bound:g}",
                           _verdict(ok.get(key)))
    if result.get("iteration_over_step_sequential") is not None:
        ratios.add_row("fast iteration / step, sequential",
                       f"{result['iteration_over_step_sequential']:.2f}", "report", "-")
    return [head, table, ratios, precision, steps, growth, voxel]
