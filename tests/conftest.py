"""Shared fixtures: a small camera and the procedural toy plant keep the suite fast."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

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
