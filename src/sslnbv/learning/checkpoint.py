"""Checkpoints of the learned planners: everything needed to resume or to plan.

One file: a header line ``SSLNBV-CHECKPOINT <format> sha256=<hex>``, then a dict written
with ``torch.save`` (read with ``weights_only=True``) whose SHA-256 the header holds, so a
truncated or corrupted file, or one of another format version, is refused in one line.
Format 1 files (the bare ``torch.save`` dict, before the header) are still read.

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
import hashlib
import io
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from sslnbv.files import named_os_error
from sslnbv.learning.config import NetworkConfig, config_from_dict
from sslnbv.learning.network import PCNBVNet, bf16_is_fast, with_input_organs

FORMAT_VERSION = 2
MAGIC = b"SSLNBV-CHECKPOINT"
"""First word of a checkpoint file."""
LEGACY_FORMAT = 1
"""A bare ``torch.save`` zip without header or checksum, still read."""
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
    buf = io.BytesIO()
    torch.save(payload, buf)
    body = buf.getvalue()
    header = b"%s %d sha256=%s\n" % (MAGIC, FORMAT_VERSION,
                                      hashlib.sha256(body).hexdigest().encode())
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    try:
        with named_os_error(tmp), open(tmp, "wb") as fh:
            fh.write(header)
            fh.write(body)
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
    path = resolve_checkpoint(path)
    if not path.is_file():
        raise FileNotFoundError(
            f"no checkpoint at {path}: train one first (online SSL-NBV or offline PC-NBV), "
            f"or start without resume / pass the right path")
    version, body = _checked_body(path, path.read_bytes())
    try:
        ckpt = torch.load(io.BytesIO(body), map_location=map_location, weights_only=True)
    except Exception as err:  # noqa: BLE001 - whatever torch makes of bad bytes
        if "weights_only" in str(err) or "Unsupported global" in str(err):
            # torch's advice (weights_only=False) would run the file's pickled code
            raise ValueError(f"{path} holds Python objects other than tensors and plain "
                             f"values, which are refused: loading them could run code from "
                             f"the file. Use checkpoints written by sslnbv's trainers, from "
                             f"a source you trust") from err
        first = next(iter(str(err).splitlines()), "")
        raise _corrupt(path, f"{type(err).__name__}: {first}") from err
    if not isinstance(ckpt, dict) or any(k not in ckpt for k in REQUIRED_KEYS):
        missing = [k for k in REQUIRED_KEYS if not isinstance(ckpt, dict) or k not in ckpt]
        raise ValueError(f"{path} is not an sslnbv checkpoint (missing {missing})")
    if ckpt["format"] != version:
        raise ValueError(f"{path} says format {version} in its header and {ckpt['format']} "
                         f"inside; it is damaged: train again")
    return ckpt


PRETRAINED_DIR = Path(__file__).resolve().parent.parent / "models"
"""The trained networks shipped with the package (:mod:`sslnbv.learning.pretrained`)."""


def resolve_checkpoint(path: str | Path) -> Path:
    """``path``, or the shipped network of that name (``s1-fold1``) where no such file
    exists: a shipped name stands wherever a checkpoint path does."""
    path = Path(path)
    shipped = PRETRAINED_DIR / f"{path}.pt"
    return shipped if not path.is_file() and path.parent == Path(".") and shipped.is_file() \
        else path


def _checked_body(path: Path, raw: bytes) -> tuple[int, bytes]:
    """(format version, the ``torch.save`` bytes) of a checkpoint file, its header and
    checksum checked."""
    if raw[:2] == b"PK":  # a bare torch.save zip: format 1
        return LEGACY_FORMAT, raw
    head, _, body = raw.partition(b"\n")
    fields = head.split(b" ")
    if len(fields) != 3 or fields[0] != MAGIC or not fields[2].startswith(b"sha256="):
        raise ValueError(f"{path} is not an sslnbv checkpoint (it has no checkpoint header); "
                         f"pass the checkpoint.pt a training run wrote")
    if fields[1] != str(FORMAT_VERSION).encode():
        raise ValueError(f"{path} has checkpoint format {fields[1].decode(errors='replace')}, "
                         f"this code reads {FORMAT_VERSION} and {LEGACY_FORMAT}: use the sslnbv "
                         f"version that wrote it, or train again")
    if hashlib.sha256(body).hexdigest().encode() != fields[2][len(b"sha256="):]:
        raise _corrupt(path, "its checksum does not match")
    return FORMAT_VERSION, body


def _corrupt(path: Path, why: str) -> ValueError:
    return ValueError(f"checkpoint {path} is corrupt or truncated ({why}); delete it and "
                      f"train again, or resume from an intact copy")


def network_from_checkpoint(ckpt: dict, device: torch.device) -> PCNBVNet:
    """The trained network of a loaded checkpoint, on ``device``.

    A network trained in ``bf16`` runs as ``auto`` (:attr:`NetworkConfig.precision`):
    bf16 where ``device`` multiplies bf16 natively, fp32 elsewhere. Emulated bf16 is the
    same arithmetic at a tenth of the speed (an 11-vote `fast` prediction: 0.82 s
    against 0.125 s in fp32 on an AVX2-only CPU), and the weights are fp32 either way.
    """
    try:
        cfg = config_from_dict(NetworkConfig, ckpt["network_config"])
    except (ValueError, TypeError) as err:
        raise ValueError(f"the checkpoint's network_config is damaged ({err}): train again"
                         ) from None
    if cfg.precision == "bf16" and not bf16_is_fast(device):
        cfg = dataclasses.replace(cfg, precision="auto")
    net = PCNBVNet(cfg, int(ckpt["n_candidates"]))
    try:
        net.load_state_dict(ckpt["model"])
    except (RuntimeError, KeyError, TypeError) as err:  # shapes or names that do not fit
        lines = [line.strip() for line in str(err).splitlines() if line.strip()]
        detail = lines[1] if len(lines) > 1 else (lines[0] if lines else type(err).__name__)
        raise ValueError(f"the checkpoint's weights do not fit the network its "
                         f"network_config describes ({detail}): it is damaged or was "
                         f"edited; use the checkpoint its training run wrote") from None
    return net.to(device)


def init_network(path: str | Path, network: NetworkConfig, device: torch.device
                 ) -> PCNBVNet:
    """The network of the checkpoint at ``path`` to fine-tune from, on ``device``, taking
    the organ channels ``network.input_organs`` asks for: an xyz-only network is widened
    (:func:`~sslnbv.learning.network.with_input_organs`, zero weights for the new channels),
    one with channels keeps its own where ``network`` asks for none."""
    net = network_from_checkpoint(load_checkpoint(path), device)
    if not network.input_organs:
        return net
    try:
        return with_input_organs(net, network.input_organs)
    except ValueError as err:
        raise ValueError(f"fine-tuning {path}: {err}") from None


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


@dataclass(frozen=True)
class CheckpointMeta:
    """What a checkpoint says about its network, read in one place (:func:`checkpoint_meta`)."""

    method: str
    """``sslnbv`` or ``pcnbv``: the trainer that wrote it."""
    label: str
    """The IG label the network was trained on (``share`` where a checkpoint predates
    labels)."""
    recorded_label: str | None
    """The label as recorded (None where the checkpoint predates labels)."""
    iteration: int
    annotations: int
    provenance: dict[str, Any]
    """Scenario, fold, plants, plants_seen, commit (empty where it predates provenance)."""
    train_config: dict[str, Any]
    network_config: dict[str, Any]

    @property
    def plants_seen(self) -> frozenset[str]:
        """Every plant the network ever trained on (empty where unknown)."""
        return frozenset(self.provenance.get("plants_seen") or ())

    @property
    def target(self) -> str | None:
        """The organ its label targeted (``SSLConfig.target``; None: the whole plant)."""
        return self.train_config.get("target")

    @property
    def organ_weights(self) -> dict[str, float] | None:
        """The organ weights of its label (None where every point counted 1)."""
        return self.train_config.get("organ_weights")

    @property
    def input_organs(self) -> tuple[str, ...]:
        """The organs whose segmenter labels its network reads beside x, y, z (() for
        PC-NBV's xyz input, and for every checkpoint written before organ channels)."""
        return tuple(self.network_config.get("input_organs") or ())

    @property
    def segmentation(self) -> dict[str, Any] | None:
        """The segmenter its training cycles ran (``Segmentation`` fields), where it
        recorded one (a run with a target, organ weights or organ channels)."""
        return self.provenance.get("segmentation")

    @property
    def cycle_label(self) -> str:
        """The self-supervised label a cycle measures for this network: its own, or
        ``share`` for PC-NBV's ground-truth ``coverage``, which a cycle without a model
        cannot measure."""
        from sslnbv.geometry.metrics import LABELS

        return self.label if self.label in LABELS else "share"


def checkpoint_meta(ckpt: str | Path | dict[str, Any]) -> CheckpointMeta:
    """The :class:`CheckpointMeta` of a checkpoint (a path, a shipped name, or loaded)."""
    data = ckpt if isinstance(ckpt, dict) else load_checkpoint(ckpt)
    config = data.get("train_config") or {}
    return CheckpointMeta(str(data["method"]), str(config.get("label") or "share"),
                          config.get("label"), int(data.get("iteration", 0)),
                          int(data.get("annotations", 0)), dict(data.get("provenance") or {}),
                          config, dict(data.get("network_config") or {}))


def checkpoint_label(path: str | Path) -> str:
    """:attr:`CheckpointMeta.cycle_label` of the checkpoint at ``path``."""
    return checkpoint_meta(path).cycle_label
