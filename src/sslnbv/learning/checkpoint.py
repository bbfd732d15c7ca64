"""Checkpoints of the learned planners: everything needed to resume or to plan.

One file, a dict written with ``torch.save`` and read with ``weights_only=True``:

========================  ===============================================================
``format``                checkpoint format version (:data:`FORMAT_VERSION`)
``method``                ``"sslnbv"`` (online, weak labels) or ``"pcnbv"`` (offline)
``n_candidates``          M
``network_config``        ``asdict(NetworkConfig)``
``train_config``          ``asdict`` of the SSLConfig / OfflineConfig used
``model``                 network ``state_dict``
``optimizer``             Adam ``state_dict``
``scheduler``             StepLR ``state_dict`` or ``None``
``buffer``                :meth:`ReplayBuffer.state_dict` (replay buffer / offline data)
``rng``                   ``{"numpy": {name: bit-generator state}, "torch": ByteTensor}``
``iteration``             iterations (online) or optimiser updates (offline) done
``epsilon``               current epsilon_t (online; 0.0 offline)
``annotations``           A_ssl or A_off so far (section 2.3.2)
``wall_time_s``           training wall time so far
``extra``                 method-specific resume state (e.g. the cycle in progress)
========================  ===============================================================

Files are written atomically (a temporary file in the same folder, then ``os.replace``),
so a run killed mid-write leaves the previous checkpoint intact.
"""

from __future__ import annotations

import dataclasses
import os
import pickle
from pathlib import Path
from typing import Any

import numpy as np
import torch

from sslnbv.learning.config import NetworkConfig, config_from_dict
from sslnbv.learning.network import PCNBVNet

FORMAT_VERSION = 1
CHECKPOINT_NAME = "checkpoint.pt"
"""File name of a run's checkpoint inside its output folder."""
REQUIRED_KEYS = ("format", "method", "n_candidates", "network_config", "train_config",
                 "model", "optimizer", "scheduler", "buffer", "rng", "iteration", "epsilon",
                 "annotations", "wall_time_s", "extra")


def save_checkpoint(path: str | Path, payload: dict[str, Any]) -> Path:
    """Write ``payload`` (see the module docstring) to ``path`` atomically."""
    path = Path(path)
    missing = [k for k in REQUIRED_KEYS if k not in payload]
    if missing:
        raise ValueError(f"checkpoint payload lacks {missing}")
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    try:
        with open(tmp, "wb") as fh:
            torch.save(payload, fh)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
    return path


def load_checkpoint(path: str | Path, map_location: str | torch.device = "cpu") -> dict:
    """Read and check a checkpoint written by :func:`save_checkpoint`.

    Raises
    ------
    FileNotFoundError
        No file at ``path``.
    ValueError
        The file is truncated, corrupt, not a checkpoint, or of another format version.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(
            f"no checkpoint at {path}: train one first (online SSL-NBV or offline PC-NBV), "
            f"or start without resume / pass the right path")
    try:
        ckpt = torch.load(path, map_location=map_location, weights_only=True)
    except (RuntimeError, EOFError, pickle.UnpicklingError, OSError, ValueError) as err:
        raise ValueError(
            f"checkpoint {path} is corrupt or truncated ({type(err).__name__}: {err}); "
            f"delete it and train again, or resume from an intact copy") from err
    if not isinstance(ckpt, dict) or any(k not in ckpt for k in REQUIRED_KEYS):
        missing = [k for k in REQUIRED_KEYS if not isinstance(ckpt, dict) or k not in ckpt]
        raise ValueError(f"{path} is not an sslnbv checkpoint (missing {missing})")
    if ckpt["format"] != FORMAT_VERSION:
        raise ValueError(f"{path} has checkpoint format {ckpt['format']}, this code reads "
                         f"{FORMAT_VERSION}; retrain with this version")
    return ckpt


def network_from_checkpoint(ckpt: dict, device: torch.device) -> PCNBVNet:
    """The trained network of a loaded checkpoint, on ``device``."""
    cfg = config_from_dict(NetworkConfig, ckpt["network_config"])
    net = PCNBVNet(cfg, int(ckpt["n_candidates"]))
    net.load_state_dict(ckpt["model"])
    return net.to(device)


def rng_states(rngs: dict[str, np.random.Generator], torch_gen: torch.Generator) -> dict:
    """Snapshot of numpy generators (by name) and a torch generator."""
    return {"numpy": {name: rng.bit_generator.state for name, rng in rngs.items()},
            "torch": torch_gen.get_state()}


def restore_rng_states(state: dict, rngs: dict[str, np.random.Generator],
                       torch_gen: torch.Generator) -> None:
    """Put back what :func:`rng_states` saved (in place)."""
    for name, rng in rngs.items():
        rng.bit_generator.state = state["numpy"][name]
    torch_gen.set_state(state["torch"])


def config_dict(cfg: Any) -> dict:
    """A dataclass config as a plain dict (tuples become lists), for the checkpoint."""
    def plain(v: Any) -> Any:
        if isinstance(v, dict):
            return {k: plain(x) for k, x in v.items()}
        if isinstance(v, tuple | list):
            return [plain(x) for x in v]
        return v
    return plain(dataclasses.asdict(cfg))
