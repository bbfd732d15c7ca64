"""Entry point of ``sslnbv train``: a fold's training plants, a config, one trainer."""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from functools import partial
from pathlib import Path

from sslnbv.env.factory import CycleFactory
from sslnbv.learning.checkpoint import load_checkpoint
from sslnbv.learning.config import offline_config, ssl_config
from sslnbv.learning.offline import train_pcnbv
from sslnbv.learning.online import train_sslnbv
from sslnbv.progress import progress_bar
from sslnbv.world.dataset import read_dataset_meta
from sslnbv.world.scenarios import Scenario

METHODS = ("sslnbv", "pcnbv")


def train_method(method: str, scenario: Scenario, out_dir: Path, *, fold: int = 1,
                 iterations: int | None = None, preset: str = "paper",
                 init: Path | None = None, resume: bool = False, seed: int = 0,
                 plants: tuple[str, ...] | None = None, dataset: Path | None = None,
                 samples: int | None = None, units: str | None = None) -> dict:
    """Train ``method`` and return a summary (iterations, annotations, checkpoint, time)."""
    if method not in METHODS:
        raise ValueError(f"unknown method {method!r}; choose sslnbv or pcnbv")
    if init is not None and not Path(init).is_file():
        raise FileNotFoundError(f"--init checkpoint not found: {init}")
    if dataset is not None:
        read_dataset_meta(dataset)  # fails clearly when it is not a dataset
    train_plants = plants or scenario.training_plants(fold)
    factory = CycleFactory(scenario, train_plants, dataset=dataset, units=units)
    overrides: dict = {"views_per_cycle": scenario.n_views}
    key = scenario.name.upper() if scenario.name.upper() in ("S1", "S2", "RW") else None
    t0 = time.perf_counter()
    trainer: Callable[..., Path]  # the trainer with its config bound
    if method == "sslnbv":
        if iterations is not None:
            overrides["iterations"] = iterations
        ssl = ssl_config(preset, key, **overrides)
        total, trainer = ssl.iterations, partial(train_sslnbv, ssl)
    else:
        if samples is not None:
            overrides["n_samples"] = samples
        off = offline_config(preset, key, **overrides)
        if iterations is not None:  # optimisation steps -> whole epochs over F samples
            overrides["epochs"] = max(1, math.ceil(iterations * off.batch_size / off.n_samples))
            off = offline_config(preset, key, **overrides)
        total, trainer = off.epochs, partial(train_pcnbv, off)
    with progress_bar(f"training {method} on {scenario.name} fold {fold}", total) as advance:
        def tick(row: dict) -> None:
            if method == "sslnbv" or row.get("epoch") is not None:
                advance()

        path = trainer(factory, out_dir, seed, init_checkpoint=init, resume=resume,
                       progress=tick)
    ckpt = load_checkpoint(path)
    return {"method": method, "scenario": scenario.name, "fold": fold, "preset": preset,
            "plants": list(train_plants), "iterations": int(ckpt.get("iteration", 0)),
            "annotations": int(ckpt.get("annotations", 0)), "checkpoint": str(path),
            "wall_time_s": round(time.perf_counter() - t0, 2)}
