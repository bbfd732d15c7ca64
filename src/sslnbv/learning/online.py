"""Online self-supervised training of SSL-NBV: the seven steps of section 2.1.1.

:func:`train_sslnbv` is the whole algorithm in one loop. Training is split into
reconstruction cycles of n views (section 2.2): every cycle a new random training plant
and pose, a random start view, then n - 1 iterations, each one robot motion that both
reconstructs the plant and yields one weakly supervised training sample.
"""

from __future__ import annotations

import copy
import logging
import time
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np
import torch

from sslnbv.env import CycleState, ReconstructionCycle
from sslnbv.learning.augment import CandidateSymmetry, candidate_symmetry, rotate_batch
from sslnbv.learning.buffer import ReplayBatch, ReplayBuffer
from sslnbv.learning.checkpoint import (
    CHECKPOINT_NAME,
    FORMAT_VERSION,
    config_dict,
    init_network,
    rng_states,
    save_checkpoint,
)
from sslnbv.learning.config import SSLConfig
from sslnbv.learning.exploration import epsilon_greedy, epsilon_schedule
from sslnbv.learning.losses import weak_target
from sslnbv.learning.network import (
    PCNBVNet,
    build_network,
    network_points,
    pick_device,
    predict_ig,
)
from sslnbv.learning.trainer import (
    EnvFactory,
    MetricsLog,
    Progress,
    TrainingRun,
    check_label,
    evaluate_cycles,
    make_optimizer,
    make_rngs,
    optimisation_step,
    restore_training,
    snapshot_name,
)

log = logging.getLogger(__name__)


METRIC_COLUMNS = ("iteration", "cycle", "view", "loss", "epsilon", "ig", "label",
                  "annotations", "recon_ratio", "eval_recon", "faults", "wall_time_s")
"""``faults``: captures of the iteration that raised, returned nothing or NaN / inf points
(:meth:`ReconstructionCycle.capture`); the run goes on."""


