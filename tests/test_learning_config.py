"""Configs: paper defaults, presets and scenarios as named overrides."""

from __future__ import annotations

import dataclasses

import pytest

from sslnbv.learning.checkpoint import config_dict
from sslnbv.learning.config import (
    PRESETS,
    NetworkConfig,
    OfflineConfig,
    SSLConfig,
    config_from_dict,
    offline_config,
    ssl_config,
)


def test_paper_defaults():
    cfg = ssl_config()
    assert cfg == SSLConfig()
    assert (cfg.buffer_size, cfg.batch_size, cfg.iterations, cfg.views_per_cycle) == (
        1000, 32, 50_000, 10)
    assert (cfg.eps_ini, cfg.eps_min, cfg.rho, cfg.epsilon_decay_unit) == (
        1.0, 0.2, 0.95, "iteration")
    net = cfg.network
    assert (net.n_points, net.knn, net.growth, net.dense_layers, net.n_blocks) == (
        512, 16, 12, 3, 4)
    assert net.mlp1 == (1024, 1024) and net.mlp2 == (1024, 512, 256) and net.batchnorm
    assert OfflineConfig().n_samples == 8000 and OfflineConfig().batch_size == 32


def test_every_field_has_a_docstring():
    import inspect

    from sslnbv.learning import config

    source = inspect.getsource(config)
    for cls in (NetworkConfig, SSLConfig, OfflineConfig):
        for f in dataclasses.fields(cls):
            line = next(ln for ln in source.splitlines() if ln.strip().startswith(f.name + ":"))
            after = source.split(line, 1)[1].lstrip()
            assert after.startswith('"""'), f"{cls.__name__}.{f.name} has no docstring"


def test_presets_are_overrides_not_copies():
    assert PRESETS["ssl"]["paper"] == {}
    fast = ssl_config("fast")
    assert fast.network.n_points == 256 and fast.network.dense_layers == 3  # untouched kept
    assert fast.buffer_size == 1000
    tiny = ssl_config("tiny")
    assert tiny.network.n_points < 64 and tiny.iterations < 100


def test_scenarios():
    s2 = ssl_config(scenario="S2")
    assert (s2.eps_ini, s2.iterations, s2.views_per_cycle) == (0.2, 12_400, 10)
    rw = ssl_config(scenario="RW")
    assert (rw.eps_ini, rw.iterations, rw.views_per_cycle) == (1.0, 25_000, 15)
    assert offline_config(scenario="RW").n_samples == 1920
    # a preset's budget wins over the scenario's sizes, the scenario's protocol stays
    tiny_s2, tiny = ssl_config("tiny", "S2"), ssl_config("tiny")
    assert (tiny_s2.iterations, tiny_s2.eps_ini) == (tiny.iterations, 0.2)
    assert offline_config("tiny", "RW").n_samples == offline_config("tiny").n_samples
    assert ssl_config("fast", "RW").views_per_cycle == 15
    # explicit overrides win over preset and scenario
    assert ssl_config("tiny", "S2", iterations=7).iterations == 7


def test_unknown_names_are_refused():
    with pytest.raises(ValueError, match="unknown preset"):
        ssl_config("huge")
    with pytest.raises(ValueError, match="unknown scenario"):
        ssl_config(scenario="S9")
    with pytest.raises(ValueError, match="no field"):
        ssl_config(batchsize=3)
    with pytest.raises(ValueError, match="no field"):
        ssl_config(network={"points": 3})


def test_config_dict_round_trip():
    cfg = ssl_config("fast", "RW")
    assert config_from_dict(SSLConfig, config_dict(cfg)) == cfg
