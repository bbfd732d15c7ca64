"""The segmenter protocol: an organ label for every point of a capture (ours, issue #35).

SSL-NBV's label counts new points, whatever they belong to. Its semantic follow-up
(SSL-Semantic-NBV, the authors' ROI label ``log(1 + |P^n_roi|) + log(1 + |P^n|) / 10``)
counts the new points of a target organ, say the fruit, twice over: to know which they
are, the robot runs a segmenter on each capture. Nothing of the ground truth reaches the
label: it reads the segmenter's output only.

A segmenter implements one method, ``segment(capture) -> labels``: given a
:class:`Capture` (the processed world-frame points P^c, the depth image they came from
where the sensor gives one, a generator for its own draws), the ``(n,)`` int organ of
each point, an index into :data:`~sslnbv.world.mesh.ORGANS` or :data:`UNKNOWN`
(background, or a point the model does not recognise: it counts for no organ), or
``None`` where it cannot segment this capture at all (its points count as unknown).

Built in: ``simulated`` (:class:`SimulatedSegmenter`), the simulator's own organ labels
with an error model. A real model plugs in as a sensor driver does: ``module:factory`` or
``path/to/file.py:factory`` names a function ``factory(scenario) -> segmenter``
(:func:`load_segmenter`; docs: semantic.md).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np

from sslnbv.world.mesh import ORGANS
from sslnbv.world.robot import driver_error, load_plugin
from sslnbv.world.scenarios import Scenario
from sslnbv.world.semantics import SIMULATED, UNKNOWN, Segmentation
from sslnbv.world.sensor import DepthFrame

__all__ = ["SIMULATED", "UNKNOWN", "Capture", "Segmentation", "Segmenter",
           "SimulatedSegmenter", "load_segmenter", "segment_capture"]



@dataclass(frozen=True)
class Capture:
    """What a segmenter sees of one view.

    Attributes
    ----------
    points : (n, 3) float
        P^c, processed, world frame: the points to label, in this order.
    frame : DepthFrame or None
        The depth image (intrinsics, pose) the points came from, where the sensor gives
        one and the segmenter asks for it (``uses_depth = True``): a model that labels
        pixels projects ``points`` into it.
    truth : (n,) int or None
        The simulator's organ of each point (that of its nearest P^o point); None for a
        real sensor or a dataset. Only the simulated segmenter may read it.
    rng : numpy.random.Generator
        The segmenter's own generator for this capture: fixed by the cycle and the view,
        so a view segmented twice gets the same labels.
    """

    points: np.ndarray
    frame: DepthFrame | None
    truth: np.ndarray | None
    rng: np.random.Generator


@runtime_checkable
class Segmenter(Protocol):
    """Labels each point of a capture with its organ (module docstring)."""

    def segment(self, capture: Capture) -> np.ndarray | None: ...


@dataclass(frozen=True)
class SimulatedSegmenter:
    """The simulator's organ labels (``Capture.truth``) made as wrong as asked.

    Each point of the ``target`` organ is missed (reported :data:`UNKNOWN`) with
    probability ``miss_rate``; each point not missed is swapped to another organ of
    :data:`~sslnbv.world.mesh.ORGANS`, drawn uniformly, with probability ``label_noise``.
    Both 0: the perfect segmentation, with no draw.
    """

    label_noise: float = 0.0
    miss_rate: float = 0.0
    target: int | None = None
    """Index of the target organ in ORGANS (None: ``miss_rate`` misses nothing)."""

    def segment(self, capture: Capture) -> np.ndarray | None:
        if capture.truth is None:
            return None
        organs = np.asarray(capture.truth, dtype=np.intp)
        if not (self.label_noise or self.miss_rate):
            return organs
        rng, n = capture.rng, len(organs)
        swapped = rng.random(n) < self.label_noise
        other = (organs + rng.integers(1, len(ORGANS), n)) % len(ORGANS)
        missed = (organs == self.target) & (rng.random(n) < self.miss_rate)
        return np.where(missed, UNKNOWN, np.where(swapped, other, organs))


def load_segmenter(segmentation: Segmentation, scenario: Scenario,
                   target: str | None) -> Segmenter:
    """The segmenter ``segmentation`` names, for a cycle whose target organ is ``target``."""
    if segmentation.segmenter == SIMULATED:
        return SimulatedSegmenter(segmentation.label_noise, segmentation.miss_rate,
                                  None if target is None else ORGANS.index(target))
    segmenter = load_plugin(segmentation.segmenter, "segmenter", scenario)
    if not isinstance(segmenter, Segmenter):
        raise ValueError(f"segmenter {segmentation.segmenter!r}: its factory returned "
                         f"{type(segmenter).__name__}, which lacks segment(capture)")
    return segmenter


def segment_capture(segmenter: Segmenter, capture: Capture) -> np.ndarray | None:
    """``segmenter.segment(capture)``, checked against the label contract: (n,) ints of
    ORGANS or UNKNOWN, or None. A plug-in's error, or output that breaks the contract,
    is reported as the plug-in's."""
    name = type(segmenter).__name__
    try:
        labels = segmenter.segment(capture)
    except Exception as err:  # noqa: BLE001 - whatever the plug-in raises is its own
        raise driver_error(name, "segment()", err, "segmenter") from err
    if labels is None:
        return None
    labels = np.asarray(labels)
    n = len(capture.points)
    if (labels.shape != (n,) or not np.issubdtype(labels.dtype, np.integer)
            or (n and not UNKNOWN <= labels.min() <= labels.max() < len(ORGANS))):
        raise driver_error(name, "segment()", ValueError(
            f"it returned {labels.dtype} labels of shape {labels.shape} for {n} points; "
            f"expected ({n},) ints, each an index into ORGANS or {UNKNOWN} (unknown)"),
            "segmenter")
    return labels.astype(np.intp)