def train_sslnbv(
    cfg: SSLConfig,
    env_factory: EnvFactory,
    out_dir: str | Path,
    rng_seed: int,
    init_checkpoint: str | Path | None = None,
    resume: bool = False,
    progress: Progress | None = None,
    device: torch.device | None = None,
    provenance: dict[str, Any] | None = None,
) -> Path:
    """Train SSL-NBV online for ``cfg.iterations`` iterations (section 2.1.1).

    Parameters
    ----------
    cfg : SSLConfig
        Hyperparameters (paper defaults; see :func:`~sslnbv.learning.config.ssl_config`).
    env_factory : callable
        ``env_factory(rng) -> ReconstructionCycle`` of a random training plant and pose.
    out_dir : path
        Receives ``metrics.csv``, ``checkpoint.pt`` and the ``cfg.snapshot_at`` copies.
    rng_seed : int
        Seeds every generator of the run (ignored on resume: the checkpoint's are used).
    init_checkpoint : path, optional
        Start from these weights (fine-tuning, experiments S2 and RW); fresh optimiser,
        buffer and epsilon schedule.
    resume : bool
        Continue the run in ``out_dir`` from its checkpoint; the result equals that of an
        uninterrupted run. ``cfg.iterations`` may be raised to extend a finished run.
    progress : callable, optional
        Called with every metrics row.
    device : torch.device, optional
        Default :func:`pick_device`.

    Returns
    -------
    Path
        The final checkpoint.
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    device = device or pick_device()
    run = _resume(cfg, env_factory, out_dir, device) if resume else start_run(
        cfg, env_factory, rng_seed, init_checkpoint, device)
    if provenance is not None:  # what the network was trained on: scenario, plants, label
        run.provenance = provenance
    metrics = MetricsLog(out_dir / "metrics.csv", METRIC_COLUMNS,
                         keep_until=run.iteration if resume else None)
    net = run.net
    n_views = min(cfg.views_per_cycle, net.n_candidates)
    if n_views < 2:
        raise ValueError(f"a cycle needs at least 2 views (start + 1 planned), got {n_views}")
    symmetry = replay_symmetry(cfg, run.cycle)
    clock = time.perf_counter() - run.wall_time_s
    counted = run.cycle.faults if resume else 0  # capture faults already in a row
    learner = OverlappedLearner(run) if cfg.overlap else None
    actor = learner.actor if learner is not None else net
    try:
        _loop(run, cfg, env_factory, out_dir, metrics, progress, device, symmetry, clock,
              counted, n_views, actor, learner)
    finally:
        if learner is not None:
            learner.close()
    metrics.close()
    path = out_dir / CHECKPOINT_NAME
    if not path.exists():  # resumed a run that was already finished
        save_checkpoint(path, run_payload(run, cfg))
    return path


def _loop(run: OnlineRun, cfg: SSLConfig, env_factory: EnvFactory, out_dir: Path,
          metrics: MetricsLog, progress: Progress | None, device: torch.device,
          symmetry: CandidateSymmetry | None, clock: float, counted: int, n_views: int,
          actor: PCNBVNet, learner: OverlappedLearner | None) -> None:
    """The iterations of :func:`train_sslnbv`; ``learner``: the overlapped update
    (``cfg.overlap``), ``actor`` the network steps 1-2 predict with (``run.net`` itself
    without it)."""
    net, buffer, rngs = run.net, run.buffer, run.rngs
    pending: dict[str, Any] | None = None  # the row whose update is still running
    while run.iteration < cfg.iterations:
        if run.state.step >= n_views:  # cycle done: a new random training plant and pose
            _begin_cycle(run, env_factory)
            counted = 0
        state = run.state
        t = run.iteration + 1 if cfg.epsilon_decay_unit == "iteration" else run.n_cycles
        run.epsilon = epsilon_schedule(t, cfg.eps_ini, cfg.eps_min, cfg.rho)

        # (1) Predict G_hat_t for all M views from (P^a_t, V_t). The points sampled here
        #     are the ones stored in step 5, so the sample is exactly what the net saw.
        #     With organ channels each point carries its segmenter label (input_organs).
        points = network_points(state, net.cfg, rngs["act"])
        view_state = state.view_state  # a copy: step() below sets V_{t+1} in place
        predicted = predict_ig(actor, points, view_state, device)
        # (2) Epsilon-greedy choice of v_{t+1} among the unvisited views (Eq. 1).
        view = epsilon_greedy(predicted, state.visited, run.epsilon, rngs["act"])
        # (3) Move the camera to v_{t+1} and capture P^c_{t+1}; (4) measure its IG
        #     against P^a_t from the robot's own data (cfg.label: Eq. 2's share, or a
        #     count of new points); (6) fuse P^c into P^a_{t+1} and set V_{t+1}. The
        #     cycle does (3), (4) and (6) in one call.
        state = run.cycle.step(view)
        ig, label = state.ig[-1], state.label[-1]
        run.annotations += 1  # one robot motion = one (weak) annotation of A_ssl
        # (5) Store b_t = {P^a_t, V_t, G_t}; G_t is zero but at v_{t+1}, and the mask a
        #     of Eq. 5 marks that single view, so the other M - 1 outputs are not trained.
        #     Ours (cfg.hindsight): the capture also labels v_{t+1} in the samples of this
        #     cycle's earlier states, as measured against their P^a.
        if cfg.hindsight:
            buffer.relabel(view, run.cycle.earlier_labels(view)[:-1])
        target, mask = weak_target(view, label, net.n_candidates)
        if learner is not None and pending is not None:
            # the previous iteration's update ran beside this collection: its row now
            pending["loss"] = learner.wait()
            pending["wall_time_s"] = time.perf_counter() - clock
            finish_iteration(run, cfg, pending, metrics, progress, out_dir,
                             partial(run_payload, run, cfg), lambda: float("nan"))
            pending = None
        buffer.add(points, view_state, target, mask)
        # (7) Once D holds more than N samples: one Adam step on a random batch B_t
        #     with the weak loss L^w (Eqs. 4-5); cfg.updates_per_iteration of them.
        #     With cfg.overlap the batches are drawn here and the updates run on the
        #     learner's thread while the next iteration collects.
        batches = replay_batches(run, cfg, symmetry, device)
        loss = None
        if learner is None:
            loss = train_on(run, batches)
        elif batches is not None:
            learner.submit(batches)

        run.iteration += 1
        run.wall_time_s = time.perf_counter() - clock
        row = {"iteration": run.iteration, "cycle": run.n_cycles, "view": view, "loss": loss,
               "epsilon": run.epsilon, "ig": ig, "label": label,
               "annotations": run.annotations,
               "recon_ratio": state.recon_ratio[-1] if state.recon_ratio else None,
               "eval_recon": None, "faults": run.cycle.faults - counted,
               "wall_time_s": run.wall_time_s}
        counted = run.cycle.faults
        if learner is not None and learner.busy:
            if not needs_network(run.iteration, cfg):
                pending = row  # finished once the update is done, beside the next collection
                continue
            row["loss"] = learner.wait()  # a checkpoint, an evaluation or the end: drain
            run.wall_time_s = row["wall_time_s"] = time.perf_counter() - clock
        finish_iteration(run, cfg, row, metrics, progress, out_dir,
                         partial(run_payload, run, cfg),
                         partial(evaluate_cycles, net, env_factory, cfg.eval_cycles, n_views,
                                 run.val_seed, device))


# -- the pieces the loop uses ---------------------------------------------------------------
def finish_iteration(run: OnlineRun, cfg: SSLConfig, row: dict[str, Any], metrics: MetricsLog,
                     progress: Progress | None, out_dir: Path,
                     payload: Callable[[], dict[str, Any]],
                     validate: Callable[[], float]) -> None:
    """What follows an iteration: every ``cfg.eval_every`` the validation score
    ``validate()`` in ``row``, the metrics row, the checkpoint and the kept copies."""
    if cfg.eval_every and run.iteration % cfg.eval_every == 0:
        row["eval_recon"] = validate()
    metrics.write(row)
    if progress is not None:
        progress(row)
    if run.iteration % cfg.checkpoint_every == 0 or run.iteration == cfg.iterations:
        save_checkpoint(out_dir / CHECKPOINT_NAME, payload())
    if run.iteration in cfg.snapshot_at:  # Figs. 8 / 11: the net at a fixed A_ssl
        save_checkpoint(out_dir / snapshot_name(run.iteration), payload())


def replay_updates(run: TrainingRun, cfg: SSLConfig, symmetry: CandidateSymmetry | None,
                   device: torch.device) -> float | None:
    """Step 7: once D holds more than N samples, ``cfg.updates_per_iteration`` Adam steps
    with L^w (Eqs. 4-5), each on its own random batch B_t; their mean loss (None before)."""
    return train_on(run, replay_batches(run, cfg, symmetry, device))


def replay_batches(run: TrainingRun, cfg: SSLConfig, symmetry: CandidateSymmetry | None,
                   device: torch.device) -> list[ReplayBatch] | None:
    """Step 7's random batches B_t, ``cfg.updates_per_iteration`` of them, once D holds
    more than N samples (None before); copies, so D may change while they train."""
    if len(run.buffer) <= cfg.batch_size:
        return None
    batches = []
    for _ in range(cfg.updates_per_iteration):
        batch = run.buffer.sample(cfg.batch_size, run.rngs["replay"], device)
        if symmetry is not None:  # each sample turned with the world (ours, optional)
            batch = rotate_batch(batch, symmetry, run.rngs["replay"])
        batches.append(batch)
    return batches


def train_on(run: TrainingRun, batches: list[ReplayBatch] | None) -> float | None:
    """One Adam step with L^w on each batch; their mean loss (None without batches)."""
    if batches is None:
        return None
    return float(np.mean([optimisation_step(run.net, run.optimizer, run.scheduler, batch,
                                            weak=True) for batch in batches]))


def needs_network(iteration: int, cfg: SSLConfig) -> bool:
    """Whether what follows ``iteration`` reads the trained network (validation, a
    checkpoint or a kept copy, the end of the run): the overlapped loop waits there."""
    return (bool(cfg.eval_every) and iteration % cfg.eval_every == 0
            or iteration % cfg.checkpoint_every == 0 or iteration >= cfg.iterations
            or iteration in cfg.snapshot_at)


class OverlappedLearner:
    """Step 7 on a worker thread, beside the next iteration's collection (``cfg.overlap``).

    :meth:`submit` starts the updates of iteration t on ``run.net``; :meth:`wait` returns
    their mean loss once done and copies the updated weights (and BatchNorm statistics)
    into :attr:`actor`, the network steps 1-2 predict with. Between the two the actor
    holds the weights before iteration t's updates: the one-step staleness of the
    option. The batches are drawn on the main thread, in the sequential loop's order, and
    the updates are the same ops on the same data, so a run is deterministic for its seed
    and, where the choices do not depend on the network (epsilon = 1), equal to the
    sequential run. Torch and the EdgeConv kernels release the GIL, so the two threads
    share the cores; on two cores one torch thread each is the natural split.
    """

    def __init__(self, run: TrainingRun) -> None:
        self.run = run
        self.actor: PCNBVNet = copy.deepcopy(run.net)
        self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="sslnbv-learner")
        self._future: Future[float | None] | None = None

    @property
    def busy(self) -> bool:
        """Whether updates were submitted and not yet waited for."""
        return self._future is not None

    def submit(self, batches: list[ReplayBatch]) -> None:
        if self._future is not None:
            raise RuntimeError("the previous update was not waited for")
        self._future = self._pool.submit(train_on, self.run, batches)

    def wait(self) -> float | None:
        """The submitted updates' mean loss (None when none were); the actor synced."""
        if self._future is None:
            return None
        future, self._future = self._future, None
        loss = future.result()  # re-raises the learner's error (e.g. a diverged loss)
        with torch.no_grad():
            for mine, theirs in zip(self.actor.state_dict().values(),
                                    self.run.net.state_dict().values(), strict=True):
                mine.copy_(theirs)
        return loss

    def close(self) -> None:
        """Wait for running work and stop the thread."""
        self._pool.shutdown(wait=True)




