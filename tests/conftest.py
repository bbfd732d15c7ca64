"""Shared fixtures: a small camera and the procedural toy plant keep the suite fast."""

from __future__ import annotations

import shutil
import subprocess
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import trimesh
from typer.testing import CliRunner

import sslnbv.cli.commands  # noqa: F401 - registers the commands
from sslnbv.cli import app
from sslnbv.env.cycle import ReconstructionCycle
from sslnbv.geometry.camera import CameraIntrinsics
from sslnbv.world.ground_truth import ground_truth_cloud
from sslnbv.world.mesh import toy_plant
from sslnbv.world.scenarios import Placement, get_scenario
from sslnbv.world.sources import SimulatedSource

SMALL_CAMERA = CameraIntrinsics(width_px=160, height_px=120)


@pytest.fixture(autouse=True)
def _one_torch_thread():
    """Tiny nets run faster on one thread, and the test machine is shared."""
    import torch

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


@pytest.fixture(scope="session")
def toy():
    return toy_plant(n_leaves=12, height_m=0.45, seed=1)


@pytest.fixture(scope="session")
def toy_objs(tmp_path_factory):
    """Two different toy plants as OBJ files: external meshes stand in for plant ids."""
    import trimesh

    d = tmp_path_factory.mktemp("plants")
    paths = []
    for seed in (1, 2):
        p = toy_plant(n_leaves=10, height_m=0.4, seed=seed)
        path = d / f"toy{seed}.obj"
        trimesh.Trimesh(p.vertices, p.triangles, process=False).export(path)
        paths.append(str(path))
    return paths


@pytest.fixture(scope="session")
def toy_gt(toy):
    return ground_truth_cloud(toy)


@pytest.fixture(scope="session")
def small_s1():
    return replace(get_scenario("s1"), camera=SMALL_CAMERA)


@pytest.fixture
def make_cycle(toy, toy_gt, small_s1):
    """A function (seed, placement=None) -> a fresh cycle of the toy plant on small S1."""

    def make(seed: int = 0, placement: Placement | None = None) -> ReconstructionCycle:
        rng = np.random.default_rng(seed)
        place = placement or small_s1.sample_placement(rng)
        return ReconstructionCycle(SimulatedSource(toy, small_s1, place, rng, toy_gt), 10)

    return make


# -- the command line, as a user meets it (test_robustness, test_reliability) ----------------
runner = CliRunner()


def invoke(*args: object) -> tuple[int, str]:
    result = runner.invoke(app, [str(a) for a in args])
    return result.exit_code, result.output


def assert_one_line_error(code: int, out: str, *needles: str) -> None:
    assert code == 2, out
    lines = [line for line in out.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: "), out
    for needle in needles:
        assert needle in lines[0], out


TRAIN = ("train", "--preset", "tiny", "--plants", "toy", "--iterations", "2")


@pytest.fixture(scope="session")
def tiny_run(tmp_path_factory):
    """A finished tiny SSL-NBV run on the toy plant (S1's 33 views); read it, or copy it
    (``run_copy``) to change it."""
    run = tmp_path_factory.mktemp("runs") / "run"
    code, out = invoke(*TRAIN, "--out", run)
    assert code == 0, out
    return run


@pytest.fixture
def run_copy(tiny_run, tmp_path):
    return shutil.copytree(tiny_run, tmp_path / "run")


@contextmanager
def held_elsewhere(path: Path) -> Iterator[int]:
    """``path`` held by another process (``files.held_directory``) while the block runs;
    yields that process's pid."""
    holder = subprocess.Popen(
        [sys.executable, "-c", "import sys\nfrom sslnbv.files import held_directory\n"
         f"with held_directory({str(path)!r}):\n    print('held', flush=True)\n"
         "    sys.stdin.read()"],
        stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout is not None and holder.stdout.readline().strip() == "held"
        yield holder.pid
    finally:
        holder.communicate("")


@pytest.fixture(scope="module")
def metre_obj(tmp_path_factory):
    """A toy plant 0.16 m tall written as an OBJ in metres (read as mm, it is tiny)."""
    p = toy_plant(n_leaves=8, height_m=0.16, seed=3)
    path = tmp_path_factory.mktemp("mesh") / "metre.obj"
    trimesh.Trimesh(p.vertices, p.triangles, process=False).export(path)
    return path
