"""Building cycles: a plant at a placement in a scenario, simulated or replayed."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from sslnbv.env.cycle import (
    CycleState,
    ReconstructionCycle,
    organ_weight_table,
    target_index,
    view_lines,
)
from sslnbv.geometry.cloud import write_ply
from sslnbv.geometry.metrics import get_label
from sslnbv.spec import Spec, floats, ints, items, option
from sslnbv.world.ground_truth import ground_truth_cloud, ground_truth_organs
from sslnbv.world.mesh import ORGANS, PlantMesh
from sslnbv.world.meshfile import UNIT_SCALE_M
from sslnbv.world.plants import plant_label
from sslnbv.world.robot import Sensor, SensorSource, load_sensor
from sslnbv.world.scenarios import Placement, Scenario
from sslnbv.world.segmenter import Segmentation, Segmenter, load_segmenter
from sslnbv.world.sources import DatasetSource, SimulatedSource, ViewSource


def load_plant_model(plant: str, units: str | None = None) -> PlantMesh:
    """A built-in plant id, ``toy``, or a mesh file (see :mod:`sslnbv.world.plants`)."""
    from sslnbv.world.plants import load_plant

    return load_plant(plant, units=units)


@dataclass
class CycleFactory:
    """Makes reconstruction cycles of a scenario on a set of plants.

    Called with a generator it draws a plant and a placement at random (section 2.2: a
    new random plant and pose for every cycle). With ``dataset`` set, views are replayed
    from pre-collected captures instead of being simulated; with ``sensor`` set (a driver
    of :mod:`sslnbv.world.robot` or its ``module:factory`` spec) they are captured by it.
    ``label`` is the IG label its cycles measure (:data:`sslnbv.geometry.metrics.LABELS`),
    ``organ_weights`` how it weights a point by organ, ``target`` the organ a target
    label counts, and ``segmentation`` which segmenter labels the organs of the captures
    for both (:class:`~sslnbv.env.cycle.ReconstructionCycle`).
    """

    scenario: Scenario
    plants: tuple[str, ...]
    dataset: Path | None = None
    units: str | None = None
    label: str = "share"
    sensor: Sensor | str | None = None
    organ_weights: dict[str, float] | None = None
    target: str | None = None
    segmentation: Segmentation = field(default_factory=Segmentation)
    _segmenter: Segmenter | None = field(default=None, repr=False)
    _meshes: dict[str, PlantMesh] = field(default_factory=dict, repr=False)
    _ground_truths: dict[str, tuple[np.ndarray, np.ndarray]] = field(default_factory=dict,
                                                                     repr=False)

    def __post_init__(self) -> None:
        if not self.plants:
            raise ValueError("a cycle factory needs at least one plant")
        if self.units is not None and self.units not in UNIT_SCALE_M:
            raise ValueError(f"units must be one of {', '.join(UNIT_SCALE_M)}, got "
                             f"{self.units!r}")
        get_label(self.label)  # an unknown label fails here, before any plant is built
        organ_weight_table(self.organ_weights)  # and so does an unknown organ
        target_index(self.target, self.label)  # and a target label without a target
        if isinstance(self.sensor, str):
            self.sensor = load_sensor(self.sensor, self.scenario)
        self.segmenter()  # a plug-in that does not load fails here

    def __getstate__(self) -> dict:
        """Pickled for worker processes without the loaded segmenter: a plug-in's class
        need not pickle, each process loads its own (:meth:`segmenter`)."""
        return {**self.__dict__, "_segmenter": None}

    def segmenter(self) -> Segmenter:
        """The segmenter of :attr:`segmentation`, loaded once per process."""
        if self._segmenter is None:
            self._segmenter = load_segmenter(self.segmentation, self.scenario, self.target)
        return self._segmenter

    def _cycle(self, source: ViewSource, segment_seed: int = 0) -> ReconstructionCycle:
        return ReconstructionCycle(source, self.scenario.n_views, self.label,
                                   self.organ_weights, self.target, self.segmenter(),
                                   segment_seed)

    def __call__(self, rng: np.random.Generator) -> ReconstructionCycle:
        plant = str(rng.choice(self.plants))
        if self.dataset is not None:
            placement = str(rng.choice(dataset_placements(self.dataset, plant)))
            return self.replay(plant, placement)
        return self.simulate(plant, self.scenario.sample_placement(rng), rng)

    def simulate(self, plant: str, placement, rng: np.random.Generator) -> ReconstructionCycle:
        """A cycle of ``plant`` at ``placement`` (a :class:`Placement`): simulated, or on
        the sensor where one is plugged in. The segmenter's generator is spawned from
        ``rng``, leaving its draws (the sensor's noise) as they were."""
        seed = int(rng.spawn(1)[0].integers(2**63))
        return self._cycle(self.source(plant, placement, rng), seed)

    def source(self, plant: str, placement, rng: np.random.Generator) -> ViewSource:
        if self.sensor is not None:
            assert not isinstance(self.sensor, str)  # loaded in __post_init__
            return SensorSource(self.sensor, self.scenario, plant=plant, placement=placement,
                                rng=rng)
        mesh = self.mesh(plant)
        if self.scenario.ground_truth_from_views:
            return SimulatedSource(mesh, self.scenario, placement, rng)
        if plant not in self._ground_truths:
            voxel_m = self.scenario.processing.voxel_size_m
            gt = ground_truth_cloud(mesh, voxel_m)
            self._ground_truths[plant] = (gt, ground_truth_organs(mesh, gt, voxel_m))
        return SimulatedSource(mesh, self.scenario, placement, rng, *self._ground_truths[plant])

    def replay(self, plant: str, placement: str) -> ReconstructionCycle:
        assert self.dataset is not None
        return self._cycle(DatasetSource(self.dataset, plant, placement, self.scenario))

    def mesh(self, plant: str) -> PlantMesh:
        if plant not in self._meshes:
            mesh = load_plant_model(plant, self.units)
            self._check_size(plant, mesh)  # before its ground truth is sampled
            self._meshes[plant] = mesh
        return self._meshes[plant]

    def _check_size(self, plant: str, mesh: PlantMesh) -> None:
        """Refuse a plant larger than the scenario's workspace: its points outside it are
        cropped from every view, and sampling its surface at the scenario's voxel size
        (P^o) could take more memory than the machine has. Most often a file in
        millimetres read as metres."""
        lo, hi = self.scenario.workspace_bounds_m
        size = np.ptp(mesh.vertices, axis=0)
        v = mesh.vertices[mesh.triangles]
        area = 0.5 * float(np.linalg.norm(np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0]),
                                          axis=1).sum())
        samples = area * GROUND_TRUTH_SAMPLES / self.scenario.processing.voxel_size_m ** 2
        if size.max() <= OVERSIZE * float(np.max(hi - lo)) and samples <= MAX_SURFACE_SAMPLES:
            return
        units = mesh.meta.get("units", "") if mesh.meta else ""
        why = (f"more than {OVERSIZE:g} times the workspace {_dims(hi - lo)} m of scenario "
               f"{self.scenario.name}" if size.max() > OVERSIZE * float(np.max(hi - lo)) else
               f"{area:.3g} m2 of surface, {samples:.2g} ground-truth samples at its voxel "
               f"size, more than the memory budget of {MAX_SURFACE_SAMPLES:.0g}")
        raise ValueError(f"plant {plant!r} measures {_dims(size)} m"
                         + (f" (units {units})" if units else "") + f", {why}: if the file "
                         "is in millimetres, load it with units='mm'; else scale the model "
                         "to the plant's size")

    def check_plants(self, placement: Placement | None = None,
                     reads_organs: tuple[str, ...] = ()) -> None:
        """Fail before a run when a plant yields no points in any view: wrong units, a
        plant outside the workspace, a camera that sees nothing. Simulated at
        ``placement`` (default: the nominal one), or the first pose of the dataset; the
        views are captured until one sees points. With a target, or ``reads_organs`` (a
        network's organ channels), also where the segmenter cannot label a capture."""
        carried: dict[str, set[str]] = {}
        for plant in self.plants:
            source = self._probe(plant, placement)
            seen = next((v for v in range(len(source.candidates)) if len(source.capture(v))),
                        None)
            if seen is None:
                if self.sensor is not None and isinstance(source, SensorSource):
                    raise ValueError(self._no_sensor_points(source))
                raise ValueError(self._no_points(plant, len(source.candidates)))
            if self.target is not None:
                carried[plant] = self._check_segmentable(plant, source, seen)
            elif reads_organs:
                self._check_segmentable(plant, source, seen, "the network's input_organs "
                                        + ",".join(reads_organs))
        if carried and not any(self.target in organs for organs in carried.values()):
            have = sorted({o for organs in carried.values() for o in organs}, key=ORGANS.index)
            raise ValueError(f"target {self.target}: none of the plants "
                             f"{', '.join(self.plants)} carries it (they carry "
                             f"{', '.join(have)}): target one of those, or choose plants "
                             f"with {self.target}")

    def _check_segmentable(self, plant: str, source: ViewSource, view: int,
                           why: str | None = None) -> set[str]:
        """The organs ``plant``'s ground truth carries (every organ where it is unknown),
        after checking that the segmenter labels a capture of ``source`` at ``view``
        (needed for ``why``: default the target)."""
        cycle = self._cycle(source)
        if cycle.segmentation(view) is None:
            raise ValueError(f"{why or f'target {self.target}'}: segmenter "
                             f"{self.segmentation.segmenter} cannot label the captures of "
                             f"{plant} (the simulated one knows the organs of simulated "
                             f"plants only, not of a dataset's or a sensor's): plug in a "
                             f"model (segmenter module:factory, docs: semantic.md)")
        organs = cycle.ground_truth_organs
        return set(ORGANS) if organs is None else {ORGANS[k] for k in np.unique(organs)}

    @staticmethod
    def _no_sensor_points(source: SensorSource) -> str:
        """The driver's own words where its captures all failed: no units or plant file
        is involved."""
        n = len(source.candidates)
        if source.failures:
            return (f"sensor plug-in {source.name} gave no points in any of the {n} views: "
                    f"every capture failed ({len(source.failures)} of them), the last with "
                    f"{source.failures[-1]} (the driver's error, not sslnbv's)")
        return (f"sensor plug-in {source.name} gave no points in any of the {n} views: its "
                f"capture() returned only empty frames; check the driver and its camera")

    def _probe(self, plant: str, placement: Placement | None) -> ViewSource:
        if self.dataset is not None:
            first = dataset_placements(self.dataset, plant)[0]
            return DatasetSource(self.dataset, plant, first, self.scenario)
        nominal = Placement(self.scenario.plant_base_m, 0.0)
        return self.source(plant, placement or nominal, np.random.default_rng(0))

    def _no_points(self, plant: str, n_views: int) -> str:
        lo, hi = self.scenario.workspace_bounds_m
        where = f"dataset {self.dataset}" if self.dataset else f"scenario {self.scenario.name}"
        size = "" if self.dataset else \
            f"it measures {_dims(np.ptp(self.mesh(plant).vertices, axis=0))} m, "
        return (f"plant {plant!r} yields no points in any of the {n_views} views of {where}: "
                f"{size}the workspace {_dims(hi - lo)} m, from ({_dims(lo, ', ')}) to "
                f"({_dims(hi, ', ')}); "
                f"check units (m or mm), the plant's placement and the camera")