def replay_symmetry(cfg: SSLConfig, cycle: ReconstructionCycle) -> CandidateSymmetry | None:
    """The candidate set's rotational symmetry where ``cfg.augment_symmetry`` asks for it."""
    if not cfg.augment_symmetry:
        return None
    symmetry = candidate_symmetry(cycle.candidates)
    if symmetry is None:
        raise ValueError("augment_symmetry needs candidates on a full cylinder (S1, S2); "
                         "this candidate set has no rotational symmetry")
    return symmetry










# -- run state: start, resume, checkpoint ---------------------------------------------------


@dataclass
class OnlineRun(TrainingRun):
    """Everything an online run needs to continue exactly where it stopped."""

    cycle: ReconstructionCycle
    state: CycleState
    cycle_seed: int
    iteration: int = 0
    n_cycles: int = 0
    annotations: int = 0
    epsilon: float = 1.0
    wall_time_s: float = 0.0
    provenance: dict[str, Any] = field(default_factory=dict)






def _begin_cycle(run: OnlineRun, env_factory: EnvFactory) -> None:
    run.cycle_seed = int(run.rngs["env"].integers(2**63))
    run.cycle = env_factory(np.random.default_rng(run.cycle_seed))
    run.state = run.cycle.reset(int(run.rngs["env"].integers(run.cycle.n_candidates)))
    run.n_cycles += 1


