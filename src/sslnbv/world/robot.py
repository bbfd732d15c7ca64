"""The sensor protocol: how a robot with a depth camera (or the simulator) plugs in.

A driver implements two methods:

- ``move_to(pose)``: bring the camera to a :class:`~sslnbv.geometry.pose.Pose`
  (camera-to-world, optical frame, in the frame of the candidate views);
- ``capture()``: (n, 3) world-frame points; or a :class:`DepthFrame` (depth image,
  intrinsics and the pose it was really taken at), back-projected here; or a
  :class:`CloudFrame` (camera-frame points and that pose); ``None`` or an empty array for
  a dropped frame.

Two optional methods: ``begin_cycle(plant, placement)`` is called before every cycle
(prompt the operator to place the plant, or do nothing), and ``ground_truth()`` returns
P^o (world frame, sampled at the scenario's voxel size) where one is known (a scripted
robot, a scanned reference), so that R can be measured. A simulated robot may also offer
``seed_cycle(rng)``, called just before ``begin_cycle`` with the cycle's sensor generator
(the one the in-process simulator draws its noise from), so that a cycle over it
reproduces one in-process (:mod:`sslnbv.ros.sim`). :class:`SensorSource` turns any
driver into the :class:`~sslnbv.world.sources.ViewSource` that cycles, planners and
trainers use; the simulator (:class:`~sslnbv.world.sensor.SimulatedCamera`) is one.

``--sensor module:factory`` (or ``path/to/file.py:factory``) on the command line names a
function ``factory(scenario) -> driver``; see :func:`load_sensor`.
"""

from __future__ import annotations

import importlib
import importlib.util
import logging
from pathlib import Path
from typing import Any, Protocol, runtime_checkable

import numpy as np

from sslnbv.geometry.cloud import as_cloud
from sslnbv.geometry.pose import Pose
from sslnbv.world.scenarios import Placement, Scenario
from sslnbv.world.sensor import CloudFrame, DepthFrame, Processing

log = logging.getLogger(__name__)

CAPTURE_ERRORS = (OSError, RuntimeError, TimeoutError)
"""Driver errors that count as a dropped frame (an empty view) rather than ending a run."""


class DriverError(ValueError):
    """A ``--sensor`` plug-in failed: its own error, reported as the plug-in's (a user
    error: the fix is in the driver, not in sslnbv)."""


def driver_error(who: str, during: str, err: BaseException, kind: str = "sensor"
                 ) -> DriverError:
    """The one-line error of ``kind`` plug-in ``who`` failing ``during`` with ``err``."""
    first = next((line for line in str(err).splitlines() if line.strip()), "")
    owner = "driver" if kind == "sensor" else kind
    return DriverError(f"{kind} plug-in {who} failed in {during}: {type(err).__name__}"
                       + (f": {first}" if first else "") + f" (the {owner}'s error, not "
                       "sslnbv's)")


@runtime_checkable
class Sensor(Protocol):
    """A camera that can be moved to a pose and asked for a capture."""

    def move_to(self, pose: Pose) -> None: ...

    def capture(self) -> np.ndarray | DepthFrame | CloudFrame | None: ...


def as_stored(points: np.ndarray) -> np.ndarray:
    """Round to float32 as a PLY file stores it, so replays equal the simulator exactly."""
    return np.asarray(points, dtype=np.float32).astype(np.float64)


def merge_views(clouds: list[np.ndarray], processing: Processing) -> np.ndarray:
    """Approximate P^o by merging filtered views and filtering the merge once more (RW,
    section 2.3.1): statistical outlier removal and VoxelGrid, no range filter."""
    merged = np.vstack([np.zeros((0, 3)), *(as_cloud(c) for c in clouds)])
    return as_stored(processing.apply(merged, None))


def world_points(raw: np.ndarray | DepthFrame | CloudFrame | None, commanded: Pose
                 ) -> tuple[np.ndarray, np.ndarray]:
    """(points, camera origin) of a capture; a frame knows where it was really taken."""
    if raw is None:
        return np.zeros((0, 3)), commanded.position_m
    if isinstance(raw, DepthFrame | CloudFrame):
        return raw.points(), raw.pose.position_m
    return as_cloud(raw), commanded.position_m


