"""Table 1 like for like (sslnbv.studies.table1): the parts of a decision timed apart."""

from __future__ import annotations

import dataclasses
import time

import pytest

from sslnbv.geometry.camera import CameraIntrinsics
from sslnbv.planners.voxel import OccupancyGrid
from sslnbv.studies.table1 import table1_markdown, time_table1
from sslnbv.world.scenarios import get_scenario

pytestmark = pytest.mark.slow  # times decisions of a study (Table 1), sleeps included

SLOW_S = 0.6
"""Added to every map integration: far above the rest of a tiny decision."""


@pytest.fixture(scope="module")
def rows():
    """Two decisions (after one warm-up) of a tiny S1 cycle, each integration SLOW_S slower."""
    scenario = dataclasses.replace(get_scenario("s1"), n_views=4,
                                   camera=CameraIntrinsics(160, 120))
    integrate = OccupancyGrid.integrate

    def slow(self, *args, **kwargs):
        time.sleep(SLOW_S)
        return integrate(self, *args, **kwargs)

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(OccupancyGrid, "integrate", slow)
        return {r.name: r for r in time_table1(
            scenario, reps=1, voxels=("voxel-grid",), nets=("tiny",), warmup=1,
            voxel_options={"ray_image_width_px": 16})}


def test_the_parts_sum_to_the_whole_decision(rows):
    t = rows["voxel-grid"].times
    assert len(t["whole"]) == 2
    for integ, score, choose, whole in zip(t["integration"], t["scoring_unvisited"],
                                           t["choose"], t["whole"], strict=True):
        assert integ >= SLOW_S  # one scan integrated per decision, no more
        assert whole >= SLOW_S  # the whole decision integrates too
        # measured apart, on another planner instance: the sum agrees with the whole
        assert abs(integ + score + choose - whole) < 0.5 * SLOW_S


def test_prediction_alone_excludes_the_map_integration(rows):
    t = rows["voxel-grid"].times
    assert max(t["prediction"]) < SLOW_S  # scoring all M views on the map as it stands
    assert max(t["scoring_unvisited"]) < SLOW_S
    net = rows["tiny"].times
    assert "integration" not in net  # a learned planner keeps no map
    assert all(p <= w for p, w in zip(net["prediction"], net["whole"], strict=True))


def test_markdown_has_the_papers_column(rows):
    lines = table1_markdown(list(rows.values()))
    assert "the paper's measure" in lines[0]
    assert any(line.startswith("| voxel-grid") and "| 22 ± 1.8 |" in line for line in lines)
    assert any(line.startswith("| tiny") and "| 0.03 ± 0.0047 |" in line for line in lines)


def test_cpu_time_counts_work_not_waiting(rows):
    t = rows["voxel-grid"]
    assert t.cpu_times.keys() == t.times.keys()
    for wall, cpu in zip(t.times["integration"], t.cpu_times["integration"], strict=True):
        assert cpu < wall - 0.5 * SLOW_S  # the sleep is wall time only


@pytest.mark.slow
def test_the_s1_experiment_times_the_split_where_it_runs_voxel_grid(tmp_path):
    from sslnbv.studies.experiment import BUDGETS, _split_timing

    scenario = dataclasses.replace(get_scenario("s1"), n_views=3,
                                   camera=CameraIntrinsics(160, 120))
    missing = tmp_path / "fold{fold}" / "sslnbv" / "checkpoint.pt"  # untrained: not there
    assert _split_timing(scenario, BUDGETS["tiny"], 0, missing) == {}  # no voxel-grid
    budget = dataclasses.replace(BUDGETS["tiny"], reps=1, baselines=("voxel-grid",))
    split = _split_timing(scenario, budget, 0, missing)["table1_split"]
    assert split["fold"] == 1
    names = [r["name"] for r in split["rows"]]
    assert names == ["voxel-grid", "voxel", "paper", "fast"]
    assert all(len(r["times_s"]["whole"]) == 1 for r in split["rows"])  # 2 decisions - warm-up