def start_run(cfg: SSLConfig, env_factory: EnvFactory, rng_seed: int,
              init_checkpoint: str | Path | None, device: torch.device) -> OnlineRun:
    """A new run: network (or ``init_checkpoint``'s), optimiser, empty buffer, generators
    from ``rng_seed`` and the first cycle."""
    rngs, torch_gen, val_seed = make_rngs(rng_seed)
    cycle_seed = int(rngs["env"].integers(2**63))
    cycle = env_factory(np.random.default_rng(cycle_seed))
    check_label(cycle, cfg.label)
    m = cycle.n_candidates
    if init_checkpoint is not None:
        net = init_network(init_checkpoint, cfg.network, device)
        if net.n_candidates != m:
            raise ValueError(f"{init_checkpoint} predicts {net.n_candidates} views, the "
                             f"environment has {m}; fine-tune only on the same view count")
    else:
        net = build_network(cfg.network, m, device, torch_gen)
    optimizer, scheduler = make_optimizer(net, cfg.lr, cfg.weight_decay, cfg.lr_step_updates,
                                          cfg.lr_gamma)
    state = cycle.reset(int(rngs["env"].integers(m)))
    buffer = ReplayBuffer(cfg.buffer_size, net.cfg.n_points, m, net.cfg.in_channels)
    return OnlineRun(net, optimizer, scheduler, buffer, rngs, torch_gen, rng_seed, val_seed,
                     cycle, state, cycle_seed, n_cycles=1, epsilon=cfg.eps_ini)