class SensorSource:
    """A :class:`~sslnbv.world.sources.ViewSource` over a driver: one per cycle.

    Captures are processed with the scenario's filters and kept for the cycle, so that a
    view asked for twice (by an oracle, then by the move) does not move the robot twice.
    A driver error (``OSError``, ``RuntimeError``, ``TimeoutError``) is a dropped frame.
    """

    def __init__(self, driver: Sensor, scenario: Scenario,
                 candidates: tuple[Pose, ...] | None = None, plant: str | None = None,
                 placement: Placement | None = None,
                 rng: np.random.Generator | None = None) -> None:
        for method in ("move_to", "capture"):
            if not callable(getattr(driver, method, None)):
                raise TypeError(f"sensor driver {type(driver).__name__} has no {method}() "
                                "method (see sslnbv.world.robot)")
        self.driver, self.scenario = driver, scenario
        self.candidates = candidates or scenario.candidates()
        self.camera, self.delta_m = scenario.camera, scenario.delta_m
        self.workspace_bounds_m: tuple[np.ndarray, np.ndarray] | None = (
            scenario.workspace_bounds_m)
        self.grid_shape = scenario.grid_for(self.candidates)
        self.processing = scenario.processing
        self._cache: dict[int, np.ndarray] = {}
        self.keep_frames = False
        """Keep each capture's depth image (:meth:`frame`), for a segmenter that reads it."""
        self._frames: dict[int, DepthFrame] = {}
        self.failures: list[str] = []
        """The capture errors of this cycle (each a dropped frame)."""
        seed = getattr(driver, "seed_cycle", None)
        if seed is not None and rng is not None and plant is not None:
            self._call("seed_cycle()", seed, rng)
        begin = getattr(driver, "begin_cycle", None)
        if begin is not None and plant is not None:
            self._call("begin_cycle()", begin, plant, placement)

    @property
    def name(self) -> str:
        return getattr(self.driver, "plugin", None) or type(self.driver).__name__

    def _call(self, during: str, fn: Any, *args: Any) -> Any:
        """``fn(*args)`` of the driver; an error other than a dropped frame's is the
        driver's (:class:`DriverError`)."""
        try:
            return fn(*args)
        except CAPTURE_ERRORS:
            raise
        except Exception as err:  # noqa: BLE001 - whatever the plug-in raises is its own
            raise driver_error(self.name, during, err) from err

    def capture(self, view: int) -> np.ndarray:
        if view not in self._cache:
            self._cache[view] = self._capture_now(view)
        return self._cache[view]

    def frame(self, view: int) -> DepthFrame | None:
        """The depth image of the capture at ``view``, where the driver gave one and
        :attr:`keep_frames` is set."""
        return self._frames.get(view)

    def _capture_now(self, view: int) -> np.ndarray:
        pose = self.candidates[view]
        try:
            self._call("move_to()", self.driver.move_to, pose)
            raw = self._call("capture()", self.driver.capture)
        except CAPTURE_ERRORS as err:
            log.warning("capture at %s failed (%s): an empty view", pose.to_list(), err)
            self.failures.append(f"{type(err).__name__}: {err}")
            return np.zeros((0, 3))
        if self.keep_frames and isinstance(raw, DepthFrame):
            self._frames[view] = raw
        try:
            points, origin = world_points(raw, pose)
        except (TypeError, ValueError) as err:
            raise driver_error(self.name, "capture()", ValueError(
                f"it returned {type(raw).__name__}, not (n, 3) points, a DepthFrame or a "
                f"CloudFrame ({err})")) from err
        return as_stored(self.processing.apply(points, origin))

    def ground_truth(self) -> np.ndarray | None:
        """The driver's P^o if it knows one, else all views merged where the scenario
        says so (RW), else None (R is not measured)."""
        known = getattr(self.driver, "ground_truth", None)
        if known is not None:
            gt = self._call("ground_truth()", known)
            return None if gt is None else as_stored(as_cloud(gt))
        if self.scenario.ground_truth_from_views:
            return merge_views([self.capture(i) for i in range(len(self.candidates))],
                               self.processing)
        return None


def load_sensor(spec: str, scenario: Scenario) -> Sensor:
    """The driver made by ``factory(scenario)`` of ``spec``, ``module:factory`` (an
    importable module) or ``path/to/file.py:factory``."""
    driver = load_plugin(spec, "sensor", scenario)
    if not isinstance(driver, Sensor):
        raise ValueError(f"sensor {spec!r}: {spec.rpartition(':')[2]}() returned "
                         f"{type(driver).__name__}, which lacks move_to(pose) and capture()")
    try:  # named in its errors
        setattr(driver, "plugin", spec)  # noqa: B010 - the Sensor protocol has no plugin
    except AttributeError:
        pass
    return driver


def load_plugin(spec: str, kind: str, scenario: Scenario) -> Any:
    """What ``factory(scenario)`` of ``spec`` returns, ``module:factory`` (an importable
    module) or ``path/to/file.py:factory``: a ``kind`` plug-in (``sensor``,
    ``segmenter``), whose own errors are reported as its (:func:`driver_error`)."""
    module_name, sep, attr = spec.rpartition(":")
    if not sep or not module_name or not attr:
        raise ValueError(f"{kind} {spec!r}: expected module:factory or file.py:factory")
    try:
        module = _import_user_module(module_name, kind)
    except (OSError, ValueError):
        raise
    except Exception as err:  # noqa: BLE001 - a syntax error, or whatever its code raises
        raise driver_error(spec, f"loading {module_name}", err, kind) from err
    factory = getattr(module, attr, None)
    if not callable(factory):
        raise ValueError(f"{kind} {spec!r}: {module_name} has no function {attr!r}")
    try:
        return factory(scenario)
    except Exception as err:  # noqa: BLE001
        raise driver_error(spec, f"{attr}(scenario)", err, kind) from err


def _import_user_module(name: str, kind: str) -> Any:
    if name.endswith(".py"):
        path = Path(name)
        if not path.is_file():
            raise FileNotFoundError(f"{kind}: no such file {path}")
        spec = importlib.util.spec_from_file_location(path.stem, path)
        assert spec is not None and spec.loader is not None
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
        return module
    try:
        return importlib.import_module(name)
    except ModuleNotFoundError as err:
        raise ValueError(f"{kind}: cannot import {name!r} ({err}); give a file path "
                         f"(my_{kind}.py:factory) or put the module on PYTHONPATH") from None
