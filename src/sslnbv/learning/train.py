"""Entry point of ``sslnbv train``: a fold's training plants, a config, one trainer."""

from __future__ import annotations

import dataclasses
import logging
import math
import time
import uuid
from collections.abc import Callable, Sequence
from functools import partial
from pathlib import Path
from typing import Any, TypeVar

from sslnbv.env.factory import CycleFactory
from sslnbv.files import RunDirectory, git_commit
from sslnbv.learning.actors import ActorConfig, train_actors
from sslnbv.learning.checkpoint import (
    CHECKPOINT_NAME,
    checkpoint_meta,
    load_checkpoint,
    resolve_checkpoint,
)
from sslnbv.learning.config import (
    OfflineConfig,
    SSLConfig,
    TrainSpec,
    apply_overrides,
    offline_config,
    parse_settings,
    ssl_config,
)
from sslnbv.learning.network import bf16_is_fast, pick_device
from sslnbv.learning.offline import train_pcnbv
from sslnbv.learning.online import train_sslnbv
from sslnbv.progress import progress_bar
from sslnbv.world.dataset import read_dataset_meta
from sslnbv.world.plants import plant_label
from sslnbv.world.scenarios import Scenario

log = logging.getLogger(__name__)
C = TypeVar("C", SSLConfig, OfflineConfig)

RUN_FILES = (CHECKPOINT_NAME, "metrics.csv")
"""What a run directory holds."""
RUN_OUTPUTS = (*RUN_FILES, "checkpoint-*.pt")
"""Every file a run writes, its snapshots included: what ``overwrite`` replaces."""


