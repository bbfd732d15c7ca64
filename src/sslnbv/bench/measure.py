"""`sslnbv bench`: the speed table, each figure measured here with warm-up and the median
of repeated trials (:mod:`sslnbv.evaluation.timing`), and the network figures held against
this machine's own GEMM rate; :mod:`sslnbv.bench.table` renders it.

Every figure times the library functions the planners and the online loop call, on a real
S1 cycle (plant T6, 0.5 m, three views taken); nothing here re-implements them. Table 1
of the paper gives the two IG-prediction figures; :data:`TARGETS` holds what this machine
must reach. ``--quick`` (a smaller camera, fewer trials and sizes, a smaller training
batch) only checks that everything runs: its capture and training figures are not those
of the table.
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass, replace
from functools import partial
from typing import Any

import numpy as np

from sslnbv.env.factory import CycleFactory
from sslnbv.evaluation.timing import (
    count_flops,
    gemm_gflops,
    machine,
    median_time,
    sync_device,
    time_trials,
)
from sslnbv.geometry.camera import CameraIntrinsics
from sslnbv.spec import Spec, option
from sslnbv.world.scenarios import Placement, Scenario, get_scenario

BENCH_PLANT = "T6"
"""A class-B tomato, 0.5 m tall: the plant every figure is measured on."""
PRESETS = ("paper", "fast", "tiny")
"""Network / training presets of :func:`~sslnbv.learning.config.ssl_config` measured."""
PREDICTION_TRIALS = 21
"""Trials of the forward-pass figures (a few ms each; ``--quick``: ``repeats``)."""
TRAIN_BATCH = 32
"""N of the training-step figure (the paper's batch size)."""
QUICK_BATCH = 2
"""Training batch of ``--quick`` (BatchNorm needs two): a paper-preset step at N = 32
takes seconds on a CPU."""
TRAIN_BUDGET_S = 10.0
"""Seconds of timed training steps per preset (at least :data:`MIN_FLOOR_ROUNDS`, at most
``repeats``); ``--quick`` times one."""
MIN_FLOOR_ROUNDS = 5
"""Fewest timed training steps, each between two GEMM trials (the floor ratio's median)."""
QUICK_THREADS = 1
"""Torch threads of ``--quick`` unless told: on two cores shared with other jobs one
thread is faster and steadier than two (``ig_prediction_pcnbv_by_threads`` says how much)."""
ITERATION_STEPS = ("predict", "choose", "capture", "measure_ig", "store", "fuse", "train")
"""Steps 1-7 of section 2.1.1, in order."""

TARGETS: dict[str, tuple[str, float | None]] = {
    "ig_prediction_pcnbv_s": ("0.03/0.0039 s", 0.015),
    "train_step_paper_s": ("-", 0.8),
    "train_step_fast_s": ("-", 0.08),
    "iteration_fast_s": ("-", 0.15),
    "ig_prediction_voxel_s": ("22/3.19 s", 0.5),
    "capture_s": ("-", 0.1),
    "novelty_s": ("-", 0.02),
    "ig_prediction_shipped_s": ("-", 0.005),
    "ig_prediction_shipped_votes_s": ("-", 0.025),
}
"""Figure -> (the paper's CPU / GPU value, Table 1; seconds this 2-core CPU must stay
under). The network figures are at the run's ``precision``."""
RATIO_TARGETS: dict[str, tuple[str, float]] = {
    "train_step_paper_floor_ratio": (">=", 0.75),
    "train_step_fast_floor_ratio": (">=", 0.60),
    "iteration_over_step": ("<=", 1.15),
}
"""Ratio figure -> (how it must compare, the bound): a step's floor (its FLOPs at the GEMM
rate measured beside it) over its time, and an overlapped `fast` iteration over the `fast`
step. Ratios of figures of one run hold on any machine, loaded or not."""
SHIPPED_NETWORK = "s1-fold1"
"""The shipped network whose decision time the table gives (the `fast` preset)."""
SHIPPED_VOTES = 11
"""Votes of the voted decision figure (``LearnedPlanner(votes=...)``)."""
PAPER_T = 50_000
"""The paper's training iterations T, for the projected wall time of a run."""
PRECISION_PRESETS = ("paper", "fast")
EMULATED_GEMM_N = 256
"""Matrix size of the bf16 GEMM rate where the CPU has no native bf16 (2048 elsewhere)."""
"""Presets whose training step is also timed at the other precision."""


# -- the scene and the geometry figures ------------------------------------------------------
def bench_scene(scenario: Scenario, plant: str = BENCH_PLANT, n_views: int = 3, seed: int = 0):
    """A cycle of ``plant`` with ``n_views`` views taken: a realistic partial reconstruction."""
    factory = CycleFactory(scenario, (plant,))
    cycle = factory.simulate(plant, Placement((0.04, -0.02, 0.0), 40.0),
                             np.random.default_rng(seed))
    cycle.reset(0)
    for v in (16, 27, 8, 20, 4, 31, 12, 24)[: n_views - 1]:
        cycle.step(v)
    return cycle


def next_view(cycle) -> int:
    """The first candidate the cycle has not visited: the view the figures capture."""
    return int(np.flatnonzero(~cycle.state.visited)[0])


def surface_cloud(n_points: int, rng: np.random.Generator) -> np.ndarray:
    """(n, 3) points on a wavy surface patch at about 3 mm spacing, jittered: the density
    of a real plant cloud at any size."""
    uv = rng.random((n_points, 2)) * np.sqrt(n_points) * 0.003
    z = 0.05 * np.sin(uv[:, 0] * 20) * np.cos(uv[:, 1] * 20)
    return np.c_[uv, z] + rng.normal(0, 0.0005, (n_points, 3))


def bench_novelty(n_view: int, n_accumulated: int, repeats: int, delta_m: float = 0.003,
                  seed: int = 0) -> dict:
    """Eq. (2) IG of a view against an accumulated cloud: KD-tree build and query times.

    The cycle keeps P^a's tree between the IG queries of one state (an oracle's 33), so
    the query alone is what one IG costs and the build is paid once per fused view.
    """
    from sslnbv.geometry.metrics import information_gain, search_tree

    rng = np.random.default_rng(seed)
    acc, view = surface_cloud(n_accumulated, rng), surface_cloud(n_view, rng)
    tree = search_tree(acc)  # the tree the cycle builds
    return {"query_s": median_time(lambda: information_gain(view, tree, delta_m), repeats),
            "build_s": median_time(lambda: search_tree(acc), repeats)}


def bench_cycle_steps(cycle, repeats: int) -> dict:
    """Steps 3, 4 and 6 of an iteration on the cycle's state, seconds each.

    ``cycle.step`` does the three in one call; here they are the library calls it makes:
    the capture of the next view (3), its Eq. 2 IG (4) against P^a including the KD-tree
    of P^a (the cycle rebuilds it once per fused view) and the fusion into P^a (6). The
    fusion queries the tree again where ``cycle.step`` shares one query between 4 and 6,
    so the sum overstates the cycle by one query (``novelty_s`` is that query's size).
    The reconstruction ratio R, which the cycle also updates, is evaluation, not a step.
    """
    from sslnbv.geometry.metrics import fuse, information_gain, search_tree

    source, delta = cycle.source, cycle.delta_m
    pose, acc = cycle.candidates[next_view(cycle)], cycle.state.accumulated
    rng = np.random.default_rng(0)
    cloud = source.sensor.capture(source.scene, pose, rng)
    tree = search_tree(acc)
    return {
        "capture": median_time(lambda: source.sensor.capture(source.scene, pose, rng), repeats),
        "measure_ig": median_time(lambda: information_gain(cloud, search_tree(acc), delta),
                                  repeats),
        "fuse": median_time(lambda: fuse(acc, cloud, delta, tree), repeats),
        "points_view": len(cloud), "points_accumulated": len(acc),
    }


# -- Voxel-NBV -------------------------------------------------------------------------------
def voxel_planner(cycle, device: str | None = None):
    """A Voxel-NBV planner with the cycle's views integrated; also the integration time."""
    from sslnbv.planners.voxel import VoxelNBVPlanner

    planner = VoxelNBVPlanner(device=device)
    planner.reset(cycle, np.random.default_rng(0))
    t0 = time.perf_counter()
    planner.integrate(cycle.state)
    return planner, time.perf_counter() - t0


def bench_voxel(cycle, n_candidates: int, repeats: int, device: str | None = None,
                planner=None, warmup: int = 1) -> dict:
    """Voxel-NBV IG of ``n_candidates`` cylinder views (a multiple of 3) on the cycle's map.

    The ``warmup`` untimed calls compile the numba kernel (or load it from numba's
    cache). ``planner``: one from :func:`voxel_planner`, to score several candidate sets
    on the same map without integrating it again.
    """
    from sslnbv.planners.voxel import candidate_gains, candidate_rays

    integrate_s = None
    if planner is None:
        planner, integrate_s = voxel_planner(cycle, device)
    scen = cycle.source.scenario
    if n_candidates % len(scen.heights_m):
        raise ValueError(f"n_candidates must be a multiple of {len(scen.heights_m)}, "
                         f"got {n_candidates}")
    angles = tuple(np.linspace(0.0, 360.0, n_candidates // len(scen.heights_m), endpoint=False))
    views = list(replace(scen, angles_deg=angles).candidates())
    origins, dirs = candidate_rays(views, cycle.camera, planner.config)
    gains: list[np.ndarray] = []

    def score() -> None:
        gains[:] = [candidate_gains(planner.grid, origins, dirs, planner.config,
                                    planner.backend, planner.device)]

    times = time_trials(score, repeats, warmup)
    out = {"seconds": float(np.median(times)), "min_s": float(np.min(times)),
           "n_candidates": n_candidates, "rays_per_view": int(dirs.shape[1]),
           "samples_per_ray": planner.config.samples_per_ray,
           "grid_shape": list(planner.grid.shape), "backend": planner.backend,
           "best_view": int(np.argmax(gains[0]))}
    if integrate_s is not None:
        out["integrate_s"] = integrate_s
    return out


# -- the network: IG prediction, an SSL-NBV iteration, a training step -----------------------
def _filled_buffer(cfg, n_candidates: int, accumulated: np.ndarray, capacity: int,
                   rng: np.random.Generator):
    """A replay buffer of ``capacity`` samples drawn from ``accumulated``, as step 5 stores
    them: points sampled from P^a, a random V and a one-hot weak target."""
    from sslnbv.learning.buffer import ReplayBuffer
    from sslnbv.learning.losses import weak_target
    from sslnbv.learning.network import sample_points

    buffer = ReplayBuffer(capacity, cfg.network.n_points, n_candidates)
    for _ in range(capacity):
        visited = rng.random(n_candidates) < 0.2
        buffer.add(sample_points(accumulated, cfg.network.n_points, rng),
                   visited.astype(np.float32),
                   *weak_target(int(rng.integers(n_candidates)), float(rng.random()),
                                n_candidates))
    return buffer


def gemm_trial(device: Any, n: int, precision: str = "fp32"):
    """A callable that runs one n x n matrix product on ``device`` and returns its rate,
    GFLOP/s: the machine's GEMM rate sampled between the steps it is the floor of."""
    import torch

    dtype = torch.bfloat16 if precision == "bf16" else torch.float32
    gen = torch.Generator(device).manual_seed(0)
    a = torch.randn(n, n, device=device, generator=gen).to(dtype)
    b = torch.randn(n, n, device=device, generator=gen).to(dtype)
    sync = sync_device(device)

    def trial() -> float:
        t0 = time.perf_counter()
        a @ b
        sync()
        return 2 * n**3 / (time.perf_counter() - t0) / 1e9

    trial()  # warm-up
    return trial


def floor_gemm_n(device: Any, quick: bool) -> int:
    """Matrix size of the GEMM trials beside the training steps: 2048 on the CPU (1024
    with ``quick``), 4096 on a GPU."""
    import torch

    return 4096 if torch.device(device).type == "cuda" else 1024 if quick else 2048


def floor_precision(device: Any) -> str:
    """The precision of the best native GEMM rate on ``device`` (the floor's)."""
    import torch

    from sslnbv.learning.network import bf16_is_fast

    return "bf16" if bf16_is_fast(torch.device(device)) else "fp32"


def bench_train_step(net, cfg, buffer, batch_size: int, device: Any, max_repeats: int,
                     quick: bool = False, gemm_n: int | None = None) -> dict:
    """One Adam step of the online loop (step 7) on a batch of ``batch_size``.

    The first step is counted (FLOPs) and is the warm-up; then as many timed steps as fit
    in :data:`TRAIN_BUDGET_S`, at least :data:`MIN_FLOOR_ROUNDS`, at most ``max_repeats``.
    ``quick``: the counted step is the only one and its time is the figure.

    Each timed step sits between two GEMM trials of ``gemm_n`` (:func:`gemm_trial`, at
    :func:`floor_precision`): ``floor_ratio`` is the median over the steps of (the step's
    FLOPs at the mean rate of its two neighbouring trials) / (its time), 1 at the floor,
    so the figure holds when other jobs slow the shared cores; ``gemm_gflops`` the median
    rate. Without ``gemm_n`` neither is measured.
    """
    from sslnbv.learning.trainer import make_optimizer, optimisation_step

    optimizer, scheduler = make_optimizer(net, cfg.lr, cfg.weight_decay, cfg.lr_step_updates,
                                          cfg.lr_gamma)
    rng, sync = np.random.default_rng(0), sync_device(device)

    def step() -> None:
        optimisation_step(net, optimizer, scheduler, buffer.sample(batch_size, rng, device),
                          weak=True)
        sync()

    flops, first_s = count_flops(step)
    out: dict[str, Any] = {"flops": flops, "batch": batch_size}
    if quick:
        repeats = 1
    else:
        repeats = max(MIN_FLOOR_ROUNDS, min(max_repeats,
                                            int(TRAIN_BUDGET_S // max(first_s, 1e-9))))
    gemm = gemm_trial(device, gemm_n, floor_precision(device)) if gemm_n else None
    rates = [gemm()] if gemm else []
    times = []
    for _ in range(repeats):
        if quick:
            times.append(first_s)  # the counted step is the figure
        else:
            t0 = time.perf_counter()
            step()
            times.append(time.perf_counter() - t0)
        if gemm:
            rates.append(gemm())
    out.update(seconds=float(np.median(times)), trials=repeats)
    if gemm:
        ratios = [flops / (0.5 * (rates[i] + rates[i + 1]) * 1e9) / t
                  for i, t in enumerate(times)]
        out.update(floor_ratio=float(np.median(ratios)), gemm_gflops=float(np.median(rates)),
                   floor_ratios=ratios)
    return out


def bench_prediction(net, points: np.ndarray, visited: np.ndarray, device: Any,
                     repeats: int, warmup: int = 1) -> dict:
    """Step 1's forward pass (``predict_ig``: all M views at once): its FLOPs (the counted
    call is a warm-up too), and the median and min of ``repeats`` trials."""
    from sslnbv.learning.network import predict_ig

    def run() -> None:
        predict_ig(net, points, visited, device)

    flops, _ = count_flops(run)
    times = time_trials(run, repeats, warmup)
    return {"median_s": float(np.median(times)), "min_s": float(np.min(times)),
            "flops": flops}


def _threads_check(net, points, visited, repeats: int, measured: dict) -> dict:
    """The paper-preset forward at 1 and 2 torch threads (CPU): on two shared cores the
    OpenMP barrier of the second thread can cost more than it gains. ``measured``: the
    figure at the current thread count, reused."""
    import torch

    current = torch.get_num_threads()
    out = {str(current): {k: measured[k] for k in ("median_s", "min_s")}}
    try:
        for n in sorted({1, min(2, os.cpu_count() or 1)} - {current}):
            torch.set_num_threads(n)
            t = bench_prediction(net, points, visited, "cpu", repeats)
            out[str(n)] = {"median_s": t["median_s"], "min_s": t["min_s"]}
    finally:
        torch.set_num_threads(current)
    return dict(sorted(out.items()))


def _preset_network(preset: str, precision: str, m: int, device: Any):
    """The config and a fresh network of ``preset`` at ``precision``."""
    import torch

    from sslnbv.learning.config import ssl_config
    from sslnbv.learning.network import build_network

    cfg = ssl_config(preset, network={"precision": precision})
    return cfg, build_network(cfg.network, m, torch.device(device),
                              torch.Generator().manual_seed(0))


def _train_figure(preset: str, precision: str, accumulated: np.ndarray, m: int, device: Any,
                  quick: bool, repeats: int) -> dict:
    """:func:`bench_train_step` of a fresh ``preset`` network at ``precision``."""
    import torch

    cfg, net = _preset_network(preset, precision, m, device)
    batch = QUICK_BATCH if quick else TRAIN_BATCH
    buffer = _filled_buffer(cfg, m, accumulated, 2 * batch, np.random.default_rng(0))
    return bench_train_step(net, cfg, buffer, batch, torch.device(device), repeats, quick)


def _learning_preset(preset: str, cycle, quick: bool, repeats: int, gemm: float,
                     device: Any, cycle_steps: dict, precision: str) -> dict:
    """Prediction, the seven steps of one iteration and a training step of ``preset``."""
    import torch

    from sslnbv.learning.exploration import epsilon_greedy
    from sslnbv.learning.losses import weak_target
    from sslnbv.learning.network import predict_ig, sample_points

    dev, m = torch.device(device), cycle.n_candidates
    cfg, net = _preset_network(preset, precision, m, dev)
    state, rng = cycle.state, np.random.default_rng(0)
    acc, view_state = state.accumulated, state.view_state
    points = sample_points(acc, cfg.network.n_points, rng)
    pred = bench_prediction(net, points, state.visited, dev,
                            repeats if quick else PREDICTION_TRIALS, warmup=0 if quick else 1)

    # One iteration, steps 1-7 (section 2.1.1), each by the call the online loop makes.
    predicted = predict_ig(net, points, state.visited, dev)
    view, ig = next_view(cycle), 0.5
    train_batch = QUICK_BATCH if quick else TRAIN_BATCH
    step7_batch = min(cfg.batch_size, train_batch)
    buffer = _filled_buffer(cfg, m, acc, 2 * max(train_batch, step7_batch), rng)
    train = bench_train_step(net, cfg, buffer, train_batch, dev, repeats, quick,
                             gemm_n=floor_gemm_n(dev, quick))
    step7 = train if step7_batch == train_batch else bench_train_step(
        net, cfg, buffer, step7_batch, dev, repeats, quick)
    steps = {  # (1) is sample_points then predict_ig, the latter timed above
        "predict": median_time(lambda: sample_points(acc, cfg.network.n_points, rng),
                               repeats) + pred["median_s"],
        "choose": median_time(lambda: epsilon_greedy(predicted, state.visited, cfg.eps_min,
                                                     rng), repeats),
        "capture": cycle_steps["capture"],
        "measure_ig": cycle_steps["measure_ig"],
        "store": median_time(lambda: buffer.add(points, view_state,
                                                *weak_target(view, ig, m)), repeats),
        "fuse": cycle_steps["fuse"],
        "train": step7["seconds"],
    }
    pred_gflops = pred["flops"] / pred["median_s"] / 1e9
    train_gflops = train["flops"] / train["seconds"] / 1e9
    return {
        "prediction_s": pred["median_s"], "prediction_min_s": pred["min_s"],
        "prediction_gflop": pred["flops"] / 1e9, "prediction_gflops": pred_gflops,
        "prediction_gemm_share": pred_gflops / gemm,
        "iteration_s": float(sum(steps.values())), "iteration_steps": steps,
        "iteration_train_batch": step7_batch,
        "train_step_s": train["seconds"], "train_batch": train_batch,
        "train_trials": train["trials"], "train_gflop": train["flops"] / 1e9,
        "train_gflops": train_gflops, "train_gemm_share": train_gflops / gemm,
        "train_floor_ratio": train["floor_ratio"], "train_floor_gemm_gflops": train["gemm_gflops"],
        "_net": net, "_points": points, "_prediction": pred,
    }


def bench_learning(quick: bool, repeats: int, gemm_gflops: float, device: Any,
                   cycle=None, cycle_steps: dict | None = None,
                   precision: str = "fp32") -> dict:
    """The network figures of every preset on ``device`` at ``precision`` (fp32 / bf16).

    Returns ``ig_prediction_pcnbv_s`` (paper preset, 512 points, batch 1, M = 33) and,
    per preset (a dict each): ``iteration_s`` (steps 1-7), ``iteration_steps``,
    ``train_step_s`` (batch :data:`TRAIN_BATCH`, :data:`QUICK_BATCH` with ``quick``),
    ``prediction_s``, and the achieved GFLOP/s of prediction and training with their share
    of ``gemm_gflops``. On the CPU also the paper forward at 1 and 2 torch threads.
    ``cycle`` defaults to :func:`bench_scene` of S1; ``cycle_steps`` (steps 3, 4, 6,
    device-independent) to :func:`bench_cycle_steps` of it. The paper network comes
    back under ``"paper_net"`` (not JSON: :func:`run_bench` reuses it and drops it).
    ``train_step_s_by_precision`` times the :data:`PRECISION_PRESETS` steps at both
    precisions, the other one only where ``device`` computes it natively (None where bf16
    would be emulated: the same arithmetic ten to a hundred times slower).
    """
    import torch

    from sslnbv.learning.network import bf16_is_fast

    cycle = cycle or bench_scene(get_scenario("s1"))
    cycle_steps = cycle_steps or bench_cycle_steps(cycle, repeats)
    per = {p: _learning_preset(p, cycle, quick, repeats, gemm_gflops, device, cycle_steps,
                               precision) for p in PRESETS}
    other = "fp32" if precision == "bf16" else "bf16"
    native = other == "fp32" or bf16_is_fast(torch.device(device))
    by_precision = {p: {precision: per[p]["train_step_s"],
                        other: _train_figure(p, other, cycle.state.accumulated,
                                             cycle.n_candidates, device, quick,
                                             repeats)["seconds"] if native else None}
                    for p in PRECISION_PRESETS}
    paper = per["paper"]
    out: dict[str, Any] = {
        "ig_prediction_pcnbv_s": paper["prediction_s"],
        "ig_prediction_pcnbv_min_s": paper["prediction_min_s"],
        "ig_prediction_pcnbv_gflops": paper["prediction_gflops"],
        "ig_prediction_pcnbv_gemm_share": paper["prediction_gemm_share"],
        "train_step_paper_s": paper["train_step_s"],
        "train_step_fast_s": per["fast"]["train_step_s"],
        "train_step_paper_floor_ratio": paper["train_floor_ratio"],
        "train_step_fast_floor_ratio": per["fast"]["train_floor_ratio"],
        "iteration_fast_s": per["fast"]["iteration_s"],
        "train_step_s_by_precision": by_precision,
        "projected_T_s": {p: per[p]["iteration_s"] * PAPER_T for p in PRESETS},
        "paper_net": paper["_net"],
    }
    if torch.device(device).type == "cpu":
        out["ig_prediction_pcnbv_by_threads"] = _threads_check(
            paper["_net"], paper["_points"], cycle.state.visited,
            repeats if quick else PREDICTION_TRIALS, paper["_prediction"])
    for key in ("prediction_s", "prediction_gflop", "prediction_gflops",
                "prediction_gemm_share", "iteration_s", "iteration_steps",
                "iteration_train_batch", "train_step_s", "train_batch", "train_trials",
                "train_gflop", "train_gflops", "train_gemm_share", "train_floor_ratio",
                "train_floor_gemm_gflops"):
        out[key] = {p: per[p][key] for p in PRESETS}
    return out


OVERLAP_ITERATIONS = 10
"""Training iterations (after the buffer first holds more than N samples) of the loop
figures; ``--quick``: 3."""


def bench_online_loop(scenario: Scenario, quick: bool, overlap: bool, precision: str = "fp32",
                      seed: int = 0, iterations: int | None = None,
                      device: Any = "cpu") -> dict:
    """Wall time of whole `fast` iterations of the online loop (``train_sslnbv`` on the
    scenario's fold-1 training plants, the bench's threads), with or without
    ``SSLConfig.overlap``: ``iteration_s`` the median time between the metrics rows of
    the iterations that train, the first one left out (warm-up), ``wall_s`` the run's.
    ``iterations``: the run's length (default: N + 2 + :data:`OVERLAP_ITERATIONS`, so that
    that many train). ``--quick``: batch :data:`QUICK_BATCH`, 3 training iterations."""
    import tempfile

    import torch

    from sslnbv.learning.config import ssl_config
    from sslnbv.learning.online import train_sslnbv

    batch = QUICK_BATCH if quick else TRAIN_BATCH
    total = iterations or batch + 2 + (3 if quick else OVERLAP_ITERATIONS)
    cfg = ssl_config("fast", network={"precision": precision}, batch_size=batch,
                     iterations=total, eval_every=0, checkpoint_every=10**9, overlap=overlap)
    times: list[float] = []
    last = [0.0]

    def progress(row: dict) -> None:
        last[0] = row["wall_time_s"]
        if row["loss"] is not None:
            times.append(row["wall_time_s"])

    with tempfile.TemporaryDirectory() as tmp:
        train_sslnbv(cfg, CycleFactory(scenario, scenario.training_plants(1)), tmp, seed,
                     progress=progress, device=torch.device(device))
    diffs = np.diff(times)  # from the first training row on: its own time is left out
    return {"iteration_s": float(np.median(diffs)), "iterations": len(diffs),
            "wall_s": last[0]}


def bench_shipped(cycle, repeats: int, device: Any = "cpu") -> dict:
    """The decision of the shipped network :data:`SHIPPED_NETWORK` on the bench cycle (33
    candidates): ``LearnedPlanner.predict``, i.e. sampling P^a and the forward pass, with
    one vote and with :data:`SHIPPED_VOTES` (one batched forward pass), median seconds."""
    import torch

    from sslnbv.learning.planner import LearnedPlanner

    out = {}
    for key, votes in (("ig_prediction_shipped_s", 1),
                       ("ig_prediction_shipped_votes_s", SHIPPED_VOTES)):
        planner = LearnedPlanner(SHIPPED_NETWORK, device=torch.device(device), votes=votes)
        planner.reset(cycle, np.random.default_rng(0))
        out[key] = median_time(partial(planner.predict, cycle.state), repeats, warmup=2)
    return out


def bench_prediction_with_cloud(n_points_accumulated: int, repeats: int, net=None,
                                device: Any = "cpu", warmup: int = 1) -> float:
    """Step 1 against an accumulated cloud of ``n_points_accumulated`` points: drawing the
    network's points from P^a (``sample_points``) and ``predict_ig``, paper preset
    (``net``: a network to reuse)."""
    import torch

    from sslnbv.learning.config import ssl_config
    from sslnbv.learning.network import build_network, predict_ig, sample_points

    if net is None:
        net = build_network(ssl_config("paper").network, 33, torch.device(device),
                            torch.Generator().manual_seed(0))
    rng = np.random.default_rng(0)
    acc = surface_cloud(n_points_accumulated, rng)
    visited = np.zeros(net.n_candidates, dtype=bool)
    return median_time(lambda: predict_ig(net, sample_points(acc, net.cfg.n_points, rng),
                                          visited, device), repeats, warmup)


def bench_scaling(cycle, quick: bool, repeats: int, planner=None, net=None,
                  voxel_33_s: float | None = None) -> dict:
    """How costs grow: IG prediction and novelty with |P^a|, Voxel-NBV with candidates.

    ``planner`` (from :func:`voxel_planner`, already compiled) and ``net`` (the paper
    network, warm) are reused; so is ``voxel_33_s``, the 33-candidate figure.
    """
    sizes = (10_000, 50_000) if quick else (10_000, 50_000, 200_000)
    cands = (33, 66) if quick else (33, 99, 297)
    out = {
        "novelty_s_by_accumulated": {str(n): bench_novelty(30_000, n, repeats)["query_s"]
                                     for n in sizes},
        "ig_prediction_pcnbv_s_by_accumulated": {
            str(n): bench_prediction_with_cloud(n, repeats, net, warmup=0 if net else 1)
            for n in sizes},
    }
    # Voxel-NBV last: its numba kernels reset torch's thread count (see run_bench).
    warm = planner is not None
    planner = planner or voxel_planner(cycle)[0]
    voxel = {} if voxel_33_s is None else {"33": voxel_33_s}
    for c in cands:
        if str(c) not in voxel:
            voxel[str(c)] = bench_voxel(cycle, c, 1 if quick else 3, planner=planner,
                                        warmup=0 if warm else 1)["seconds"]
    out["voxel_s_by_candidates"] = voxel
    return out


def checks(result: dict) -> dict:
    """Figure -> whether it is under its target (:data:`TARGETS`) or meets its bound
    (:data:`RATIO_TARGETS`); ``None`` where the run does not say (the capture of
    ``--quick`` uses a smaller camera)."""
    out: dict[str, bool | None] = {}
    for key, (_, target) in TARGETS.items():
        if target is None or key not in result:
            continue
        out[key] = None if result["quick"] and key == "capture_s" else result[key] < target
    for key, (how, bound) in RATIO_TARGETS.items():
        if result.get(key) is not None:
            out[key] = result[key] >= bound if how == ">=" else result[key] <= bound
    return out


@dataclass(frozen=True)
class Bench(Spec):
    """How :func:`run_bench` measures (``sslnbv bench``)."""

    quick: bool = False
    """A fast smoke run."""
    threads: int = option(0, low=0)
    """Torch threads (0: torch's default)."""
    precision: str = "auto"
    """fp32, bf16 or auto."""
    device: str | None = option(None, cli=False)
    """Also run the table on this torch device (default: CUDA where available)."""


def run_bench(bench: Bench = Bench()) -> dict:
    """Every figure of the speed table (``quick``: fewer trials, smaller scaling sizes,
    a 320x240 camera, training batch :data:`QUICK_BATCH`, :data:`QUICK_THREADS` threads).

    ``threads``: torch threads for the run (default: torch's own, restored afterwards).
    ``precision``: of the network figures (``auto``: bf16 where the hardware has it).
    Returns one JSON-ready dict (see ``sslnbv bench --json``).
    """
    import torch

    default_threads = torch.get_num_threads()
    quick = bench.quick
    try:
        return _run_bench(quick, bench.device, bench.threads or (
            QUICK_THREADS if quick else default_threads), bench.precision)
    finally:
        torch.set_num_threads(default_threads)


def _run_bench(quick: bool, device: str | None, threads: int, precision: str) -> dict:
    import torch

    from sslnbv.learning.network import bf16_is_fast, resolve_precision

    torch.set_num_threads(threads)
    start = time.perf_counter()
    sections: dict[str, float] = {}
    clock = [start]

    def lap(name: str) -> None:
        now = time.perf_counter()
        sections[name], clock[0] = now - clock[0], now

    repeats = 3 if quick else 7
    s1 = get_scenario("s1")
    if quick:  # a smaller camera keeps --quick fast; its figures are labelled as such
        s1 = replace(s1, camera=CameraIntrinsics(width_px=320, height_px=240))
    cycle = bench_scene(s1)
    lap("scene")
    cpu_precision = resolve_precision(precision, torch.device("cpu"))
    n_gemm = 1024 if quick else 2048
    # emulated bf16 multiplies at well under 1 GFLOP/s: a 2048^2 product would take a minute
    bf16_native = bf16_is_fast(torch.device("cpu"))
    n_bf16 = n_gemm if bf16_native else EMULATED_GEMM_N
    out: dict[str, Any] = {"machine": machine(), "quick": quick, "precision": cpu_precision,
                           "camera": f"{s1.camera.width_px}x{s1.camera.height_px}",
                           "plant": BENCH_PLANT, "repeats": repeats,
                           "gemm_gflops": gemm_gflops(n=n_gemm, repeats=repeats),
                           "gemm_gflops_bf16": gemm_gflops(n=n_bf16, repeats=repeats,
                                                           precision="bf16")}
    steps = bench_cycle_steps(cycle, repeats)
    out["capture_s"] = steps["capture"]
    out["capture_points"] = steps["points_view"]
    nov = bench_novelty(30_000, 100_000, repeats)
    out["novelty_s"], out["novelty_tree_build_s"] = nov["query_s"], nov["build_s"]
    lap("geometry")
    # -- one view over ROS 1 (sslnbv.ros.transport): null, with the reason, without ROS
    from sslnbv.ros.transport import transport_cost_s

    out["ros_transport_s"], ros_reason = transport_cost_s(repeats=10 if quick else 30)
    if out["ros_transport_s"] is None:
        out["ros_transport_reason"] = ros_reason
    lap("ros")
    planner, integrate_s = voxel_planner(cycle)
    vox = bench_voxel(cycle, 33, repeats, planner=planner)
    out["ig_prediction_voxel_s"] = vox.pop("seconds")
    out["voxel"] = {**vox, "integrate_s": integrate_s}
    lap("voxel")
    # numba's OpenMP layer shares torch's libgomp: its parallel kernels (the voxel map)
    # reset torch's thread count, so it is set again before every torch figure.
    torch.set_num_threads(threads)
    gemm = out["gemm_gflops_bf16" if cpu_precision == "bf16" else "gemm_gflops"]
    out.update(bench_learning(quick, repeats, gemm, "cpu", cycle, steps, cpu_precision))
    out["train_gemm_share_by_precision"] = {
        p: {k: out["train_gflops"][p] / out[key] for k, key in
            (("fp32", "gemm_gflops"), ("bf16", "gemm_gflops_bf16"))} for p in PRESETS}
    out["bf16_native"] = bf16_native
    # A step (a prediction) cannot beat its FLOPs' time at the best native GEMM rate:
    # a target below this floor needs other hardware or fewer FLOPs, not faster code.
    best = max(out["gemm_gflops"], out["gemm_gflops_bf16"] if bf16_native else 0.0)
    out["train_step_floor_s"] = {p: out["train_gflop"][p] / best for p in PRESETS}
    out["prediction_floor_s"] = {p: out["prediction_gflop"][p] / best for p in PRESETS}
    net = out.pop("paper_net")
    out.update(bench_shipped(cycle, repeats if quick else PREDICTION_TRIALS))
    lap("learning")
    torch.set_num_threads(threads)
    loops = {mode: bench_online_loop(s1, quick, overlap=mode == "overlap",
                                     precision=cpu_precision)
             for mode in ("sequential", "overlap")}
    step = out["train_step_fast_s"]
    out["iteration_loop_fast_s"] = {m: v["iteration_s"] for m, v in loops.items()}
    out["iteration_over_step"] = loops["overlap"]["iteration_s"] / step
    out["iteration_over_step_sequential"] = loops["sequential"]["iteration_s"] / step
    lap("loop")
    torch.set_num_threads(threads)
    out["scaling"] = bench_scaling(cycle, quick, repeats, planner, net,
                                   out["ig_prediction_voxel_s"])
    lap("scaling")
    if device is None:
        device = "cuda" if torch.cuda.is_available() else None
    if device and device != "cpu":
        torch.set_num_threads(threads)
        gpu_precision = resolve_precision(precision, torch.device(device))
        gemm = gemm_gflops(device, 4096, repeats, gpu_precision)
        out["cuda"] = {"device": device, "gemm_gflops": gemm, "precision": gpu_precision,
                       "ig_prediction_voxel_s": bench_voxel(cycle, 33, repeats, device)["seconds"],
                       **bench_learning(quick, repeats, gemm, device, cycle, steps,
                                        gpu_precision),
                       **bench_shipped(cycle, repeats if quick else PREDICTION_TRIALS, device)}
        del out["cuda"]["paper_net"]
        lap("cuda")
    out["checks"] = checks(out)
    out["bench_s"] = time.perf_counter() - start
    out["sections_s"] = sections
    return out
