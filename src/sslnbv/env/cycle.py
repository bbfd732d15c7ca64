"""One reconstruction cycle (section 2.1.1, steps 3, 4 and 6; section 2.3.1).

The cycle owns the accumulated cloud P^a, the view-selection state V and, where the
source has one, the ground truth P^o. Planners read its :class:`CycleState`; they never
modify it.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from functools import cache, partial

import numpy as np
from scipy.spatial import cKDTree

from sslnbv.geometry.camera import CameraIntrinsics
from sslnbv.geometry.metrics import (
    TARGET_LABELS,
    ViewNovelty,
    count_scale,
    get_label,
    intersection_mask,
    search_tree,
    share,
)
from sslnbv.geometry.path import path_lengths_m
from sslnbv.geometry.pose import Pose
from sslnbv.world.mesh import ORGANS
from sslnbv.world.segmenter import (
    UNKNOWN,
    Capture,
    Segmenter,
    SimulatedSegmenter,
    segment_capture,
)
from sslnbv.world.sources import ViewSource

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Observation:
    """One captured view: its candidate index, camera pose and cloud P^c, and the organ
    (index into :data:`~sslnbv.world.mesh.ORGANS`, or UNKNOWN) of each point where the
    cycle's segmenter labels them (:meth:`ReconstructionCycle.segmentation`)."""

    view: int
    pose: Pose
    points: np.ndarray
    segment: Callable[[], np.ndarray | None] = field(default=lambda: None, repr=False,
                                                      compare=False)
    """Computes :attr:`organ`; no planner reads it, so a step does not pay for it."""

    @property
    def organ(self) -> np.ndarray | None:
        """(len(points),) organ index of each point, or None where the source has none."""
        return self.segment()


def view_lines(heads: list[str], ig: list[float], recon_ratio: list[float]) -> list[str]:
    """A line per view of a cycle for a reader: its head, IG, and R where the cycle
    measures it (``recon_ratio`` empty: it does not)."""
    return [f"{head}IG {ig[i]:.4f}" + (f"   R {recon_ratio[i]:.4f}" if recon_ratio else "")
            for i, head in enumerate(heads)]


@dataclass
class CycleState:
    """What a planner may see after ``step`` views.

    Attributes
    ----------
    accumulated : (n, 3) float
        P^a_t, world frame.
    visited : (M,) bool
        The view-selection state V_t.
    history : list of int
        Visited views in order; ``history[0]`` is the start view.
    ig : list of float
        Measured IG (Eq. 2) of each visited view; 1.0 for the start view.
    label : list of float
        The cycle's IG label (:mod:`sslnbv.geometry.metrics`) of each visited view, the
        value SSL-NBV learns from; equal to ``ig`` for the paper's ``share`` label.
    recon_ratio : list of float
        R after each view (empty where the source has no ground truth).
    observations : list of Observation
        Every capture of the cycle, for planners that build their own map.
    distance_m : list of float
        Camera path length travelled after each view (:mod:`sslnbv.geometry.path`); 0.0
        for the start view.
    organ_recon_ratio : dict of str to list of float
        R of each organ the ground truth holds (its points only), after each view.
    fused : list of (k,) int
        For each observation, which of its points were fused into P^a (its P^n): P^a is
        their concatenation in order (:meth:`accumulated_organs`).
    """

    accumulated: np.ndarray
    visited: np.ndarray
    history: list[int] = field(default_factory=list)
    ig: list[float] = field(default_factory=list)
    label: list[float] = field(default_factory=list)
    recon_ratio: list[float] = field(default_factory=list)
    observations: list[Observation] = field(default_factory=list)
    distance_m: list[float] = field(default_factory=list)
    organ_recon_ratio: dict[str, list[float]] = field(default_factory=dict)
    fused: list[np.ndarray] = field(default_factory=list)

    @property
    def step(self) -> int:
        """Views taken so far."""
        return len(self.history)

    def accumulated_organs(self) -> np.ndarray:
        """(len(accumulated),) organ of each point of P^a as the cycle's segmenter labelled
        it in the capture the point was fused from (an index into ORGANS, or UNKNOWN;
        UNKNOWN throughout a capture the segmenter could not label). The segmenter's
        output only, never the ground truth; a capture is segmented once, on first use."""
        parts = [np.full(len(idx), UNKNOWN, dtype=np.intp) if (organ := obs.organ) is None
                 else organ[idx] for obs, idx in zip(self.observations, self.fused,
                                                     strict=True)]
        return np.concatenate(parts) if parts else np.zeros(0, dtype=np.intp)

    @property
    def view_state(self) -> np.ndarray:
        """V_t as a float vector (1 = visited), the network's second input."""
        return self.visited.astype(np.float32)


