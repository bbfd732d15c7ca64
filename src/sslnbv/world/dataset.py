"""Pre-collected datasets (the real-robot path): every candidate view of plant poses.

Layout (docs/dataset-format.md)::

    DIR/views.json                        candidate poses, position + quaternion xyzw
    DIR/dataset.json                      scenario, delta, voxel size (ours; optional)
    DIR/<plant>/<pose>/view_<i>.ply       one processed cloud per candidate view
    DIR/<plant>/<pose>/ground_truth.ply   optional; else merged from all views

Captures from a real robot in this layout replay exactly like simulated ones.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path

import numpy as np

from sslnbv.geometry.cloud import write_ply
from sslnbv.world.plants import plant_label
from sslnbv.world.scenarios import Placement, Scenario, write_views_file
from sslnbv.world.sources import ViewSource


def collect_dataset(out_dir: Path, scenario: Scenario,
                    sources: dict[tuple[str, str], ViewSource],
                    progress: Callable[[], None] | None = None) -> Path:
    """Write every candidate view of every (plant, placement-label) source to ``out_dir``
    (a mesh file's plant under its file name's stem, see :func:`plant_label`);
    ``progress()`` is called after each view."""
    out_dir = Path(out_dir)
    plants = {p for p, _ in sources}
    labels = {plant_label(p) for p in plants}
    if len(labels) < len(plants):
        raise ValueError(f"two plants share a name in the dataset layout: {sorted(plants)}; "
                         "give the mesh files different names")
    out_dir.mkdir(parents=True, exist_ok=True)
    write_views_file(out_dir / "views.json", scenario.candidates())
    meta = {"scenario": scenario.name, "delta_m": scenario.delta_m,
            "voxel_size_m": scenario.processing.voxel_size_m, "n_views": scenario.n_views,
            "plants": sorted(labels)}
    (out_dir / "dataset.json").write_text(json.dumps(meta, indent=1))
    for (plant, label), source in sources.items():
        d = out_dir / plant_label(plant) / label
        for i in range(len(source.candidates)):
            write_ply(d / f"view_{i}.ply", source.capture(i))
            if progress is not None:
                progress()
        gt = source.ground_truth()
        if gt is not None and not scenario.ground_truth_from_views:
            write_ply(d / "ground_truth.ply", gt)
    return out_dir


def default_placements(scenario: Scenario, n_poses: int, rng: np.random.Generator
                       ) -> list[Placement]:
    """Placements to collect: RW's four fixed rotations, else ``n_poses`` random ones."""
    if scenario.offset_range_m == 0 and len(scenario.rotations_deg) <= n_poses:
        return scenario.placements()
    return [scenario.sample_placement(rng) for _ in range(n_poses)]


def read_dataset_meta(root: Path) -> dict:
    """``dataset.json`` of a dataset, or {} for a foreign dataset without one."""
    path = Path(root) / "dataset.json"
    if not Path(root).is_dir():
        raise FileNotFoundError(f"dataset folder {root} does not exist: check the dataset path, or "
                                f"write one with `sslnbv collect`")
    if not (Path(root) / "views.json").is_file():
        raise FileNotFoundError(f"{root} is not a dataset: views.json is missing")
    return json.loads(path.read_text()) if path.is_file() else {}
