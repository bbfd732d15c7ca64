"""Several robots, one learner: the k-actor mode of online SSL-NBV (``train --actors K``).

The Ape-X pattern (Horgan et al., "Distributed prioritized experience replay", ICLR 2018)
on the loop of :func:`~sslnbv.learning.online.train_sslnbv`: k experience actors, each a
robot with its own simulated plant, generators and copy of the network, do steps 1-4 and
6 (predict, choose, move and capture, label, fuse); one learner does steps 5 and 7 (store
in the one replay buffer, train). Work goes in rounds: every actor makes one robot motion,
then the learner stores the k samples in actor order, each followed by its Adam step, and
every ``sync_every`` rounds sends the actors its weights. Between refreshes the actors'
next motions run while the learner trains.

Each sample records its *staleness*: the learner's Adam steps between the weights it was
chosen with and the moment it is stored. With k = 1 and a refresh every round the run is
the sequential loop's, sample for sample (the actor's generators are the sequential
run's), and its network equals the sequential one's.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from functools import partial
from pathlib import Path
from typing import Any, Protocol

import numpy as np
import torch

from sslnbv.env import ReconstructionCycle
from sslnbv.learning.checkpoint import CHECKPOINT_NAME
from sslnbv.learning.config import ActorConfig, NetworkConfig, SSLConfig
from sslnbv.learning.exploration import epsilon_greedy, epsilon_schedule
from sslnbv.learning.losses import weak_target
from sslnbv.learning.network import PCNBVNet, network_points, pick_device, predict_ig
from sslnbv.learning.online import (
    METRIC_COLUMNS,
    OnlineRun,
    finish_iteration,
    replay_symmetry,
    replay_updates,
    run_payload,
    start_run,
)
from sslnbv.learning.trainer import (
    EnvFactory,
    MetricsLog,
    Progress,
    check_label,
    evaluate_cycles,
    make_rngs,
)

ACTOR_COLUMNS = (*METRIC_COLUMNS, "actor", "staleness")
"""``metrics.csv`` of the k-actor mode: the sequential columns, the actor that chose the
sample and the staleness of the weights it was chosen with (in Adam steps)."""


@dataclass(frozen=True)
class Step:
    """One robot motion of an actor: the sample it makes and what the metrics show."""

    actor: int
    points: np.ndarray
    """(n_points, 3): the points of P^a_t the network saw."""
    view_state: np.ndarray
    """(M,): V_t."""
    view: int
    ig: float
    label: float
    recon_ratio: float | None
    epsilon: float
    cycle: int
    """The actor's cycles so far."""
    faults: int
    """Capture faults of this motion."""
    version: int
    """The learner's Adam steps when the weights the view was chosen with were sent."""
    earlier: tuple[float, ...] = ()
    """Hindsight labels of the view in the cycle's earlier samples (``cfg.hindsight``)."""


def actor_seed(seed: int, index: int) -> int:
    """Seed of actor ``index``'s generators: the run's own for actor 0 (so that k = 1 is
    the sequential run), an independent stream for the others."""
    if index == 0:
        return seed
    return int(np.random.SeedSequence([seed, index]).generate_state(1, np.uint64)[0])


class ExperienceActor:
    """One robot: its cycles of random training plants, its generators, its network copy.

    Parameters
    ----------
    cfg : SSLConfig
    env_factory : callable
        ``env_factory(rng) -> ReconstructionCycle``, as for the sequential loop.
    seed : int
        The run's seed (see :func:`actor_seed`).
    index : int
        This actor's number, 0..k-1.
    network : NetworkConfig
    n_candidates : int
        M.
    """

    def __init__(self, cfg: SSLConfig, env_factory: EnvFactory, seed: int, index: int,
                 network: NetworkConfig, n_candidates: int) -> None:
        self.cfg, self.env_factory, self.index = cfg, env_factory, index
        self.rngs = make_rngs(actor_seed(seed, index))[0]
        self.net = PCNBVNet(network, n_candidates)
        self.version = 0
        self.n_views = min(cfg.views_per_cycle, n_candidates)
        self.n_cycles, self.counted = 0, 0
        self.cycle = self._begin_cycle()
        check_label(self.cycle, cfg.label)

    def _begin_cycle(self) -> ReconstructionCycle:
        """A new random training plant and pose, and its start view (as the loop does)."""
        cycle = self.env_factory(np.random.default_rng(int(self.rngs["env"].integers(2**63))))
        self.state = cycle.reset(int(self.rngs["env"].integers(cycle.n_candidates)))
        self.n_cycles, self.counted = self.n_cycles + 1, 0
        return cycle

    def set_weights(self, weights: dict[str, torch.Tensor], version: int) -> None:
        """Take the learner's weights, sent after its ``version``-th Adam step."""
        self.net.load_state_dict(weights)
        self.version = version

    def act(self, iteration: int) -> Step:
        """Steps 1-4 and 6 of iteration ``iteration`` (1-based, over all actors)."""
        if self.state.step >= self.n_views:
            self.cycle = self._begin_cycle()
        cfg, state = self.cfg, self.state
        t = iteration if cfg.epsilon_decay_unit == "iteration" else self.n_cycles
        epsilon = epsilon_schedule(t, cfg.eps_ini, cfg.eps_min, cfg.rho)
        points = network_points(state, self.net.cfg, self.rngs["act"])
        view_state = state.view_state
        predicted = predict_ig(self.net, points, view_state, torch.device("cpu"))
        view = epsilon_greedy(predicted, state.visited, epsilon, self.rngs["act"])
        self.state = self.cycle.step(view)
        earlier = tuple(self.cycle.earlier_labels(view)[:-1]) if cfg.hindsight else ()
        faults, self.counted = self.cycle.faults - self.counted, self.cycle.faults
        return Step(self.index, points, view_state, view, self.state.ig[-1],
                    self.state.label[-1],
                    self.state.recon_ratio[-1] if self.state.recon_ratio else None,
                    epsilon, self.n_cycles, faults, self.version, earlier)