OVERSIZE = 3.0
"""A plant may exceed its scenario's workspace (leaves reach out of it) by this factor at
most: beyond, it is no plant of the scenario (most often a file in mm read as m)."""
GROUND_TRUTH_SAMPLES = 6.0
"""Surface samples per voxel area drawn for P^o (:func:`~sslnbv.world.ground_truth.
ground_truth_cloud`)."""
MAX_SURFACE_SAMPLES = 5e7
"""The memory budget of a plant's P^o: surface samples (24 bytes each, and a k-d tree)."""


def _dims(v: np.ndarray, sep: str = " x ") -> str:
    return sep.join(f"{x:.3g}" for x in v)


def dataset_placements(root: Path, plant: str) -> list[str]:
    """The placement directories a dataset holds for ``plant``."""
    if not Path(root).is_dir():
        raise FileNotFoundError(f"dataset folder {root} does not exist: check the dataset path, or "
                                f"write one with `sslnbv collect`")
    d = Path(root) / plant_label(plant)
    found = sorted(p.name for p in d.iterdir() if p.is_dir()) if d.is_dir() else []
    if not found:
        raise FileNotFoundError(f"dataset {root} has no captures of plant {plant!r}")
    return found


@dataclass(frozen=True)
class Scan(Spec):
    """One plant captured at chosen candidate views, in order (``sslnbv scan``)."""

    plant: str = option()
    """Built-in id (T3) or a mesh file."""
    views: tuple[int, ...] = option(parse=ints)
    """Candidate view indices, e.g. 0,11,22."""
    pose: tuple[float, ...] = option((0.0, 0.0, 0.0), parse=floats)
    """Plant pose DX,DY,THETA_DEG: moved (m) and turned (degrees) from the scenario's base."""
    seed: int = option(0, low=0)
    """Seed of the sensor noise (RW)."""
    units: str | None = None
    """m or mm, where a mesh file does not say."""
    sensor: str | None = None
    """A robot instead of the simulator: module:factory or file.py:factory."""

    def __post_init__(self) -> None:
        super().__post_init__()
        if len(self.pose) != 3:
            raise ValueError(f"pose needs DX,DY,THETA_DEG, e.g. 0.02,-0.04,40; got {self.pose}")
        if not self.views:
            raise ValueError("views needs at least one view index")


