"""A robot's faults over real ROS 1 (goals never reached or refused, transforms missing or
late, clouds in the wrong frame, the master going away, the planner node killed
mid-cycle) and online training on the simulated robot, resumed. Each fault is one log
line and the journal stays whole. Needs ROS 1, as tests/test_ros.py."""

from __future__ import annotations

import time

import pytest

import test_ros as base
from sslnbv.evaluation.crossval import evaluate_planner
from test_ros import SIM_QUIET, records, rw_small

pytestmark = pytest.mark.slow  # starts Ray / ROS, trains or runs a study: make check skips it
ros, rosmaster, master, nodes = base.ros, base.rosmaster, base.master, base.nodes

FAULTS = ("ignore:3", "unreachable:5", "no-tf:7", "late-tf:9", "wrong-frame:11")
"""Goal 1 is the plant check (view 0), goals 2.. the cycle's views 0.. in order."""


def test_faults_drop_their_view_and_the_cycle_goes_on(nodes, rosmaster, tmp_path):
    nodes.start("sim", "ros-sim", "--plant", "RT1", *SIM_QUIET,
                *(a for f in FAULTS for a in ("--fault", f)))
    out = tmp_path / "out"
    node = nodes.start("node", "ros-node", "--planner", "random", "--plants", "RT1",
                       "--out", str(out), "_arrival_timeout_s:=1.0", "_tf_timeout_s:=0.6")
    deadline = time.monotonic() + 120
    while "came 0." not in nodes.log("node") and time.monotonic() < deadline:
        time.sleep(0.1)  # the late transform of goal 9 was waited for
    rosmaster.process.kill()  # the master goes away mid-cycle
    assert node.wait(120) == 0, nodes.log("node")
    log = nodes.log("node")
    for line in ("goal 3 (", "no arrival on /sslnbv/arrived within 1.0 s",
                 "goal 5 (", "the arm cannot reach it",
                 "goal 7: no transform base_link -> camera_depth_optical_frame",
                 "goal 9: the transform at the cloud's stamp came",
                 "goal 11: cloud in frame 'camera_link', not the optical frame",
                 "the ROS master at http://127.0.0.1:"):
        assert line in log, line
    assert log.count("an empty view") == 4  # goals 3, 5, 7 and 11; goal 9 was used
    assert log.count("is gone") == 1
    [record] = records(out)
    assert len(record["views"]) == 15 and len(record["recon_ratio"]) == 15


def test_killed_node_continues_from_its_journal(nodes, tmp_path):
    nodes.start("sim", "ros-sim", "--plant", "RT1", *SIM_QUIET)
    out = tmp_path / "out"
    args = ("ros-node", "--planner", "random", "--plants", "RT1", "--reps", "2",
            "--out", str(out))
    first = nodes.start("node1", *args)
    deadline = time.monotonic() + 120
    while not (out / "records.jsonl").is_file() or len(records(out)) < 1:
        assert time.monotonic() < deadline and first.poll() is None, nodes.log("node1")
        time.sleep(0.05)
    first.kill()  # SIGKILL in its second cycle
    first.wait()
    assert "rep 1:" in nodes.log("node1") and "rep 1 done" not in nodes.log("node1")
    kept = records(out)
    assert len(kept) == 1
    log = nodes.run("node2", *args)
    assert "1 of 2 cycles already done, running the other 1" in log
    both = records(out)
    assert both[0] == kept[0] and len(both) == 2
    evaluate_planner(rw_small(), "random", tmp_path / "here", plants=("RT1",), reps=2,
                     seed=0, workers=1)
    here = records(tmp_path / "here")
    for a, b in zip(both, here, strict=True):
        assert a["views"] == b["views"]
        assert max(abs(x - y) for x, y in zip(a["recon_ratio"], b["recon_ratio"],
                                              strict=True)) < 1e-6


def test_online_training_over_ros_resumes(nodes, tmp_path):
    nodes.start("sim", "ros-sim", "--plant", "RT1", *SIM_QUIET)
    run = tmp_path / "run"
    train = ("ros-node", "--train", "--preset", "tiny", "--out", str(run))
    log = nodes.run("train1", *train, "--iterations", "4")
    assert "4 iterations" in log and (run / "checkpoint.pt").is_file()
    log = nodes.run("train2", *train, "--iterations", "8", "--resume")
    assert "8 iterations" in log
    assert "plant RT2" in nodes.log("sim") or "plant RT3" in nodes.log("sim")
