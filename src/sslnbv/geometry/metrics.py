"""The IG metric of Eq. (2), IG labels, fusion and the reconstruction ratio (sections
2.1.1, 2.3.1).

All functions take plain (n, 3) arrays; a reference cloud may also be passed as a prebuilt
:class:`scipy.spatial.cKDTree` so a loop that queries it many times builds it once.

**IG labels** are the plug-in point for a new IG metric. A label maps a
:class:`ViewNovelty` (a captured cloud P^c, which of its points are new, |P^a_t|) to the
float that SSL-NBV's network learns to predict and the IG-oracle maximises. Register one
with :func:`register_label` and pass its name as ``--label NAME``::

    @register_label("half_count")
    def half_count(v: ViewNovelty) -> float:
        return 0.5 * v.n_new / v.count_scale
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import TypeAlias

import numpy as np
from scipy.spatial import cKDTree

from sslnbv.geometry.cloud import query_workers

Reference: TypeAlias = np.ndarray | cKDTree

PLANT_AREA_M2 = 0.35
"""Silhouette bound of the scenarios' plants (0.7 m tall, 0.5 m wide): the surface one
view of a plant can show at most."""


def search_tree(points: np.ndarray) -> cKDTree:
    """A k-d tree of (n, 3) ``points`` for one cycle step's queries.

    Built unbalanced and uncompacted: twice as fast to build (a 57k-point P^a: 7 ms
    against 15 ms) and no slower to query, and a cycle rebuilds P^a's tree every step.
    Queries return the same neighbours as a balanced tree's.
    """
    return cKDTree(points, balanced_tree=False, compact_nodes=False)


def _tree(reference: Reference) -> cKDTree | None:
    if isinstance(reference, cKDTree):
        return reference if reference.n > 0 else None
    ref = np.asarray(reference, dtype=np.float64).reshape(-1, 3)
    return search_tree(ref) if len(ref) else None


def intersection_mask(points: np.ndarray, reference: Reference, delta_m: float) -> np.ndarray:
    """Which points lie in the intersection ``points ∩ reference`` of Eq. (2).

    A point p_k belongs to it when ``min_j ||p_k - p_j||_2 <= delta_m``.

    Parameters
    ----------
    points : (n, 3) float
    reference : (m, 3) float or cKDTree
    delta_m : float
        The threshold delta (0.003 m simulated, 0.01 m real-world).

    Returns
    -------
    (n,) bool
    """
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    tree = _tree(reference)
    if tree is None or len(pts) == 0:
        return np.zeros(len(pts), dtype=bool)
    dist, _ = tree.query(pts, k=1, distance_upper_bound=delta_m * (1 + 1e-9),
                         workers=query_workers())
    return dist <= delta_m


def new_points(view: np.ndarray, accumulated: Reference, delta_m: float) -> np.ndarray:
    """P^n_{t+1} = P^c_{t+1} - (P^c_{t+1} ∩ P^a_t): the points of a view not seen before."""
    v = np.asarray(view, dtype=np.float64).reshape(-1, 3)
    return v[~intersection_mask(v, accumulated, delta_m)]


def information_gain(view: np.ndarray, accumulated: Reference, delta_m: float) -> float:
    """Self-supervised IG of a view, ``g = |P^n| / |P^c|`` (section 2.1.1, step 4).

    An empty view gains nothing (0.0); any non-empty view against an empty
    accumulated cloud gains everything (1.0). The :func:`share` label on whole clouds.
    """
    v = np.asarray(view, dtype=np.float64).reshape(-1, 3)
    new = ~intersection_mask(v, accumulated, delta_m)
    return share(ViewNovelty(v, new, 0, count_scale(delta_m)))


def fuse(accumulated: np.ndarray, view: np.ndarray, delta_m: float,
         tree: cKDTree | None = None) -> np.ndarray:
    """P^a_{t+1} = P^a_t ∪ P^c_{t+1} = P^a_t + P^n_{t+1} (step 6)."""
    acc = np.asarray(accumulated, dtype=np.float64).reshape(-1, 3)
    fresh = new_points(view, acc if tree is None else tree, delta_m)
    return np.vstack([acc, fresh])


def reconstruction_ratio(ground_truth: np.ndarray, accumulated: Reference,
                         delta_m: float) -> float:
    """R = |P^o ∩ P^a| / |P^o| with the intersection of Eq. (2) (section 2.3.1)."""
    gt = np.asarray(ground_truth, dtype=np.float64).reshape(-1, 3)
    if len(gt) == 0:
        raise ValueError("the ground-truth cloud is empty: reconstruction ratio undefined")
    return float(np.count_nonzero(intersection_mask(gt, accumulated, delta_m)) / len(gt))


# -- IG labels: what the network predicts and the IG-oracle maximises ---------------------
def count_scale(delta_m: float) -> float:
    """The unit of the count labels: how many delta-spaced points fill the largest plant
    silhouette, ``PLANT_AREA_M2 / delta_m**2`` (S1: 38,889; RW: 3,500).

    Fixed by the scenario's resolution, not by the data, so a label means the same on every
    step of a cycle and on every plant, and a checkpoint's predictions stay comparable.
    """
    if not delta_m > 0:
        raise ValueError(f"delta must be positive, got {delta_m}")
    return PLANT_AREA_M2 / delta_m**2


@dataclass(frozen=True)
class ViewNovelty:
    """One candidate view's capture and its novelty against P^a_t (Eq. 2).

    Attributes
    ----------
    cloud : (n, 3) float
        P^c_{t+1}.
    new : (n,) bool
        Which points of ``cloud`` form P^n_{t+1} (farther than delta from P^a_t).
    n_accumulated : int
        |P^a_t|.
    count_scale : float
        Unit of the count labels (:func:`count_scale`).
    weights : (n,) float or None
        Weight of each point of ``cloud`` (ours: by organ, see
        :class:`~sslnbv.env.cycle.ReconstructionCycle`); None: every point counts 1.
    roi : (n,) bool or None
        Which points of ``cloud`` a segmenter labels as the target organ, the region of
        interest (:mod:`sslnbv.world.segmenter`); None where the cycle has no target or
        the segmenter could not label the capture: no point is known to be the target.
    """

    cloud: np.ndarray
    new: np.ndarray
    n_accumulated: int
    count_scale: float
    weights: np.ndarray | None = None
    roi: np.ndarray | None = None

    @property
    def n_new(self) -> int:
        """|P^n_{t+1}|."""
        return int(np.count_nonzero(self.new))

    @property
    def new_weight(self) -> float:
        """The weighted |P^n_{t+1}|: the sum of its points' weights (|P^n| unweighted)."""
        return float(self.n_new if self.weights is None else self.weights[self.new].sum())

    @property
    def new_roi_weight(self) -> float:
        """The weighted |P^n_roi|: the new points the segmenter labels as the target (0
        where ``roi`` is None, as for a capture of unknown points only)."""
        if self.roi is None:
            return 0.0
        mine = self.new & self.roi
        return float(np.count_nonzero(mine) if self.weights is None
                     else self.weights[mine].sum())

    @property
    def total_weight(self) -> float:
        """The weighted |P^c_{t+1}| (|P^c| unweighted)."""
        return float(len(self.new) if self.weights is None else self.weights.sum())