class ActorPool(Protocol):
    """k actors: weights in, one motion of each of the first n out."""

    def set_weights(self, weights: dict[str, torch.Tensor], version: int) -> None: ...

    def submit(self, iterations: list[int]) -> None:
        """Start one motion of actors 0..n-1, for these iteration numbers."""
        ...

    def collect(self) -> list[Step]:
        """The motions :meth:`submit` started, in actor order."""
        ...


class LocalActors:
    """The actors in this process, taking turns (no parallelism: for tests and checks)."""

    def __init__(self, actors: list[ExperienceActor]) -> None:
        self.actors, self.pending = actors, [0]

    def set_weights(self, weights: dict[str, torch.Tensor], version: int) -> None:
        for actor in self.actors:
            actor.set_weights(weights, version)

    def submit(self, iterations: list[int]) -> None:
        self.pending = iterations

    def collect(self) -> list[Step]:
        return [a.act(i) for a, i in zip(self.actors, self.pending, strict=False)]


class RayActors:
    """One Ray actor (a process, on any node of the cluster) per robot."""

    def __init__(self, address: str | None, k: int, cfg: SSLConfig, env_factory: EnvFactory,
                 seed: int, net: PCNBVNet) -> None:
        from sslnbv.ray_support import init_ray

        self.ray = init_ray(address)
        remote = self.ray.remote(num_cpus=1)(ExperienceActor)  # Ray: OMP_NUM_THREADS=1
        self.handles = [remote.remote(cfg, env_factory, seed, j, net.cfg, net.n_candidates)
                        for j in range(k)]
        self.pending: list[Any] = []

    def set_weights(self, weights: dict[str, torch.Tensor], version: int) -> None:
        ref = self.ray.put(weights)  # one copy in the object store for all actors
        for h in self.handles:
            h.set_weights.remote(ref, version)  # ordered before the actor's next act

    def submit(self, iterations: list[int]) -> None:
        self.pending = [h.act.remote(i) for h, i in zip(self.handles, iterations,
                                                         strict=False)]

    def collect(self) -> list[Step]:
        return self.ray.get(self.pending)


def make_actors(actors: ActorConfig, cfg: SSLConfig, env_factory: EnvFactory, seed: int,
                net: PCNBVNet) -> ActorPool:
    """The actor pool of ``actors.execution.backend``."""
    if actors.execution.backend == "ray":
        return RayActors(actors.execution.ray_address, actors.actors, cfg, env_factory, seed, net)
    return LocalActors([ExperienceActor(cfg, env_factory, seed, j, net.cfg, net.n_candidates)
                        for j in range(actors.actors)])


