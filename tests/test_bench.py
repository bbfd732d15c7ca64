"""`sslnbv bench --quick --json`: the shape of its output (keys, types), never its times."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest
from rich.console import Console

from sslnbv.bench.measure import ITERATION_STEPS, PRESETS, RATIO_TARGETS, TARGETS
from sslnbv.bench.table import STEP_LABELS, render_bench
from sslnbv.evaluation.timing import median_time

pytestmark = pytest.mark.slow  # the whole quick bench in its own process: make check skips it

SECONDS = ("ig_prediction_pcnbv_s", "ig_prediction_voxel_s", "capture_s", "novelty_s",
           "gemm_gflops", "gemm_gflops_bf16", "train_step_paper_s", "train_step_fast_s",
           "iteration_fast_s", "ig_prediction_shipped_s", "ig_prediction_shipped_votes_s",
           "train_step_paper_floor_ratio", "train_step_fast_floor_ratio", "iteration_over_step",
           "iteration_over_step_sequential")
PER_PRESET = ("iteration_s", "train_step_s", "prediction_s", "train_gflops",
              "train_gemm_share", "prediction_gflops", "prediction_gemm_share",
              "train_floor_ratio", "train_floor_gemm_gflops")


@pytest.fixture(scope="module")
def quick():
    """One quick run through the command line, in its own process as a user runs it."""
    done = subprocess.run([sys.executable, "-m", "sslnbv", "bench", "--quick", "--json"],
                          capture_output=True, text=True, timeout=900)  # generous: a busy machine
    assert done.returncode == 0, done.stderr[-2000:]
    lines = done.stdout.strip().splitlines()
    assert len(lines) == 1, "--json prints one JSON object and nothing else on stdout"
    return json.loads(lines[0])


def _positive_float(x) -> bool:
    return isinstance(x, float) and x > 0


def test_quick_json_has_every_figure(quick):
    assert quick["quick"] is True and quick["camera"] == "320x240"
    for key in SECONDS:
        assert _positive_float(quick[key]), key
    for key in PER_PRESET:
        assert set(quick[key]) == set(PRESETS), key
        assert all(_positive_float(v) for v in quick[key].values()), key
    for p in PRESETS:
        steps = quick["iteration_steps"][p]
        assert list(steps) == list(ITERATION_STEPS)
        assert all(isinstance(v, float) and v >= 0 for v in steps.values())
        assert quick["iteration_s"][p] == pytest.approx(sum(steps.values()))
        assert isinstance(quick["train_batch"][p], int)
    assert {"cpu", "cores", "torch", "torch_threads"} <= set(quick["machine"])
    assert all(_positive_float(t["median_s"])
               for t in quick["ig_prediction_pcnbv_by_threads"].values())
    assert "1" in quick["ig_prediction_pcnbv_by_threads"]
    assert quick["precision"] in ("fp32", "bf16")
    assert quick["train_step_fast_s"] == quick["train_step_s"]["fast"]
    assert isinstance(quick["bf16_native"], bool)
    for p in ("paper", "fast"):
        by = quick["train_step_s_by_precision"][p]
        assert set(by) == {"fp32", "bf16"} and _positive_float(by["fp32"])
        # bf16 is timed where the CPU computes it natively, never emulated
        assert _positive_float(by["bf16"]) if quick["bf16_native"] else by["bf16"] is None
        assert by[quick["precision"]] == quick["train_step_s"][p]
    best = max(quick["gemm_gflops"], quick["gemm_gflops_bf16"] * quick["bf16_native"])
    for p in PRESETS:
        assert quick["projected_T_s"][p] == pytest.approx(50_000 * quick["iteration_s"][p])
        assert set(quick["train_gemm_share_by_precision"][p]) == {"fp32", "bf16"}
        for kind in ("train_step", "prediction"):
            gflop = quick["train_gflop" if kind == "train_step" else "prediction_gflop"][p]
            assert quick[f"{kind}_floor_s"][p] == pytest.approx(gflop / best)


def test_quick_json_checks_and_scaling(quick):
    assert set(quick["checks"]) == set(TARGETS) | set(RATIO_TARGETS)
    assert quick["train_step_fast_floor_ratio"] == quick["train_floor_ratio"]["fast"]
    assert set(quick["iteration_loop_fast_s"]) == {"sequential", "overlap"}
    assert quick["iteration_over_step"] == pytest.approx(
        quick["iteration_loop_fast_s"]["overlap"] / quick["train_step_fast_s"])
    assert quick["checks"]["capture_s"] is None  # the quick camera is not the table's
    assert all(isinstance(v, bool) for k, v in quick["checks"].items() if k != "capture_s")
    sc = quick["scaling"]
    for key in ("novelty_s_by_accumulated", "ig_prediction_pcnbv_s_by_accumulated",
                "voxel_s_by_candidates"):
        assert len(sc[key]) >= 2, key
        assert all(k.isdigit() and _positive_float(v) for k, v in sc[key].items()), key
    assert list(sc["novelty_s_by_accumulated"]) == list(
        sc["ig_prediction_pcnbv_s_by_accumulated"])
    assert "33" in sc["voxel_s_by_candidates"]
    assert quick["voxel"]["backend"] in ("numba", "torch")
    assert "cuda" not in quick or _positive_float(quick["cuda"]["ig_prediction_pcnbv_s"])


def test_render_bench_shows_every_figure_and_verdict(quick):
    console = Console(record=True, width=160)
    for part in render_bench(quick):
        console.print(part)
    text = console.export_text()
    for word in ("PC-NBV IG", "Voxel-NBV IG", "capture", "Eq. 2", "GEMM", "quick",
                 "s1-fold1 decision", "floor / time", "overlapped",
                 *PRESETS, *STEP_LABELS):
        assert word in text, word
    assert "PASS" in text or "FAIL" in text


def test_render_bench_adds_a_gpu_column(quick):
    """Where a GPU ran, its figures sit beside the CPU's (faked here from the CPU run)."""
    keys = ("gemm_gflops", "ig_prediction_pcnbv_s", "ig_prediction_voxel_s", "iteration_s",
            "train_step_s")
    result = {**quick, "cuda": {k: quick[k] for k in keys}}
    console = Console(record=True, width=200)
    for part in render_bench(result):
        console.print(part)
    assert "GPU" in console.export_text()


def test_median_time_counts_only_timed_calls():
    calls = []
    assert median_time(lambda: calls.append(1), repeats=3, warmup=2) >= 0
    assert len(calls) == 5