def scan_views(scenario: Scenario, scan: Scan, out: Path | None = None) -> CycleState:
    """The cycle of ``scan`` in ``scenario``; its state after the last view (its fused
    cloud also written to the PLY file ``out`` where given)."""
    if out is not None and Path(out).is_dir():
        raise IsADirectoryError(f"out {out} is a folder; give a PLY file name")
    bad = [v for v in scan.views if not 0 <= v < scenario.n_candidates]
    if bad:
        raise ValueError(f"views {','.join(map(str, bad))} out of range: the scenario has "
                         f"views 0..{scenario.n_candidates - 1}")
    base = np.asarray(scenario.plant_base_m)
    dx, dy, theta = scan.pose
    placement = Placement((base[0] + dx, base[1] + dy, base[2]), theta)
    factory = CycleFactory(scenario, (scan.plant,), units=scan.units, sensor=scan.sensor)
    factory.check_plants(placement)
    cycle = factory.simulate(scan.plant, placement, np.random.default_rng(scan.seed))
    state = cycle.reset(scan.views[0])
    for v in scan.views[1:]:
        state = cycle.step(v)
    if out is not None:
        write_ply(out, state.accumulated)
    return state


def scan_result(state: CycleState) -> dict:
    """A scan's state as JSON: its points and each view's IG and R (``sslnbv scan``)."""
    return {"points": len(state.accumulated), "ig": [round(g, 6) for g in state.ig],
            "recon_ratio": [round(x, 6) for x in state.recon_ratio]}


