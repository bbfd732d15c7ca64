"""The README's extension points ("Where things live"), each added from outside the package
and run through the command line: a planner (registered here, or by another package's
entry point), an IG label, and any config field (``train --set``). A sensor from outside is
tests/test_robot.py's ``--sensor fake_robot:make_robot``."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
import pytest

from sslnbv.geometry.metrics import LABELS, ViewNovelty, register_label
from sslnbv.learning.checkpoint import load_checkpoint
from sslnbv.planners import base
from sslnbv.planners.base import Planner, planner_names, register_planner, unvisited
from test_cli import invoke, json_of


@pytest.fixture(autouse=True)
def _registry_restored(monkeypatch):
    """What a test registers is gone after it."""
    monkeypatch.setattr(base, "_REGISTRY", dict(base._REGISTRY))


class HighestFirst(Planner):
    """The highest-numbered unvisited view: a rule a test can check view by view."""

    def select(self, state) -> int:
        return int(unvisited(state).max())


def views_by_cycle(out: Path) -> list[list[int]]:
    with open(out / "runs.csv") as fh:
        rows = list(csv.DictReader(fh))
    cycles: dict[str, list[int]] = {}
    for r in rows:
        cycles.setdefault(r["rep"], []).append(int(r["view"]))
    return list(cycles.values())


def assert_highest_first(cycles: list[list[int]]) -> None:
    assert cycles
    for views in cycles:
        seen = {views[0]}
        for v in views[1:]:
            assert v == max(set(range(33)) - seen)
            seen.add(v)


def test_a_planner_registered_outside_the_package_runs_through_evaluate(tmp_path):
    register_planner("test-highest-first")(HighestFirst)
    code, out = invoke("evaluate", "--planner", "test-highest-first", "--plants", "toy",
                       "--reps", "2", "--views", "4", "--out", tmp_path, "--json")
    assert code == 0, out
    assert json_of(out)["planner"] == "test-highest-first"
    assert_highest_first(views_by_cycle(tmp_path))


def test_another_packages_entry_point_adds_a_planner(tmp_path, monkeypatch):
    """A distribution on sys.path declaring ``[sslnbv.planners]`` in its metadata, as
    ``pip install`` of a package with ``[project.entry-points."sslnbv.planners"]`` leaves."""
    (tmp_path / "extplanner.py").write_text(
        "from sslnbv.planners.base import Planner, unvisited\n\n\n"
        "class HighestFirst(Planner):\n"
        "    def select(self, state):\n"
        "        return int(unvisited(state).max())\n")
    info = tmp_path / "extplanner-0.1.dist-info"
    info.mkdir()
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: extplanner\nVersion: 0.1\n")
    (info / "entry_points.txt").write_text(
        "[sslnbv.planners]\ntest-ext-highest = extplanner:HighestFirst\n")
    assert "test-ext-highest" not in planner_names()
    monkeypatch.syspath_prepend(str(tmp_path))
    assert "test-ext-highest" in planner_names()
    code, out = invoke("evaluate", "--planner", "test-ext-highest", "--plants", "toy",
                       "--reps", "2", "--views", "4", "--out", tmp_path / "e", "--json")
    assert code == 0, out
    assert_highest_first(views_by_cycle(tmp_path / "e"))


def test_the_learned_planners_come_from_the_learning_layers_entry_points():
    assert {"sslnbv", "pcnbv"} <= set(planner_names())
    assert base.planner_factory("sslnbv").__module__ == "sslnbv.learning.planner"


def test_a_label_registered_outside_the_package_is_measured_by_evaluate(tmp_path):
    @register_label("test_new_points")
    def new_points(v: ViewNovelty) -> float:
        return float(v.n_new)

    try:
        code, out = invoke("evaluate", "--planner", "ig-oracle", "--label", "test_new_points",
                           "--plants", "toy", "--reps", "1", "--views", "4", "--out", tmp_path,
                           "--json")
    finally:
        del LABELS["test_new_points"]
    assert code == 0, out
    assert json_of(out)["ig_label"] == "test_new_points"
    with open(tmp_path / "runs.csv") as fh:
        labels = [float(r["label"]) for r in csv.DictReader(fh) if r["step"] != "1"]
    assert all(x == int(x) for x in labels) and max(labels) > 1  # point counts, not shares


def test_train_set_reaches_any_config_field_and_the_checkpoint(tmp_path):
    code, out = invoke("train", "--preset", "tiny", "--iterations", "6", "--plants", "toy",
                       "--set", "rho=0.5", "--set", "network.knn=3", "--set",
                       "network.mlp1=16,24", "--out", tmp_path, "--json")
    assert code == 0, out
    ckpt = load_checkpoint(tmp_path / "checkpoint.pt")
    cfg = ckpt["train_config"]
    assert cfg["rho"] == 0.5 and cfg["network"]["knn"] == 3
    assert tuple(cfg["network"]["mlp1"]) == (16, 24)
    assert cfg["iterations"] == 6 and cfg["network"]["n_points"] == 32  # the rest: tiny's
    assert any(np.shape(w)[:1] == (24,) for w in ckpt["model"].values())  # MLP1's width


@pytest.mark.parametrize("setting, message", [
    ("rhoo=0.9", "SSLConfig has no field 'rhoo'; valid: network, label"),
    ("network.kn=3", "NetworkConfig has no field 'kn'; valid: n_points, knn"),
    ("rho=fast", "setting rho=fast: not a float"),
    ("rho", "expected KEY=VALUE"),
])
def test_a_bad_setting_gives_one_clear_error(tmp_path, setting, message):
    code, out = invoke("train", "--preset", "tiny", "--plants", "toy", "--set", setting,
                       "--out", tmp_path)
    assert code == 2 and message in out and "Traceback" not in out
    assert not (tmp_path / "checkpoint.pt").exists()


def test_evaluate_help_lists_every_registered_planner():
    code, out = invoke("evaluate", "--help")
    assert code == 0
    text = "".join(c for c in out if not c.isspace() and c != "\u2502")  # unwrapped, unboxed
    assert ",".join(planner_names()) in text
