"""Trained networks shipped with the package, each with a model card.

A shipped network is a checkpoint stripped to what planning and fine-tuning need
(weights, configs, provenance; no optimiser state, replay buffer or generators; precision
``auto``, whatever it was trained in, which its card states), stored
as ``sslnbv/models/<name>.pt`` beside its card ``<name>.json``. Its name stands wherever
a checkpoint path does::

    sslnbv evaluate --scenario s1 --planner sslnbv --checkpoint 's1-fold{fold}' ...
    make_planner("sslnbv", checkpoint="s1-fold1")
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any

from sslnbv.learning.checkpoint import (
    PRETRAINED_DIR,
    checkpoint_meta,
    load_checkpoint,
    save_checkpoint,
)

CARD_KEYS = ("name", "method", "label", "precision", "network", "scenario", "fold",
             "training_plants", "test_plants", "n_candidates", "iterations", "annotations",
             "wall_time_s", "commit", "test_result", "sha256", "bytes")
"""What every model card says (``fold`` null: trained on chosen plants, no fold's)."""


def pretrained_names() -> list[str]:
    """Names of the shipped networks."""
    return sorted(p.stem for p in PRETRAINED_DIR.glob("*.pt"))


def model_card(name: str) -> dict[str, Any]:
    """The card of shipped network ``name``."""
    path = PRETRAINED_DIR / f"{name}.json"
    if not path.is_file():
        raise FileNotFoundError(f"no shipped network {name!r}; shipped: "
                                f"{', '.join(pretrained_names()) or 'none'}")
    return json.loads(path.read_text())


def export_network(run_checkpoint: str | Path, name: str, card: dict[str, Any],
                   out_dir: Path = PRETRAINED_DIR) -> Path:
    """Write ``out_dir/<name>.pt`` (the weights of ``run_checkpoint``) and its card.

    ``card`` supplies what the checkpoint cannot know (``network``: the preset name,
    ``test_plants``, ``test_result``, and ``training_plants``/``commit`` for runs that
    predate provenance); the rest is read from the checkpoint.
    """
    ckpt = load_checkpoint(run_checkpoint)
    prov = {**ckpt.get("provenance", {})}
    prov.setdefault("plants", card.get("training_plants"))
    prov.setdefault("plants_seen", card.get("training_plants"))
    # planned in bf16 only where the hardware multiplies it natively (``auto``)
    network = {**ckpt["network_config"], "precision": "auto"}
    stripped = {**ckpt, "optimizer": {}, "scheduler": None, "buffer": {}, "rng": {},
                "extra": {}, "provenance": prov, "network_config": network}
    path = save_checkpoint(Path(out_dir) / f"{name}.pt", stripped)
    data = path.read_bytes()
    full = {"name": name, "method": ckpt["method"],
            "label": checkpoint_meta(ckpt).label,
            "precision": ckpt["network_config"].get("precision", "fp32"),
            "scenario": prov.get("scenario"),
            **({"fold": prov["fold"]} if "fold" in prov else {}),  # None: chosen plants
            "training_plants": prov["plants"], "n_candidates": ckpt["n_candidates"],
            "iterations": ckpt["iteration"], "annotations": ckpt["annotations"],
            "wall_time_s": round(float(ckpt["wall_time_s"]), 1), "commit": prov.get("commit"),
            **({"averaged_from": [int(s["iteration"]) for s in prov["averaged_from"]]}
               if "averaged_from" in prov else {}),  # sslnbv.learning.averaging (SWA)
            **card, "sha256": hashlib.sha256(data).hexdigest(), "bytes": len(data)}
    missing = [k for k in CARD_KEYS if k not in full or (full[k] is None and k != "fold")]
    if missing:
        raise ValueError(f"the card of {name} lacks {missing}: pass them in card")
    (Path(out_dir) / f"{name}.json").write_text(json.dumps(full, indent=1) + "\n")
    return path


def model_row(card: dict[str, Any]) -> tuple[str, ...]:
    """A model card as a row of ``sslnbv models``: name, label, updates, test plants, AUC."""
    swa = card.get("averaged_from")
    return (card["name"], card["label"], str(card["iterations"]) + (
            f" SWA {min(swa)}-{max(swa)}" if swa else ""), ",".join(card["test_plants"]),
            f"{card['test_result']['auc']:.3f}")
