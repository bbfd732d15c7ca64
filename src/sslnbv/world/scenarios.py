"""Candidate view sets and plant placement of the paper's scenarios (sections 2.2.1, 2.2.2).

Candidate index convention for the cylinder scenarios: ``index = angle * n_heights + height``
(angles a1..a11 and heights h1..h3 zero-based), so S1's view a4h2 is index 3 * 3 + 1 = 10.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field, replace
from functools import cached_property
from pathlib import Path

import numpy as np

from sslnbv.geometry.camera import CameraIntrinsics
from sslnbv.geometry.pose import Pose, look_at
from sslnbv.spec import Spec
from sslnbv.world.sensor import NoiseModel, Processing


@dataclass(frozen=True)
class Placement:
    """Where a plant stands in one cycle: offset of its base and rotation about z."""

    offset_m: tuple[float, float, float]
    theta_deg: float

    def label(self) -> str:
        """A file-name friendly id, e.g. ``dx0.02_dy-0.10_th140``."""
        dx, dy, _ = self.offset_m
        return f"dx{dx:+.3f}_dy{dy:+.3f}_th{self.theta_deg:03.0f}"


@dataclass(frozen=True)
class Scenario:
    """One experiment's world: candidates C, camera, processing and plant placement.

    Defaults are S1 (section 2.2.1); :data:`SCENARIOS` holds S1, S2 and RW as overrides.
    """

    name: str = "s1"
    """Scenario id."""
    radius_m: float = 0.6
    """Cylinder radius of the candidate views."""
    heights_m: tuple[float, ...] = (0.04, 0.25, 0.46)
    """View heights h1..h3."""
    angles_deg: tuple[float, ...] = tuple(np.linspace(0.0, 360.0, 11, endpoint=False))
    """View angles a1..a11 around the plant axis."""
    max_pitch_deg: float = 0.0
    """Tilt of the lowest ring of views upwards and of the highest downwards, the rings
    between tilted linearly (ours, S1-99 and S1-297; 0: every view level, the paper's)."""
    axis_xy_m: tuple[float, float] = (0.0, 0.0)
    """The vertical axis the views face."""
    plant_base_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """Nominal position of the plant's base."""
    offset_range_m: float = 0.1
    """dx, dy ~ U(-range, range) ..."""
    offset_step_m: float = 0.02
    """... on a grid of this step."""
    rotations_deg: tuple[float, ...] = tuple(range(0, 360, 20))
    """Rotations theta drawn uniformly from this set."""
    n_views: int = 10
    """Views n of one reconstruction cycle (start view included)."""
    delta_m: float = 0.003
    """Threshold delta of Eq. (2) and of the reconstruction ratio."""
    camera: CameraIntrinsics = field(default_factory=CameraIntrinsics)
    """The simulated depth camera."""
    processing: Processing = field(default_factory=Processing)
    """Point-cloud processing after capture."""
    noise: NoiseModel | None = None
    """Sensor noise (RW only)."""
    ground_truth_from_views: bool = False
    """RW: approximate P^o by merging all filtered views (no model available)."""
    plants: tuple[str, ...] = tuple(f"T{i}" for i in range(1, 11))
    """Plants of the experiment."""
    folds: tuple[tuple[str, ...], ...] = (
        ("T3", "T8"), ("T4", "T6"), ("T5", "T9"), ("T1", "T7"), ("T2", "T10"))
    """Test sets of the K-fold cross-validation."""
    custom_views: tuple[Pose, ...] = ()
    """A custom candidate set (replaces the cylinder when given)."""

    @property
    def grid_shape(self) -> tuple[int, int] | None:
        """(n_angles, n_heights) for cylinder scenarios, None for custom candidate sets."""
        return None if self.custom_views else (len(self.angles_deg), len(self.heights_m))

    def grid_for(self, candidates: tuple[Pose, ...]) -> tuple[int, int] | None:
        """:attr:`grid_shape` where it fits ``candidates`` (a dataset's own views), else None."""
        grid = self.grid_shape
        return grid if grid and grid[0] * grid[1] == len(candidates) else None

    @property
    def n_candidates(self) -> int:
        return len(self.candidates())

    @property
    def workspace_bounds_m(self) -> tuple[np.ndarray, np.ndarray]:
        """(lo, hi) corners of the box any plant placement of the scenario fits in
        (plants up to 0.7 m tall and 0.25 m in radius); the Voxel-NBV map covers it."""
        reach = self.offset_range_m + 0.25
        base = np.asarray(self.plant_base_m)
        return base - np.array([reach, reach, 0.02]), base + np.array([reach, reach, 0.7])

    def test_plants(self, fold: int) -> tuple[str, ...]:
        """Test set of a cross-validation fold (1-based, as in the paper)."""
        if not 1 <= fold <= len(self.folds):
            raise ValueError(f"fold {fold} does not exist: {self.name} has folds "
                             f"1..{len(self.folds)}")
        return self.folds[fold - 1]

    def training_plants(self, fold: int) -> tuple[str, ...]:
        """Every plant of the scenario not in the fold's test set: the test plants are
        never seen in training (section 2.2.1)."""
        test = set(self.test_plants(fold))
        return tuple(p for p in self.plants if p not in test)

    def candidates(self) -> tuple[Pose, ...]:
        """The candidate set C, in the index convention of this module."""
        return self.custom_views or self._cylinder_views

    @cached_property
    def _cylinder_views(self) -> tuple[Pose, ...]:
        """The views on the cylinder, computed once per scenario (a cycle, a planner and
        every check ask for them; ``replace`` makes a new scenario)."""
        ax, ay = self.axis_xy_m
        rise = self.radius_m * np.tan(np.radians(self.pitches_deg))
        poses = []
        for a in self.angles_deg:
            for h, up in zip(self.heights_m, rise, strict=True):
                eye = np.array([ax + self.radius_m * np.cos(np.radians(a)),
                                ay + self.radius_m * np.sin(np.radians(a)), h])
                poses.append(look_at(eye, np.array([ax, ay, h + up])))
        return tuple(poses)

    @property
    def pitches_deg(self) -> np.ndarray:
        """(n_heights,) upward tilt of each ring of views: ``+max_pitch_deg`` at the lowest
        height to ``-max_pitch_deg`` at the highest (all 0 for the paper's scenarios)."""
        return np.linspace(self.max_pitch_deg, -self.max_pitch_deg, len(self.heights_m))

    def placements(self) -> list[Placement]:
        """Every placement the scenario can draw (its offset grid x rotations)."""
        steps = self._offset_steps()
        bx, by, bz = self.plant_base_m
        return [Placement((bx + float(dx), by + float(dy), bz), float(th))
                for dx in steps for dy in steps for th in self.rotations_deg]

    def sample_placement(self, rng: np.random.Generator) -> Placement:
        """A random plant placement (dx, dy on the offset grid, theta from the rotations)."""
        bx, by, bz = self.plant_base_m
        dx, dy = rng.choice(self._offset_steps(), size=2)
        return Placement((bx + float(dx), by + float(dy), bz),
                         float(rng.choice(self.rotations_deg)))

    def _offset_steps(self) -> np.ndarray:
        if self.offset_range_m <= 0:
            return np.zeros(1)
        n = int(round(2 * self.offset_range_m / self.offset_step_m))
        return np.round(np.linspace(-self.offset_range_m, self.offset_range_m, n + 1), 6)

    def with_views_file(self, path: str | Path) -> Scenario:
        """This scenario with its candidates read from a file (see :func:`read_views_file`)."""
        return replace(self, custom_views=read_views_file(path))

    def with_views(self, views: int | None) -> Scenario:
        """This scenario with ``views`` views a cycle (None: its own ``n_views``)."""
        if views is None:
            return self
        if not 1 <= views <= self.n_candidates:
            raise ValueError(f"views must be between 1 and {self.n_candidates} (the "
                             f"scenario's candidates), got {views}")
        return replace(self, n_views=views)


def _rw() -> Scenario:
    # Its own plants, RT1-RT3 (older greenhouse tomatoes), so that no RW test plant was
    # seen by the S1 networks it starts from (paper section 2.2.3 fine-tunes S1's).
    # Robot frame: plant at (0.9, 0, 0.65); views on a semi-cylinder on the robot's side.
    angles = tuple(180.0 + a for a in np.linspace(-60.0, 60.0, 11))
    return Scenario(
        name="rw", radius_m=0.45, heights_m=(0.75, 1.0, 1.25), angles_deg=angles,
        axis_xy_m=(0.9, 0.0), plant_base_m=(0.9, 0.0, 0.65), offset_range_m=0.0,
        rotations_deg=(0.0, 90.0, 180.0, 270.0), n_views=15, delta_m=0.01,
        processing=Processing(voxel_size_m=0.01, range_m=(0.1, 1.0), sor_neighbors=20),
        noise=NoiseModel(), ground_truth_from_views=True,
        plants=("RT1", "RT2", "RT3"), folds=(("RT1",), ("RT2",), ("RT3",)),
    )


def _s1_finer(n_heights: int) -> Scenario:
    """S1 with 33 angles (every 10.9 deg) and ``n_heights`` rings from 0.04 to 0.46 m, the
    lowest tilted 20 deg up and the highest 20 deg down: 33 x 3 = 99 or 33 x 9 = 297
    candidates (ours; section 4.2.4 asks whether 33 are enough)."""
    return Scenario(name=f"s1-{33 * n_heights}",
                    heights_m=tuple(np.round(np.linspace(0.04, 0.46, n_heights), 4)),
                    angles_deg=tuple(np.linspace(0.0, 360.0, 33, endpoint=False)),
                    max_pitch_deg=20.0)


SCENARIOS: dict[str, Scenario] = {
    "s1": Scenario(),
    "s2": Scenario(name="s2", radius_m=0.5, offset_range_m=0.3, plants=("P1", "P2", "P3"),
                   folds=(("P1",), ("P2",), ("P3",))),
    "rw": _rw(),
    "s1-99": _s1_finer(3),
    "s1-297": _s1_finer(9),
}


def get_scenario(name: str, views_file: str | Path | None = None) -> Scenario:
    """A scenario by name (``s1``, ``s2``, ``rw``, ``s1-99``, ``s1-297``), optionally with
    custom candidates."""
    key = name.lower()
    if key not in SCENARIOS:
        raise ValueError(f"unknown scenario {name!r}; choose one of {', '.join(SCENARIOS)}")
    scenario = SCENARIOS[key]
    return scenario.with_views_file(views_file) if views_file else scenario


def read_views_file(path: str | Path) -> tuple[Pose, ...]:
    """Candidate poses from a file.

    Either JSON (a list of ``{"position": [x, y, z], "quaternion": [qx, qy, qz, qw]}`` or of
    7-number lists, or ``{"views": [...]}`` as in a dataset's ``views.json``, whose
    ``quaternion_order``, ``xyzw`` by default or ``wxyz``, is honoured and any other
    refused), or text with one pose per line: ``x y z qx qy qz qw`` (commas allowed, ``#``
    comments).
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"views file not found: {path}")
    text = path.read_text()
    if not text.strip():
        raise ValueError(f"views file {path} is empty: write one pose 'x y z qx qy qz qw' per "
                         f"line, or a JSON list of them")
    try:
        rows = _json_rows(json.loads(text)) if text.lstrip()[:1] in "[{" else _text_rows(text)
        poses = tuple(Pose(np.asarray(r[:3]), np.asarray(r[3:7])) for r in rows)
    except (ValueError, KeyError, TypeError, IndexError) as err:
        raise ValueError(f"{path}: bad pose ({err}); each view needs x y z qx qy qz qw "
                         f"(or its quaternion_order's)") from None
    if not poses:
        raise ValueError(f"{path}: no views found")
    return poses


QUATERNION_ORDERS = ("xyzw", "wxyz")
"""The orders a views file may declare its quaternions in (``quaternion_order``)."""


def _json_rows(data: object) -> list[list[float]]:
    items = data["views"] if isinstance(data, dict) else data
    order = data.get("quaternion_order", "xyzw") if isinstance(data, dict) else "xyzw"
    if order not in QUATERNION_ORDERS:
        raise ValueError(f"quaternion_order {order!r} is not one of "
                         f"{', '.join(QUATERNION_ORDERS)}")
    rows = []
    for item in items:  # type: ignore[union-attr]
        if isinstance(item, dict):
            row = [*item["position"], *item["quaternion"]]
        else:
            row = list(item)
        if len(row) != 7:
            raise ValueError(f"expected 7 numbers, got {len(row)}")
        row = [float(x) for x in row]
        if order == "wxyz":  # stored x y z qx qy qz qw
            row = [*row[:3], *row[4:7], row[3]]
        rows.append(row)
    return rows


def _text_rows(text: str) -> list[list[float]]:
    rows = []
    for line in text.splitlines():
        line = line.split("#")[0].replace(",", " ").strip()
        if line:
            row = [float(x) for x in line.split()]
            if len(row) != 7:
                raise ValueError(f"expected 7 numbers, got {len(row)} in {line!r}")
            rows.append(row)
    return rows


def write_views_file(path: str | Path, poses: tuple[Pose, ...] | list[Pose]) -> None:
    """Write candidate poses as the dataset's ``views.json``."""
    data = {"frame": "world", "quaternion_order": "xyzw",
            "views": [{"position": p.position_m.tolist(), "quaternion": p.quaternion_xyzw.tolist()}
                      for p in poses]}
    Path(path).write_text(json.dumps(data, indent=1))


@dataclass(frozen=True)
class WorldSpec(Spec):
    """The world of a command's cycles: a named scenario, optionally with its own
    candidate views."""

    scenario: str = "s1"
    """Scenario: s1, s2 or rw (paper section 2.2); s1-99 or s1-297 (S1 with finer angles
    and heights, rings tilted up and down)."""
    views_file: Path | None = None
    """Custom candidate set: one pose 'x y z qx qy qz qw' per line, or JSON."""

    def build(self) -> Scenario:
        return get_scenario(self.scenario, self.views_file)