def scan_lines(state: CycleState) -> list[str]:
    """A scan's state for a reader: a line per view, then the fused cloud's size."""
    heads = [f"view {v:3d}: " for v in state.history]
    return [*view_lines(heads, state.ig, state.recon_ratio),
            f"fused cloud: {len(state.accumulated)} points"]


@dataclass(frozen=True)
class Collect(Spec):
    """What :func:`collect_plants` captures (``sslnbv collect``)."""

    plants: tuple[str, ...] = option(parse=items)
    """Plants, e.g. T1,T2 or meshes."""
    poses: int = option(4, low=1)
    """Random plant poses per plant."""
    seed: int = option(0, low=0)
    """Seed of the run."""
    units: str | None = None
    """m or mm, where a mesh file does not say."""


def collect_plants(scenario: Scenario, collect: Collect, out_dir: Path) -> int:
    """Write the dataset ``out_dir`` of every candidate view of ``collect.poses`` random
    poses of each plant (``sslnbv collect``); the number of plant poses."""
    from sslnbv.files import held_directory
    from sslnbv.progress import progress_bar
    from sslnbv.world.dataset import collect_dataset, default_placements

    rng = np.random.default_rng(collect.seed)
    factory = CycleFactory(scenario, collect.plants, units=collect.units)
    with held_directory(out_dir):
        factory.check_plants()
        sources = {}
        for plant in factory.plants:
            name = Path(plant).stem if Path(plant).suffix else plant
            for placement in default_placements(scenario, collect.poses, rng):
                sources[(name, placement.label())] = factory.source(plant, placement, rng)
        with progress_bar("collecting views", len(sources) * scenario.n_candidates) as bar:
            collect_dataset(out_dir, scenario, sources, progress=bar)
    return len(sources)