def train_method(o: TrainSpec, scenario: Scenario, out_dir: Path,
                 actors: ActorConfig | None = None) -> dict:
    """Train the run ``o`` describes and return a summary (iterations, annotations,
    checkpoint, time: :func:`train_line` reads it).

    ``out_dir`` is held by this process for the run (:class:`~sslnbv.files.RunDirectory`);
    a run already in it is replaced only with ``overwrite`` and continued with ``resume``.
    ``actors``: SSL-NBV with k robots feeding one learner (:mod:`~sslnbv.learning.actors`;
    none or 0 actors: the sequential loop).
    """
    method, init = o.method, o.init
    if actors is not None and actors.actors == 0:
        actors = None
    if init is not None and not resolve_checkpoint(init).is_file():
        raise FileNotFoundError(f"init checkpoint not found: {init}")
    if o.dataset is not None:
        read_dataset_meta(o.dataset)  # fails clearly when it is not a dataset
    train_plants = o.plants or scenario.training_plants(o.fold)
    run_fold = None if o.plants else o.fold  # chosen plants are no fold's
    overrides: dict = {"views_per_cycle": scenario.n_views}
    overrides.update(_label_settings(o))
    network = {"precision": o.precision, "input_organs": o.input_organs}
    overrides["network"] = {k: v for k, v in network.items() if v is not None}
    key = _scenario_key(scenario)
    t0 = time.perf_counter()
    trainer: Callable[..., Path]  # the trainer with its config bound
    if method == "sslnbv":
        if o.iterations is not None:
            overrides["iterations"] = o.iterations
        asked_settings = parse_settings(SSLConfig, o.settings)
        ssl = _init_network(apply_overrides(ssl_config(o.preset, key, **overrides),
                                            asked_settings), init, asked_settings)
        total, trainer = ssl.iterations, (partial(train_sslnbv, ssl) if actors is None
                                          else partial(train_actors, ssl, actors))
        target, trained_label = total, ssl.label
        cycle_label, net_precision = ssl.label, ssl.network.precision
        semantic: SSLConfig | OfflineConfig = ssl
    else:
        if actors is not None:
            raise ValueError("actors is a mode of online training: use the method sslnbv")
        if o.samples is not None:
            overrides["n_samples"] = o.samples
        asked_settings = parse_settings(OfflineConfig, o.settings)
        off = _init_network(apply_overrides(offline_config(o.preset, key, **overrides),
                                            asked_settings), init, asked_settings)
        if o.iterations is not None:  # optimisation steps -> whole epochs over F samples
            off = apply_overrides(off, {"epochs": max(1, math.ceil(
                o.iterations * off.batch_size / off.n_samples))})
        total, trainer = off.epochs, partial(train_pcnbv, off)
        # optimiser updates: a last partial batch is dropped (offline.train_epoch)
        target = off.epochs * (off.n_samples // min(off.batch_size, off.n_samples))
        trained_label = off.label
        cycle_label = "share" if off.label == "coverage" else off.label
        net_precision = off.network.precision
        semantic = off
    if net_precision == "bf16" and not bf16_is_fast(pick_device()):
        log.warning("bf16 on this %s is emulated, the same arithmetic about ten times "
                    "slower: train with precision auto (fp32 here)", pick_device().type)
    asked = (method, trained_label, sorted(plant_label(p) for p in train_plants))
    if o.resume and (finished := _weights_only_run(Path(out_dir), asked, target)):
        return _summary(method, scenario, run_fold, o.preset, train_plants, finished, t0)
    # everything that can refuse the run, before the directory is touched
    prepare_run_dir(Path(out_dir), o.resume, o.overwrite, scenario.n_candidates)
    job = {**train_job(method, scenario, run_fold, train_plants, trained_label),
           **({"target": semantic.target} if semantic.target else {})}
    if o.resume:  # the same run, or its provenance would be rewritten
        check_resumed_job(Path(out_dir) / CHECKPOINT_NAME, job)
    factory = CycleFactory(scenario, train_plants, dataset=o.dataset, units=o.units,
                           label=cycle_label, sensor=o.sensor, target=semantic.target,
                           organ_weights=semantic.organ_weights, segmentation=o.segmentation)
    factory.check_plants(reads_organs=semantic.network.input_organs)
    with RunDirectory(out_dir, "train", job, RUN_OUTPUTS,
                      overwrite=o.overwrite and not o.resume,
                      resume=o.resume, adopt=partial(_recorded_job, job)):
        record = provenance(scenario, run_fold, train_plants, init,
                            resumed=Path(out_dir) / CHECKPOINT_NAME if o.resume else None)
        if semantic.target or semantic.organ_weights or semantic.network.input_organs:
            # whose labels the network learnt, or reads: evaluation runs the same one
            record["segmentation"] = dataclasses.asdict(o.segmentation)
        where = f"fold {o.fold}" if run_fold else f"{len(train_plants)} chosen plants"
        with progress_bar(f"training {method} on {scenario.name} {where}", total) as bar:
            def progress(row: dict) -> None:  # one unit: an iteration, or an epoch
                if method == "sslnbv" or row.get("epoch") is not None:
                    bar()

            path = trainer(factory, out_dir, o.seed, init_checkpoint=init, resume=o.resume,
                           progress=progress, provenance=record)
    return _summary(method, scenario, run_fold, o.preset, train_plants, path, t0)


def train_line(summary: dict) -> str:
    """A :func:`train_method` summary in one line."""
    return (f"{summary['method']}: {summary['iterations']} iterations, "
            f"{summary['annotations']} annotations, checkpoint {summary['checkpoint']}")


def _label_settings(o: TrainSpec) -> dict[str, Any]:
    """The label, target organ and organ weights a run trains on: those asked for, else
    the ``init`` checkpoint's (a fine-tuned network keeps its task), else the config's."""
    meta = checkpoint_meta(o.init) if o.init is not None else None
    out = {"label": o.label if o.label is not None else (meta and meta.recorded_label),
           "target": o.target or (meta and meta.target),
           "organ_weights": o.organ_weights or (meta and meta.organ_weights)}
    return {k: v for k, v in out.items() if v is not None}


def _init_network(cfg: C, init: Path | None, asked: dict) -> C:
    """``cfg`` with the network of the ``init`` checkpoint, the one that trains: a
    fine-tuned network keeps its shape, so the checkpoint records it, not the preset's.
    A shape setting in ``asked`` (``network.knn=8``) that differs from it cannot apply and
    is refused; the precision (arithmetic, not shape) stays the config's. Organ channels
    (``network.input_organs``) asked of an xyz-only init widen it; none asked keeps the
    init's; others than an init's own are refused."""
    if init is None:
        return cfg
    trained = load_checkpoint(init)["network_config"]
    shape = {k: tuple(v) if isinstance(v, list) else v for k, v in trained.items()
             if k not in ("precision", "input_organs")}
    for name, value in asked.get("network", {}).items():
        if name in shape and shape[name] != value:
            raise ValueError(f"network.{name}={value} cannot apply when fine-tuning {init}: "
                             f"its network has {name}={shape[name]} and keeps its shape; "
                             f"drop the setting, or train a new network without init")
    have, want = tuple(trained.get("input_organs") or ()), cfg.network.input_organs
    if have and want and want != have:
        raise ValueError(f"input_organs {','.join(want)} cannot apply when "
                         f"fine-tuning {init}: its network reads {','.join(have)}; leave "
                         f"input_organs out to keep them, or start from an xyz-only network")
    shape["input_organs"] = want or have
    fields = {f.name for f in dataclasses.fields(cfg.network)}  # type: ignore[attr-defined]
    return apply_overrides(cfg, {"network": {k: v for k, v in shape.items() if k in fields}})


def offline_annotations(scenario: Scenario, preset: str = "paper",
                        samples: int | None = None) -> int:
    """A_off = F x M (section 2.3.2): the ground-truth labels PC-NBV collects on
    ``scenario`` at ``preset`` (``samples``: F), known before it trains."""
    if samples is None:
        samples = offline_config(preset, _scenario_key(scenario)).n_samples
    return samples * scenario.n_candidates


def _scenario_key(scenario: Scenario) -> str | None:
    """The paper's scenario whose config values apply, if ``scenario`` is one."""
    key = scenario.name.upper()
    return key if key in ("S1", "S2", "RW") else None


def _summary(method: str, scenario: Scenario, fold: int | None, preset: str,
             train_plants: Sequence[str], path: Path, t0: float) -> dict:
    ckpt = load_checkpoint(path)
    return {"method": method, "scenario": scenario.name, "fold": fold, "preset": preset,
            "plants": list(train_plants), "label": ckpt["train_config"].get("label"),
            "iterations": int(ckpt.get("iteration", 0)),
            "annotations": int(ckpt.get("annotations", 0)), "checkpoint": str(path),
            # the run's own clock (it survives resumes), else this call's
            "wall_time_s": round(float(ckpt.get("wall_time_s", time.perf_counter() - t0)), 2)}


def _weights_only_run(out_dir: Path, asked: tuple, target: int) -> Path | None:
    """The run directory's checkpoint where it holds a network's weights only (a shipped
    network, :func:`~sslnbv.learning.pretrained.export_network`, put there as a finished
    stage) trained as ``asked`` (method, label, plants) to ``target`` updates; None where
    it is a resumable run.
    A shorter one cannot be resumed: its optimiser and replay buffer are gone."""
    path = out_dir / CHECKPOINT_NAME
    ckpt = load_checkpoint(path) if path.is_file() else {}
    if not ckpt or ckpt["optimizer"]:
        return None
    trained = (ckpt["method"], ckpt["train_config"].get("label"),
               sorted(ckpt.get("provenance", {}).get("plants") or []))
    if trained != asked:
        def run(m: str, label: str, plants: list[str]) -> str:
            return f"{m} (label {label!r}, plants {','.join(plants) or 'unrecorded'})"

        raise ValueError(f"{path} holds {run(*trained)}, not the {run(*asked)} this run "
                         f"trains: remove it, or put the stage's own network there")
    if ckpt["iteration"] < target:
        raise ValueError(f"{path} holds a network's weights only (no optimiser or replay "
                         f"buffer), trained {ckpt['iteration']} of the {target} updates "
                         f"asked for: it cannot be resumed; train on from it with init")
    return path


def provenance(scenario: Scenario, fold: int | None, plants: Sequence[str],
               init: Path | None, resumed: Path | None = None) -> dict:
    """What a checkpoint was trained on: this run's scenario, fold (None: plants chosen
    with ``--plants``, no fold's) and plants, every plant its network has ever seen (the
    union of this run's, the ``init`` checkpoint's and, resuming, the ``resumed``
    checkpoint's), the run's identity ``run`` (kept through resumes: what
    :func:`~sslnbv.learning.averaging.average_checkpoints` checks) and the code's git
    commit."""
    seen = {plant_label(p) for p in plants}
    before: dict = {}
    for path in (init, resumed):
        if path is not None:
            earlier = load_checkpoint(path).get("provenance", {})
            seen |= set(earlier.get("plants_seen") or earlier.get("plants") or [])
            if path == resumed:
                before = earlier
    return {"scenario": scenario.name, "fold": fold,
            "plants": [plant_label(p) for p in plants], "plants_seen": sorted(seen),
            "init": before.get("init", str(init) if init else None),
            "run": before.get("run") or uuid.uuid4().hex, "commit": git_commit()}


def train_job(method: str, scenario: Scenario, fold: int | None, plants: Sequence[str],
              label: str) -> dict:
    """The identity of a training run (its :class:`~sslnbv.files.RunDirectory` job): a
    resumed run must be the same, a run of another one is replaced only with
    ``overwrite``."""
    return {"method": method, "scenario": scenario.name, "fold": fold,
            "plants": sorted(plant_label(p) for p in plants), "label": label}


def _recorded_job(asked: dict, out_dir: Path) -> dict | None:
    """The job of a run directory written before job files, read from its checkpoint's
    provenance (``asked`` where the checkpoint records none: it cannot be checked)."""
    path = out_dir / CHECKPOINT_NAME
    if not path.is_file():
        return None
    ckpt = load_checkpoint(path)
    prov = ckpt.get("provenance") or {}
    if not prov.get("plants"):
        return asked
    return {"method": ckpt["method"], "scenario": prov.get("scenario"),
            "fold": prov.get("fold"), "plants": sorted(prov["plants"]),
            "label": ckpt["train_config"].get("label")}


def check_resumed_job(path: Path, job: dict) -> None:
    """Refuse to resume the checkpoint at ``path`` as another run than the one it holds:
    a changed method, scenario, fold, plants or label would rewrite what the network is
    recorded to have seen, or switch its task mid-run."""
    trained = _recorded_job(job, path.parent) or job
    changed = [k for k in ("method", "scenario", "fold", "plants", "label")
               if trained.get(k) != job.get(k)]
    if changed:
        what = "; ".join(f"{k} {_text(trained.get(k))} there, {_text(job.get(k))} asked"
                         for k in changed)
        raise ValueError(f"{path} cannot be resumed as another run ({what}): resume it with "
                         f"its own {', '.join(changed)}, or start a new run in another "
                         f"folder (init from it to fine-tune)")


def _text(value: object) -> str:
    if isinstance(value, list):
        return ",".join(map(str, value)) or "none"
    return repr(value)


def prepare_run_dir(out_dir: Path, resume: bool, overwrite: bool, n_candidates: int) -> None:
    """Check what ``out_dir`` holds before a run, changing nothing: a run to resume must
    have been trained on ``n_candidates`` views; a run not resumed is replaced only with
    ``overwrite``."""
    held = [out_dir / name for name in RUN_FILES if (out_dir / name).exists()]
    if resume:
        ckpt = load_checkpoint(out_dir / CHECKPOINT_NAME)
        if ckpt["extra"].get("actors"):
            raise ValueError(f"{out_dir / CHECKPOINT_NAME} was trained with actors, whose "
                             f"robots' cycles in progress are not checkpointed: it cannot "
                             f"be resumed; start a new run (or init from it)")
        m = int(ckpt["n_candidates"])
        if m != n_candidates:
            raise ValueError(f"{out_dir / CHECKPOINT_NAME} was trained on {m} candidate views, "
                             f"this scenario has {n_candidates}: resume with the run's "
                             f"scenario and views file, or start a new run")
    elif held and not overwrite:
        raise FileExistsError(f"{out_dir} already holds a run "
                              f"({', '.join(p.name for p in held)}): resume it, overwrite it, "
                              f"or choose another directory")
    # an overwritten run is set aside by the RunDirectory once the new one starts, and
    # removed only when it has finished