class ReconstructionCycle:
    """A plant reconstruction cycle over a :class:`ViewSource`.

    ``label`` names the IG label (:data:`sslnbv.geometry.metrics.LABELS`) the cycle
    measures for every view, besides the paper's Eq. 2 IG. The organs of a capture's
    points, as ``segmenter`` labels them (:mod:`sslnbv.world.segmenter`; default the
    simulator's perfect labels), enter that label and nothing else: ``organ_weights``
    (organ name to weight, others and unknown points 1) weights each point by its organ
    (ours: a label that favours, say, the fruit), and ``target`` names the organ of a
    target label's region of interest (``roi``, SSL-Semantic-NBV's). ``segment_seed``
    seeds the segmenter's generator of each view.

    A source may offer ``ground_truth_organs()``, the organ of each point of P^o: R is
    then also measured per organ, and the simulated segmenter labels each captured point
    with the organ of its nearest P^o point.
    """

    def __init__(self, source: ViewSource, n_views: int, label: str = "share",
                 organ_weights: dict[str, float] | None = None, target: str | None = None,
                 segmenter: Segmenter | None = None, segment_seed: int = 0) -> None:
        self.source = source
        self.n_views = n_views
        self.label = label
        self._label_fn = get_label(label)
        self.target = target
        self._target = target_index(target, label)
        self.segmenter = segmenter or SimulatedSegmenter()
        self._segment_seed = segment_seed
        if getattr(self.segmenter, "uses_depth", False) and hasattr(source, "keep_frames"):
            source.keep_frames = True
        self._count_scale = count_scale(source.delta_m)
        gt = source.ground_truth()
        self.ground_truth = None if gt is None or len(gt) == 0 else gt
        self._gt_tree = None if self.ground_truth is None else cKDTree(self.ground_truth)
        self.ground_truth_organs = _ground_truth_organs(source, self.ground_truth)
        """(|P^o|,) organ index of each ground-truth point, or None where unknown."""
        self._weights = organ_weight_table(organ_weights)
        scenario = getattr(source, "scenario", None)
        self.path_lengths_m = path_lengths_m(
            source.candidates, scenario.axis_xy_m if scenario is not None else (0.0, 0.0))
        """(M, M) camera path length between candidates (:mod:`sslnbv.geometry.path`)."""
        self.faults = 0
        """Capture faults so far (see :meth:`capture`)."""
        self._clear()

    # -- what planners may read ---------------------------------------------------------
    @property
    def candidates(self) -> tuple[Pose, ...]:
        return self.source.candidates

    @property
    def camera(self) -> CameraIntrinsics:
        return self.source.camera

    @property
    def delta_m(self) -> float:
        return self.source.delta_m

    @property
    def workspace_bounds_m(self) -> tuple[np.ndarray, np.ndarray] | None:
        """The plant workspace, where the source knows it."""
        return self.source.workspace_bounds_m

    @property
    def grid_shape(self) -> tuple[int, int] | None:
        """(n_angles, n_heights) of a cylinder candidate grid, None for other sets."""
        return self.source.grid_shape

    @property
    def n_candidates(self) -> int:
        return len(self.source.candidates)

    @property
    def done(self) -> bool:
        return self.state.step >= self.n_views

    # -- the cycle ----------------------------------------------------------------------
    def reset(self, start_view: int) -> CycleState:
        """Empty P^a and V, then observe the start view."""
        self._clear()
        return self.step(start_view)

    def _clear(self) -> None:
        self.state = CycleState(np.zeros((0, 3)), np.zeros(self.n_candidates, dtype=bool))
        self._acc_tree: cKDTree | None = None
        self._covered = None if self.ground_truth is None else np.zeros(
            len(self.ground_truth), dtype=bool)
        self._novel: dict[int, np.ndarray] = {}
        self._gt_pairs: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        self._clouds: dict[int, np.ndarray] = {}
        self._fresh: list[np.ndarray] = []  # P^n of each view in order: P^a = their union
        self._fresh_trees: dict[int, cKDTree] = {}
        self._segments: dict[int, np.ndarray | None] = {}

    def travel_m(self, view: int) -> float:
        """Path length from the current view to ``view`` (0.0 before the start view)."""
        history = self.state.history
        return float(self.path_lengths_m[history[-1], view]) if history else 0.0

    def step(self, view: int) -> CycleState:
        """Move to ``view``: capture P^c (step 3), measure its IG by Eq. 2 (step 4), fuse it
        into P^a and mark it in V (step 6), and update R and the distance travelled."""
        self._check_view(view)
        novelty = self.novelty(view)
        fresh = novelty.cloud[novelty.new]
        s = self.state
        s.distance_m.append((s.distance_m[-1] if s.distance_m else 0.0) + self.travel_m(view))
        s.ig.append(share(novelty))
        s.label.append(self._label_of(novelty, view))
        s.accumulated = np.vstack([s.accumulated, fresh])
        self._fresh.append(fresh)
        s.visited[view] = True
        s.history.append(view)
        s.fused.append(np.flatnonzero(novelty.new))
        s.observations.append(Observation(view, self.candidates[view], novelty.cloud,
                                          self._segment_later(view, novelty.cloud)))
        self._acc_tree = None  # P^a changed: rebuild lazily
        del self._novel[view]
        if len(fresh):
            self._update_novel(fresh)
        if self._covered is not None and self.ground_truth is not None and len(fresh):
            # R only grows through P^n (points of P^c already in P^a add no coverage), and
            # only at P^o points not yet covered: late in a cycle a tenth of P^o.
            todo = np.flatnonzero(~self._covered)
            self._covered[todo] = intersection_mask(self.ground_truth[todo], fresh,
                                                    self.delta_m)
        if self._covered is not None:
            s.recon_ratio.append(float(self._covered.mean()))
            self._record_organ_ratios()
        return s

    def _record_organ_ratios(self) -> None:
        if self.ground_truth_organs is None or self._covered is None:
            return
        for k, organ in enumerate(ORGANS):
            mine = self.ground_truth_organs == k
            if mine.any():
                self.state.organ_recon_ratio.setdefault(organ, []).append(
                    float(self._covered[mine].mean()))

    def segmentation(self, view: int) -> np.ndarray | None:
        """Organ of each point of P^c at ``view`` as the segmenter labels it (an index
        into ORGANS, or UNKNOWN), or None where it cannot label this capture (the
        simulated segmenter, where the ground truth carries no organs)."""
        if view not in self._segments:
            self._segments[view] = self._segment(view, self.capture(view))
        return self._segments[view]

    def _segment_later(self, view: int, cloud: np.ndarray
                       ) -> Callable[[], np.ndarray | None]:
        """The segmentation of ``cloud`` captured at ``view``, computed on first call: the
        one already made for the view's label where there is one (the same labels: a
        view's segmenter draws are fixed by the cycle and the view)."""
        if view in self._segments:
            labels = self._segments[view]
            return lambda: labels
        return cache(partial(self._segment, view, cloud))

    def _segment(self, view: int, cloud: np.ndarray) -> np.ndarray | None:
        """The segmenter's organ of each point of ``cloud``, captured at ``view``. Fixed
        per cycle object, so a kept :class:`Observation` may call it after the cycle
        moved on."""
        frame = getattr(self.source, "frame", None)
        capture = Capture(cloud, frame(view) if frame is not None else None,
                          self._true_organs(cloud),
                          np.random.default_rng([self._segment_seed, view]))
        return segment_capture(self.segmenter, capture)

    def _true_organs(self, cloud: np.ndarray) -> np.ndarray | None:
        """Organ of each point of ``cloud``: that of its nearest P^o point (None where the
        ground truth carries no organs); the simulated segmenter's truth."""
        if self.ground_truth_organs is None or self._gt_tree is None:
            return None
        nearest = self._gt_tree.query(cloud, k=1)[1] if len(cloud) else np.zeros(0, dtype=int)
        return self.ground_truth_organs[nearest]

    def novel_mask(self, view: int) -> np.ndarray:
        """Which points of P^c at ``view`` are new against the current P^a (Eq. 2).

        Kept per candidate and updated with each fused P^n only: a point is within delta
        of P^a_t ∪ P^n_{t+1} iff it is within delta of either, so the oracles and PC-NBV's
        labels never query the whole, growing P^a again. Read-only for callers.
        """
        if view not in self._novel:
            self._novel[view] = ~intersection_mask(self.capture(view), self._acc_reference(),
                                                   self.delta_m)
        return self._novel[view]

    def _update_novel(self, fresh: np.ndarray) -> None:
        if not self._novel:
            return
        tree = search_tree(fresh)
        for view, mask in self._novel.items():
            still = np.flatnonzero(mask)
            if len(still):
                mask[still] = ~intersection_mask(self.capture(view)[still], tree, self.delta_m)

    def capture(self, view: int) -> np.ndarray:
        """P^c at ``view`` without fusing it, captured once per cycle. A capture that
        raises, returns nothing (None) or returns NaN / inf points is a fault: logged,
        counted in :attr:`faults`, and the cycle goes on without its bad points (a failed
        capture is an empty view)."""
        if view not in self._clouds:
            self._clouds[view] = self._checked_capture(view)
        return self._clouds[view]

    def _checked_capture(self, view: int) -> np.ndarray:
        try:
            raw = self.source.capture(view)
            cloud = np.asarray([] if raw is None else raw, dtype=np.float64)
            if cloud.size == 0:
                cloud = np.zeros((0, 3))
            elif cloud.ndim != 2 or cloud.shape[1] != 3:
                raise ValueError(f"an (n, 3) cloud was expected, got shape {cloud.shape}")
        except (OSError, ValueError, RuntimeError) as err:
            return self._fault(view, f"{type(err).__name__}: {err}", np.zeros((0, 3)))
        if raw is None:
            return self._fault(view, "the source returned nothing", cloud)
        finite = np.isfinite(cloud).all(axis=1)
        if not finite.all():
            return self._fault(view, f"{np.count_nonzero(~finite)} of {len(cloud)} points "
                               f"are NaN or inf", cloud[finite])
        return cloud

    def _fault(self, view: int, why: str, cloud: np.ndarray) -> np.ndarray:
        self.faults += 1
        log.warning("capture fault at view %d (%s); the cycle goes on with %d points", view,
                    why, len(cloud))
        return cloud

    # -- labels for the oracles and for PC-NBV's strong supervision ---------------------
    def novelty(self, view: int) -> ViewNovelty:
        """P^c at ``view`` and its novelty against the current P^a (captures, does not fuse)."""
        return ViewNovelty(self.capture(view), self.novel_mask(view),
                           len(self.state.accumulated), self._count_scale)

    def _label_of(self, novelty: ViewNovelty, view: int) -> float:
        """The cycle's label of ``view``'s ``novelty``, its points weighted by organ where
        the cycle has ``organ_weights``, and its target organ's points marked where it has
        a ``target``, both by the segmenter's labels (Eq. 2's ``ig`` never is)."""
        if self._weights is not None or self._target is not None:
            novelty = self._with_organs(novelty, self.segmentation(view))
        return self._label_fn(novelty)

    def _with_organs(self, novelty: ViewNovelty, organs: np.ndarray | None) -> ViewNovelty:
        """``novelty`` with the weights and the region of interest of ``organs``, the
        segmenter's labels of its points (unchanged where there are none)."""
        if organs is None:
            return novelty
        weights = None if self._weights is None else np.where(
            organs == UNKNOWN, 1.0, self._weights[organs])
        roi = None if self._target is None else organs == self._target
        return replace(novelty, weights=weights, roi=roi)

    def candidate_ig(self, view: int) -> float:
        """True Eq. (2) IG of ``view`` against the current P^a (captures, does not fuse)."""
        return share(self.novelty(view))

    def candidate_label(self, view: int) -> float:
        """True value of the cycle's label at ``view`` (captures, does not fuse)."""
        return self._label_of(self.novelty(view), view)

    def earlier_labels(self, view: int) -> list[float]:
        """The label of the capture at visited ``view`` against P^a as it was after each
        view taken before it: entry k is measured against the first k + 1 views' points,
        so the last entry is ``view``'s own label in :attr:`CycleState.label`.

        Hindsight labels (ours, ``SSLConfig.hindsight``): from the robot's own captures
        only, what an earlier state would have gained at ``view``.
        """
        position = self.state.history.index(view)  # raises if not visited
        cloud = self.capture(view)
        near = np.zeros(len(cloud), dtype=bool)
        labels, n_accumulated = [], 0
        for k in range(position):
            near |= self._near_fresh(cloud, k)
            n_accumulated += len(self._fresh[k])
            labels.append(self._label_of(ViewNovelty(cloud, ~near, n_accumulated,
                                                     self._count_scale), view))
        return labels

    def _near_fresh(self, cloud: np.ndarray, k: int) -> np.ndarray:
        """Which points of ``cloud`` lie within delta of the k-th view's P^n."""
        if len(self._fresh[k]) == 0 or len(cloud) == 0:
            return np.zeros(len(cloud), dtype=bool)
        if k not in self._fresh_trees:
            self._fresh_trees[k] = search_tree(self._fresh[k])
        return intersection_mask(cloud, self._fresh_trees[k], self.delta_m)

    def coverage_gain(self, view: int) -> float:
        """Share of P^o that ``view`` would add to R (the Oracle's criterion)."""
        if self._covered is None:
            raise ValueError("coverage needs a ground truth; this source has none")
        point, gt = self._ground_truth_pairs(view)
        reached = gt[self.novel_mask(view)[point]]
        return float(np.unique(reached[~self._covered[reached]]).size / len(self._covered))

    def _ground_truth_pairs(self, view: int) -> tuple[np.ndarray, np.ndarray]:
        """(point index, P^o index) of every pair within delta: computed once per view."""
        if view not in self._gt_pairs:
            cloud = self.capture(view)
            if len(cloud) == 0:
                self._gt_pairs[view] = (np.zeros(0, int), np.zeros(0, int))
            else:
                pairs = cKDTree(cloud).sparse_distance_matrix(
                    self._gt_tree, self.delta_m * (1 + 1e-9), output_type="ndarray")
                keep = pairs["v"] <= self.delta_m  # the same inclusive test as Eq. 2
                self._gt_pairs[view] = (pairs["i"][keep], pairs["j"][keep])
        return self._gt_pairs[view]

    def _acc_reference(self) -> cKDTree | np.ndarray:
        if self._acc_tree is None and len(self.state.accumulated):
            self._acc_tree = search_tree(self.state.accumulated)
        return self._acc_tree if self._acc_tree is not None else self.state.accumulated

    def _check_view(self, view: int) -> None:
        if not 0 <= view < self.n_candidates:
            raise ValueError(f"view {view} out of range: {self.n_candidates} candidates")
        if self.state.visited[view]:
            raise ValueError(f"view {view} was already visited in this cycle")