def _resume(cfg: SSLConfig, env_factory: EnvFactory, out_dir: Path,
            device: torch.device) -> OnlineRun:
    ckpt, net, optimizer, scheduler, buffer, rngs, torch_gen = restore_training(
        out_dir, "sslnbv", cfg, cfg.lr_step_updates, cfg.buffer_size, device)
    extra = ckpt["extra"]
    cycle, state = replay_cycle(env_factory, extra["cycle_seed"], extra["history"],
                                extra["cycle_ig"])
    return OnlineRun(net, optimizer, scheduler, buffer, rngs, torch_gen, extra["rng_seed"],
                     extra["val_seed"], cycle, state, extra["cycle_seed"], ckpt["iteration"],
                     extra["n_cycles"], ckpt["annotations"], ckpt["epsilon"],
                     ckpt["wall_time_s"], provenance=ckpt.get("provenance", {}))








def replay_cycle(env_factory: EnvFactory, cycle_seed: int, history: list[int],
                 expected_ig: list[float]) -> tuple[ReconstructionCycle, CycleState]:
    """Rebuild a cycle in progress: same plant and pose from its seed, same views."""
    cycle = env_factory(np.random.default_rng(cycle_seed))
    state = cycle.reset(history[0])
    for view in history[1:]:
        state = cycle.step(view)
    if not np.allclose(state.ig, expected_ig):
        log.warning("the replayed cycle differs from the checkpoint's (IG %s vs %s): the "
                    "environment is not deterministic, resume is not exact", state.ig,
                    expected_ig)
    return cycle, state


def run_payload(run: OnlineRun, cfg: SSLConfig) -> dict[str, Any]:
    """The checkpoint of an online run (:mod:`~sslnbv.learning.checkpoint`)."""
    return {
        "format": FORMAT_VERSION, "method": "sslnbv", "n_candidates": run.net.n_candidates,
        "network_config": config_dict(run.net.cfg), "train_config": config_dict(cfg),
        "model": run.net.state_dict(), "optimizer": run.optimizer.state_dict(),
        "scheduler": None if run.scheduler is None else run.scheduler.state_dict(),
        "buffer": run.buffer.state_dict(), "rng": rng_states(run.rngs, run.torch_gen),
        "iteration": run.iteration, "epsilon": run.epsilon, "annotations": run.annotations,
        "wall_time_s": run.wall_time_s, "provenance": run.provenance,
        "extra": {"rng_seed": run.rng_seed, "val_seed": run.val_seed,
                  "n_cycles": run.n_cycles, "cycle_seed": run.cycle_seed,
                  "history": list(run.state.history), "cycle_ig": list(run.state.ig)},
    }
