"""The networks shipped with the package: each card matches its weights, each loads by
name where a checkpoint path is taken."""

from __future__ import annotations

import hashlib
import json

import numpy as np
import pytest

from sslnbv.learning.checkpoint import PRETRAINED_DIR, load_checkpoint
from sslnbv.learning.config import ssl_config
from sslnbv.learning.online import train_sslnbv
from sslnbv.learning.pretrained import (
    CARD_KEYS,
    export_network,
    model_card,
    pretrained_names,
)
from sslnbv.planners.base import make_planner
from sslnbv.world.scenarios import get_scenario
from test_learning_fakes import FakeCycle

SHIPPED = pretrained_names()


def test_networks_are_shipped_and_small():
    assert "s1-fold1" in SHIPPED
    total = sum((PRETRAINED_DIR / f"{n}.pt").stat().st_size for n in SHIPPED)
    assert total < 30e6  # about 2 MB a `fast` network: SSL-NBV and PC-NBV per S1 fold, RW's two


@pytest.mark.parametrize("name", SHIPPED)
def test_card_matches_weights(name):
    card, ckpt = model_card(name), load_checkpoint(name)  # by name, not path
    assert set(CARD_KEYS) <= set(card)
    assert card["sha256"] == hashlib.sha256((PRETRAINED_DIR / f"{name}.pt").read_bytes()
                                            ).hexdigest()
    assert ckpt["n_candidates"] == card["n_candidates"]
    assert ckpt["train_config"]["label"] == card["label"]
    assert ckpt["iteration"] == card["iterations"]
    assert ckpt["provenance"]["plants"] == card["training_plants"]
    averaged = [s["iteration"] for s in ckpt["provenance"].get("averaged_from", [])]
    assert card.get("averaged_from", []) == averaged
    scenario = get_scenario(card["scenario"])
    # a fold's training plants, or chosen ones: all (RW's start networks, tested on RT1-RT3)
    fold = card["fold"]
    assert set(card["training_plants"]) == set(scenario.plants if fold is None else
                                               scenario.training_plants(fold))
    assert ckpt["provenance"].get("fold", fold) == fold  # older runs: the card says it
    assert not set(card["test_plants"]) & set(card["training_plants"])


@pytest.mark.parametrize("name", SHIPPED)
def test_shipped_network_plans_by_name(name):
    planner = make_planner("sslnbv", checkpoint=name)
    m = planner.net.n_candidates
    rng = np.random.default_rng(0)
    cloud = rng.normal(size=(planner.net.cfg.n_points, 3)) * 0.1 + [0, 0, 0.3]
    from sslnbv.learning.network import predict_ig

    pred = predict_ig(planner.net, cloud, np.zeros(m, bool), planner.device)
    assert pred.shape == (m,) and np.isfinite(pred).all()


def test_export_round_trip(tmp_path):
    run = train_sslnbv(ssl_config("tiny", iterations=6), FakeCycle, tmp_path / "run", 0)
    card = {"network": "tiny", "scenario": "s1", "fold": 1, "test_plants": ["T3", "T8"],
            "training_plants": ["T1"], "commit": "abc", "test_result": {"auc": 0.5}}
    path = export_network(run, "tiny-test", card, out_dir=tmp_path)
    assert path.stat().st_size < (tmp_path / "run" / "checkpoint.pt").stat().st_size
    ckpt = load_checkpoint(path)
    assert ckpt["buffer"] == {} and ckpt["provenance"]["plants"] == ["T1"]
    written = (tmp_path / "tiny-test.json").read_text()
    assert '"label": "share"' in written and '"iterations": 6' in written
    with pytest.raises(ValueError, match="lacks"):
        export_network(run, "x", {"network": "tiny"}, out_dir=tmp_path)
    # a run without a fold on record: the card must say one, or null for chosen plants
    no_fold = {k: v for k, v in card.items() if k != "fold"}
    with pytest.raises(ValueError, match=r"lacks \['fold'\]"):
        export_network(run, "x", no_fold, out_dir=tmp_path)
    export_network(run, "x", no_fold | {"fold": None}, out_dir=tmp_path)
    assert json.loads((tmp_path / "x.json").read_text())["fold"] is None


def test_models_command_lists_every_card():
    from test_cli import invoke, json_of

    code, out = invoke("models", "--json")
    assert code == 0, out
    assert [c["name"] for c in json_of(out)["models"]] == SHIPPED