def target_index(target: str | None, label: str) -> int | None:
    """The index in ORGANS of the ``target`` organ of a cycle measuring ``label``.

    Raises
    ------
    ValueError
        For an organ not in ORGANS, or a target label (``roi``) without a target.
    """
    if target is None:
        if label in TARGET_LABELS:
            raise ValueError(f"label {label} counts the new points of a target organ: give "
                             f"the target (one of {', '.join(ORGANS)}), e.g. fruit")
        return None
    if target not in ORGANS:
        raise ValueError(f"target {target!r} is no organ; organs: {', '.join(ORGANS)}")
    return ORGANS.index(target)


def organ_weight_table(weights: dict[str, float] | None) -> np.ndarray | None:
    """(len(ORGANS),) weight of each organ index (1 where ``weights`` names none), or None.

    Raises
    ------
    ValueError
        For an organ name that is not one of :data:`~sslnbv.world.mesh.ORGANS` or a
        negative weight.
    """
    if not weights:
        return None
    unknown = sorted(set(weights) - set(ORGANS))
    if unknown:
        raise ValueError(f"unknown organ {', '.join(unknown)}; organs: {', '.join(ORGANS)}")
    if min(weights.values()) < 0:
        raise ValueError(f"organ weights must be >= 0, got {weights}")
    return np.array([float(weights.get(organ, 1.0)) for organ in ORGANS])


def _ground_truth_organs(source: ViewSource, ground_truth: np.ndarray | None
                         ) -> np.ndarray | None:
    """The source's ``ground_truth_organs()`` where it has one that fits P^o, else None."""
    get = getattr(source, "ground_truth_organs", None)
    organs = None if get is None or ground_truth is None else get()
    if organs is None or ground_truth is None:
        return None
    organs = np.asarray(organs, dtype=np.intp)
    if organs.shape != (len(ground_truth),):
        raise ValueError(f"ground_truth_organs() gives {organs.shape} labels for "
                         f"{len(ground_truth)} ground-truth points")
    return organs