Label: TypeAlias = Callable[[ViewNovelty], float]
LABELS: dict[str, Label] = {}
"""Registered IG labels by name (:func:`register_label`)."""
TARGET_LABELS: set[str] = set()
"""The labels that read ``ViewNovelty.roi``: a cycle measuring one needs a target organ."""


def register_label(name: str, target: bool = False) -> Callable[[Label], Label]:
    """Decorator: make a label available by ``name`` (``SSLConfig.label``, ``--label``);
    ``target``: it counts the target organ's points (:attr:`ViewNovelty.roi`)."""

    def wrap(fn: Label) -> Label:
        LABELS[name] = fn
        if target:
            TARGET_LABELS.add(name)
        return fn

    return wrap


def get_label(name: str) -> Label:
    """The registered label ``name``, with a clear error for an unknown one."""
    if name not in LABELS:
        raise ValueError(f"unknown IG label {name!r}; choose one of {', '.join(LABELS)}")
    return LABELS[name]


@register_label("share")
def share(v: ViewNovelty) -> float:
    """The paper's IG, Eq. (2): ``|P^n| / |P^c|``; 0 for an empty view. Like every label
    here, counts a point by its weight where the points are weighted."""
    total = v.total_weight
    return v.new_weight / total if total > 0 else 0.0


@register_label("count")
def count(v: ViewNovelty) -> float:
    """New points in count-scale units, ``|P^n| / count_scale``: rewards seeing much new
    surface, where the share rewards a view that sees little, all of it new."""
    return v.new_weight / v.count_scale


@register_label("log_count")
def log_count(v: ViewNovelty) -> float:
    """``log(1 + |P^n|) / log(1 + count_scale)``, in [0, ~1]: ranks views as ``count`` does
    but keeps late-cycle gains (tens to hundreds of points) apart in squared error."""
    return math.log1p(v.new_weight) / math.log1p(v.count_scale)


@register_label("growth")
def growth(v: ViewNovelty) -> float:
    """``|P^n| / |P^a_{t+1}|``, the share of the fused cloud the view adds: ranks views as
    ``count`` does at a given step and needs no scale."""
    total = v.n_accumulated + v.new_weight
    return v.new_weight / total if total else 0.0


@register_label("roi", target=True)
def roi(v: ViewNovelty) -> float:
    """The ROI label of SSL-Semantic-NBV (the authors' semantic follow-up of SSL-NBV):
    ``log(1 + |P^n_roi|) + log(1 + |P^n|) / 10``, where P^n_roi are the new points a
    segmenter labels as the target organ. The target's new points lead; the whole
    plant's break ties, a tenth as strong. Unbounded (about 10 for 20,000 new target
    points), where ``log_count`` is scaled to [0, ~1]."""
    return math.log1p(v.new_roi_weight) + math.log1p(v.new_weight) / 10


@register_label("roi_scaled", target=True)
def roi_scaled(v: ViewNovelty) -> float:
    """``roi / log(1 + count_scale)``: the same ranking of views as :func:`roi` (a positive
    constant), on ``log_count``'s [0, ~1.1] scale, so that a network trained on
    ``log_count`` is fine-tuned towards the target without first rescaling its output."""
    return roi(v) / math.log1p(v.count_scale)
