"""Issue 37: SIGKILL at random points (seeded) of ``train``, ``evaluate`` and ``experiment``,
three times each, every kill followed by a rerun into the same directory: the results
equal an uninterrupted run's.

The kills of one command are chained (kill, rerun, kill the rerun, ...; the last rerun
runs to its end), so the three land at different points of one run and the test costs
about two runs of each command. ``train`` and ``evaluate`` are killed a seeded random
number of metrics rows / journal records into the work, ``experiment`` a seeded random
share of an uninterrupted run's time after its start.
"""

from __future__ import annotations

import csv
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
import torch

from sslnbv.learning.checkpoint import load_checkpoint

pytestmark = pytest.mark.slow

SRC = Path(__file__).resolve().parents[1] / "src"
ENV = {**os.environ, "PYTHONPATH": os.pathsep.join([str(SRC), os.environ.get("PYTHONPATH", "")]),
       "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
KILLS = 3


def _cli(*args: object) -> list[str]:
    return [sys.executable, "-m", "sslnbv", *map(str, args)]


def _run(cmd: list[str]) -> float:
    """Run ``cmd`` to its end; its wall time."""
    t0 = time.perf_counter()
    done = subprocess.run(cmd, env=ENV, capture_output=True, text=True, timeout=900)
    assert done.returncode == 0, done.stderr[-3000:]
    return time.perf_counter() - t0


def _kill_and_rerun(first: list[str], rerun: Callable[[], list[str]], reference_s: float,
                    rng: np.random.Generator,
                    progress: Callable[[], int] | None = None) -> list[str]:
    """Start ``first``; SIGKILL it at a random point; start ``rerun()`` (a command chosen
    after the kill) and kill it too, :data:`KILLS` times in all; then run a last rerun to
    its end. A random point: where ``progress()`` (rows, records) has grown by 1-3 since the
    start, then up to 0.3 s more; without ``progress``, a random 20-40 % of
    ``reference_s``. Returns where each kill landed."""
    landed, cmd = [], first
    for _ in range(KILLS):
        proc = subprocess.Popen(cmd, env=ENV, stdout=subprocess.DEVNULL,
                                stderr=subprocess.PIPE, text=True)
        if progress is None:
            deadline, target = time.perf_counter() + rng.uniform(0.2, 0.4) * reference_s, 0
        else:
            deadline = time.perf_counter() + 2 * reference_s
            target = progress() + int(rng.integers(1, 4))
        while proc.poll() is None and time.perf_counter() < deadline and (
                progress is None or progress() < target):
            time.sleep(0.02)
        time.sleep(float(rng.uniform(0, 0.3)) if progress is not None else 0)
        if proc.poll() is None:
            proc.send_signal(signal.SIGKILL)
            proc.wait()
            landed.append(f"progress {progress()}" if progress else "time")
        else:  # it ended before its kill: the rerun below starts from a finished run
            assert proc.returncode == 0, proc.stderr.read()[-3000:] if proc.stderr else ""
        if proc.stderr:
            proc.stderr.close()
        cmd = rerun()
    _run(cmd)
    assert len(landed) == KILLS, f"only {len(landed)} of the kills landed: {landed}"
    return landed


def _lines(path: Path) -> int:
    try:
        return len(path.read_bytes().splitlines())
    except OSError:
        return 0


def _cycles(path: Path) -> list[list[str]]:
    """Rows of a runs.csv without its timing column."""
    with open(path, newline="") as fh:
        rows = list(csv.reader(fh))
    at = rows[0].index("plan_time_s")
    return [r[:at] + r[at + 1:] for r in rows]


def _metrics(path: Path) -> list[dict[str, str]]:
    with open(path, newline="") as fh:
        return [{k: v for k, v in row.items() if k != "wall_time_s"}
                for row in csv.DictReader(fh)]


def _same_network(a: Path, b: Path) -> None:
    ca, cb = load_checkpoint(a), load_checkpoint(b)
    assert ca["iteration"] == cb["iteration"] and ca["annotations"] == cb["annotations"]
    assert ca["model"].keys() == cb["model"].keys()
    for k in ca["model"]:
        assert torch.equal(ca["model"][k], cb["model"][k]), k


def test_train_killed_three_times_ends_as_an_uninterrupted_run(tmp_path):
    # long enough that three kills, each up to 3 rows and 0.3 s past its mark, all land
    args = ("train", "--preset", "tiny", "--plants", "toy", "--iterations", "90", "--seed", "4")
    ref = tmp_path / "ref"
    reference_s = _run(_cli(*args, "--out", ref))
    run = tmp_path / "run"

    def rerun() -> list[str]:  # what `sslnbv experiment` does: resume, else start again
        mode = "--resume" if (run / "checkpoint.pt").is_file() else "--overwrite"
        return _cli(*args, mode, "--out", run)

    _kill_and_rerun(_cli(*args, "--out", run), rerun, reference_s, np.random.default_rng(371),
                    lambda: _lines(run / "metrics.csv"))
    _same_network(ref / "checkpoint.pt", run / "checkpoint.pt")
    assert _metrics(ref / "metrics.csv") == _metrics(run / "metrics.csv")
    assert not list(run.glob(".replaced-*")) and not list(run.glob(".*.tmp-*"))


def test_evaluate_killed_three_times_ends_as_an_uninterrupted_run(tmp_path):
    # enough cycles that three kills, each up to 3 records and 0.3 s past its mark, all land
    args = ("evaluate", "--planner", "random", "--plants", "toy", "--reps", "30",
            "--workers", "1", "--seed", "5")
    ref = tmp_path / "ref"
    reference_s = _run(_cli(*args, "--out", ref))
    out = tmp_path / "E"
    cmd = _cli(*args, "--out", out)
    _kill_and_rerun(cmd, lambda: cmd, reference_s, np.random.default_rng(372),
                    lambda: _lines(out / "records.jsonl"))
    assert _cycles(ref / "runs.csv") == _cycles(out / "runs.csv")
    assert len((out / "records.jsonl").read_text().splitlines()) == 1 + 30  # no duplicate


EXPERIMENT = """
import sys
from dataclasses import replace
from pathlib import Path

from sslnbv.geometry.camera import CameraIntrinsics
from sslnbv.ray_support import Execution
from sslnbv.studies import experiment
from sslnbv.world.scenarios import get_scenario

plants = tuple(sys.argv[2:4])
world = replace(get_scenario("s1"), camera=CameraIntrinsics(160, 120), plants=plants,
                folds=((plants[0],),))
# the tiny budget with one baseline and the two learned methods: Figs. 8's stage included
experiment.BUDGETS["tiny"] = replace(experiment.BUDGETS["tiny"], baselines=("random",),
                                     methods=("sslnbv", "pcnbv"))
experiment.run_experiment(experiment.Experiment("s1", "tiny", seed=3,
                                                execution=Execution(workers=1)),
                          Path(sys.argv[1]), world)
"""


def test_experiment_killed_three_times_ends_as_an_uninterrupted_run(tmp_path, toy_objs):
    script = tmp_path / "experiment.py"
    script.write_text(EXPERIMENT)

    def cmd(out: Path) -> list[str]:
        return [sys.executable, str(script), str(out), *toy_objs]

    ref, out = tmp_path / "ref", tmp_path / "X"
    reference_s = _run(cmd(ref))
    _kill_and_rerun(cmd(out), lambda: cmd(out), reference_s, np.random.default_rng(373))
    evals = sorted(p.name for p in (ref / "eval").iterdir())
    assert evals == sorted(p.name for p in (out / "eval").iterdir())
    for name in evals:
        assert _cycles(ref / "eval" / name / "runs.csv") == _cycles(
            out / "eval" / name / "runs.csv"), name
    for method in ("sslnbv", "pcnbv"):
        _same_network(ref / "fold1" / method / "checkpoint.pt",
                      out / "fold1" / method / "checkpoint.pt")
    assert (out / "report.md").is_file()