def train_actors(cfg: SSLConfig, actors: ActorConfig, env_factory: EnvFactory,
                 out_dir: str | Path, rng_seed: int, init_checkpoint: str | Path | None = None,
                 resume: bool = False, progress: Progress | None = None,
                 device: torch.device | None = None,
                 provenance: dict[str, Any] | None = None) -> Path:
    """Train SSL-NBV online for ``cfg.iterations`` motions of k actors (module docstring).

    Parameters as :func:`~sslnbv.learning.online.train_sslnbv`'s, and ``actors``.
    ``resume`` is refused: the actors' cycles in progress are not checkpointed.
    """
    _check(cfg, actors, resume)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    device = device or pick_device()
    run = start_run(cfg, env_factory, rng_seed, init_checkpoint, device)
    run.provenance = provenance or {}
    pool = make_actors(actors, cfg, env_factory, rng_seed, run.net)
    metrics = MetricsLog(out_dir / "metrics.csv", ACTOR_COLUMNS, keep_until=None)
    learner = _Learner(run, cfg, actors, env_factory, out_dir, device, metrics, progress)
    pool.set_weights(learner.weights(), 0)
    pool.submit(learner.next_iterations(0))
    rounds = 0
    while run.iteration < cfg.iterations:
        steps = pool.collect()
        rounds += 1
        after = learner.next_iterations(len(steps))
        refresh = rounds % actors.sync_every == 0
        if after and not refresh:  # the actors' weights stay: they go on at once
            pool.submit(after)
        for step in steps:
            learner.learn(step)
        if after and refresh:
            pool.set_weights(learner.weights(), learner.updates)
            pool.submit(after)
    metrics.close()
    return out_dir / CHECKPOINT_NAME


def _check(cfg: SSLConfig, actors: ActorConfig, resume: bool) -> None:
    if actors.actors < 1:
        raise ValueError(f"ActorConfig.actors must be at least 1 to train with actors, got "
                         f"{actors.actors}")
    if resume:
        raise ValueError("resume is not available with actors: the actors' cycles in "
                         "progress are not in the checkpoint; start a new run")
    if cfg.hindsight and actors.actors > 1:
        raise ValueError("hindsight labels need one actor: with k > 1 the cycles' samples "
                         "interleave in the buffer")


class _Learner:
    """Steps 5 and 7 of the loop for the samples of every actor, and the bookkeeping."""

    def __init__(self, run: OnlineRun, cfg: SSLConfig, actors: ActorConfig,
                 env_factory: EnvFactory, out_dir: Path, device: torch.device,
                 metrics: MetricsLog, progress: Progress | None) -> None:
        self.run, self.cfg, self.k, self.device = run, cfg, actors.actors, device
        self.symmetry = replay_symmetry(cfg, run.cycle)
        n_views = min(cfg.views_per_cycle, run.net.n_candidates)
        self.validate = partial(evaluate_cycles, run.net, env_factory, cfg.eval_cycles,
                                n_views, run.val_seed, device)
        self.out_dir, self.metrics, self.progress = out_dir, metrics, progress
        self.updates, self.clock = 0, time.perf_counter()
        self.extra = {"actors": actors.actors, "sync_every": actors.sync_every}

    def weights(self) -> dict[str, torch.Tensor]:
        """The network's weights (and BatchNorm statistics) on the CPU, for the actors."""
        return {k: v.detach().to("cpu", copy=True) for k, v in
                self.run.net.state_dict().items()}

    def next_iterations(self, in_flight: int) -> list[int]:
        """Iteration numbers of the next round (fewer than k at the end of the run)."""
        first = self.run.iteration + in_flight + 1
        return list(range(first, min(first + self.k, self.cfg.iterations + 1)))

    def learn(self, step: Step) -> None:
        """(5) store the actor's sample, (7) one Adam step once D holds more than N."""
        run, cfg = self.run, self.cfg
        if cfg.hindsight:
            run.buffer.relabel(step.view, list(step.earlier))
        target, mask = weak_target(step.view, step.label, run.net.n_candidates)
        run.buffer.add(step.points, step.view_state, target, mask)
        staleness = self.updates - step.version
        loss = replay_updates(run, cfg, self.symmetry, self.device)
        if loss is not None:
            self.updates += cfg.updates_per_iteration
        run.iteration += 1
        run.annotations += 1  # one robot motion, whichever robot made it
        run.epsilon, run.n_cycles = step.epsilon, step.cycle
        run.wall_time_s = time.perf_counter() - self.clock
        row = {"iteration": run.iteration, "cycle": step.cycle, "view": step.view,
               "loss": loss, "epsilon": step.epsilon, "ig": step.ig, "label": step.label,
               "annotations": run.annotations, "recon_ratio": step.recon_ratio,
               "eval_recon": None, "faults": step.faults, "wall_time_s": run.wall_time_s,
               "actor": step.actor, "staleness": staleness}
        finish_iteration(run, cfg, row, self.metrics, self.progress, self.out_dir,
                         self.payload, self.validate)

    def payload(self) -> dict[str, Any]:
        """The sequential checkpoint's contents; ``extra`` says it is a k-actor run."""
        payload = run_payload(self.run, self.cfg)
        payload["extra"].update(self.extra)
        return payload
