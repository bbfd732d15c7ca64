"""Pictures of one reconstruction cycle (``sslnbv show``): what a planner saw and chose.

:func:`show_cycle` runs one cycle of a plant (its pose and start view drawn from the seed,
as :func:`~sslnbv.evaluation.harness.plan_episodes` draws them for fold 1, repetition 0)
and writes, with Matplotlib:

- ``plant.png``: the ground-truth cloud P^o from two sides, coloured by organ;
- ``views.png``: the candidate views (positions and optical axes) around the plant, the
  chosen ones numbered along their path;
- ``gains.png``: where the planner scores every candidate, one panel per choice with the
  candidates coloured by the scores it chose from;
- ``clouds.png``: the accumulated cloud P^a after every view, the view's new points
  highlighted, R in the title;
- ``recon_ratio.png``: R and the measured IG (Eq. 2) per view;
- ``show.json``: the plant, its pose, the planner, the views, IG and R, the file names.

A planner that scores candidates keeps the scores of its latest ``select`` in
``last_gains`` ((M,), NaN at visited views) and names them in ``gain_label``: SSL-NBV and
PC-NBV (predicted IG), Voxel-NBV (its gain), the oracles (true values). With
``rerun`` set, the cycle is also logged to a Rerun recording (``pip install
'sslnbv[viz]'``).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from scipy.spatial import cKDTree

from sslnbv.env.cycle import CycleState, view_lines
from sslnbv.env.factory import CycleFactory
from sslnbv.evaluation.harness import Episode, plan_episodes, start_episode
from sslnbv.evaluation.protocol import Show
from sslnbv.files import atomic_write_text, held_directory
from sslnbv.geometry.pose import Pose
from sslnbv.planners.base import Planner, make_planner
from sslnbv.world.mesh import ORGANS
from sslnbv.world.scenarios import Placement, Scenario
from sslnbv.world.sensor import place_mesh

MAX_POINTS = 4000
"""Points drawn per 3D panel at most (subsampled for drawing speed)."""
ORGAN_COLOURS = {"leaf": "#3a8f3a", "stem": "#7a5230", "petiole": "#a5a03a",
                 "fruit": "#d62728", "flower": "#f0c419", "other": "#7f7f7f"}
NEW_COLOUR, OLD_COLOUR = "#ff7f0e", "#8aa88a"
RERUN_HINT = "pip install 'sslnbv[viz]'"


@dataclass
class ShownCycle:
    """One cycle as it happened, with what the pictures need."""

    episode: Episode
    placement: Placement
    planner: str
    state: CycleState
    """The final state: views, IG, R, P^a."""
    candidates: tuple[Pose, ...]
    ground_truth: np.ndarray
    organ: np.ndarray
    """Organ index (:data:`~sslnbv.world.mesh.ORGANS`) of every ground-truth point."""
    sizes: list[int]
    """Points of P^a after each view: P^a after view k is ``accumulated[:sizes[k]]``."""
    gains: list[np.ndarray | None]
    """The planner's score of every candidate before each choice (None: it has none)."""
    gain_label: str | None

    @property
    def views(self) -> list[int]:
        return list(self.state.history)

    def cloud_after(self, k: int) -> np.ndarray:
        return self.state.accumulated[:self.sizes[k]]

    def new_points(self, k: int) -> np.ndarray:
        return self.state.accumulated[(self.sizes[k - 1] if k else 0):self.sizes[k]]

    def position(self, view: int) -> np.ndarray:
        return self.candidates[view].position_m


def show_cycle(scenario: Scenario, show: Show, planner: str, out_dir: Path,
               checkpoint: Path | None = None) -> dict:
    """Run the cycle of ``show`` with ``planner`` and write its pictures to ``out_dir``;
    returns what ``show.json`` holds."""
    plant, seed, rerun = show.plant, show.seed, show.rerun
    if rerun is not None:
        rerun_module()  # fail before any work
    scenario = scenario.with_views(show.views)
    chosen = _planner(planner, checkpoint)
    factory = CycleFactory(scenario, (plant,), units=show.units)
    factory.check_plants()
    episode = plan_episodes(scenario, {1: (plant,)}, 1, seed)[0]
    shown = record_cycle(factory, episode, chosen)
    with held_directory(out_dir):  # one process writes its pictures at a time
        pictures = draw_pictures(shown, Path(out_dir))
        if rerun is not None:
            log_rerun(shown, Path(rerun), scenario)
        result = describe(shown, scenario, pictures, checkpoint, seed, rerun)
        atomic_write_text(Path(out_dir) / "show.json", json.dumps(result, indent=1))
    return result


def _planner(name: str, checkpoint: Path | None) -> Planner:
    kwargs = {"checkpoint": checkpoint} if checkpoint is not None else {}
    try:
        return make_planner(name, **kwargs)
    except TypeError:
        raise ValueError(f"planner {name!r} takes no checkpoint") from None


def record_cycle(factory: CycleFactory, episode: Episode, planner: Planner) -> ShownCycle:
    """Run ``episode`` with ``planner``, keeping P^a's size after each view and the
    planner's scores (``last_gains``) before each choice."""
    cycle, state = start_episode(factory, episode, planner)
    sizes, gains = [len(state.accumulated)], []
    while not cycle.done:
        view = planner.select(state)
        scores = getattr(planner, "last_gains", None)
        gains.append(None if scores is None else np.array(scores, dtype=float))
        state = cycle.step(view)
        sizes.append(len(state.accumulated))
    assert cycle.ground_truth is not None  # start_episode refuses a cycle without one
    placement = episode.placement
    assert isinstance(placement, Placement)  # simulated, not replayed
    organ = _organs(factory, episode.plant, placement, cycle.ground_truth)
    label = getattr(planner, "gain_label", None) if any(g is not None for g in gains) else None
    return ShownCycle(episode, placement, planner.name, state, tuple(cycle.candidates),
                      cycle.ground_truth, organ, sizes, gains, label)


def _organs(factory: CycleFactory, plant: str, placement: Placement,
            points: np.ndarray) -> np.ndarray:
    """The organ of the placed mesh triangle nearest to each point."""
    mesh = factory.mesh(plant)
    placed = place_mesh(mesh, placement.offset_m, placement.theta_deg)
    centroids = placed[mesh.triangles].mean(axis=1)
    return mesh.organ[cKDTree(centroids).query(points)[1]]


def describe(shown: ShownCycle, scenario: Scenario, pictures: dict[str, str],
             checkpoint: Path | None, seed: int, rerun: Path | None) -> dict:
    """The ``show.json`` object."""
    e, s, place = shown.episode, shown.state, shown.placement
    offset = np.asarray(place.offset_m) - np.asarray(scenario.plant_base_m)
    chosen = [None] + [_number(g[v]) if g is not None else None
                       for g, v in zip(shown.gains, shown.views[1:], strict=True)]
    return {
        "scenario": scenario.name, "plant": e.plant, "seed": seed,
        "pose": {"dx_m": round(float(offset[0]), 4), "dy_m": round(float(offset[1]), 4),
                 "theta_deg": place.theta_deg, "label": place.label()},
        "planner": shown.planner, "checkpoint": str(checkpoint) if checkpoint else None,
        "start_view": e.start_view, "views": shown.views,
        "ig": [round(g, 6) for g in s.ig], "recon_ratio": [round(r, 6) for r in s.recon_ratio],
        "points": shown.sizes, "gain_label": shown.gain_label, "predicted_ig": chosen,
        "predicted_ig_all": [None if g is None else [_number(x) for x in g]
                             for g in shown.gains],
        "pictures": pictures, "rerun": str(rerun) if rerun else None,
    }


def show_lines(result: dict, out_dir: Path) -> list[str]:
    """A :func:`show_cycle` result for a reader: a line per view, then what was written."""
    heads = [f"view {i + 1:2d}: candidate {v:3d}   " for i, v in enumerate(result["views"])]
    rerun = f"; recording {result['rerun']}" if result["rerun"] else ""
    return [*view_lines(heads, result["ig"], result["recon_ratio"]),
            f"pictures written to {out_dir}: {', '.join(result['pictures'].values())}, "
            f"show.json{rerun}"]


def _number(x: float) -> float | None:
    return round(float(x), 6) if np.isfinite(x) else None


# -- pictures ---------------------------------------------------------------------------
def draw_pictures(shown: ShownCycle, out_dir: Path) -> dict[str, str]:
    """Write every PNG; their file names by picture."""
    plt = _pyplot()
    drawers = {"plant": draw_plant, "views": draw_views, "gains": draw_gains,
               "clouds": draw_clouds, "recon_ratio": draw_recon_ratio}
    written = {}
    for name, draw in drawers.items():
        fig = draw(shown, plt)
        if fig is None:
            continue
        fig.savefig(out_dir / f"{name}.png", bbox_inches="tight", pad_inches=0.15)
        plt.close(fig)
        written[name] = f"{name}.png"
    return written


def _pyplot() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _subsample(points: np.ndarray, n: int, *extra: np.ndarray) -> list[np.ndarray]:
    """At most ``n`` of ``points`` (and the same rows of ``extra``), the same every run."""
    if len(points) <= n:
        return [points, *extra]
    keep = np.sort(np.random.default_rng(0).choice(len(points), n, replace=False))
    return [points[keep], *(x[keep] for x in extra)]


def _equal_axes(ax: Any, points: np.ndarray, pad_m: float = 0.02, zoom: float = 1.0) -> None:
    """Limits around ``points`` with one scale on all three axes."""
    lo, hi = points.min(axis=0) - pad_m, points.max(axis=0) + pad_m
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_zlim(lo[2], hi[2])
    ax.set_box_aspect(hi - lo, zoom=zoom)


def _label_axes(ax: Any, ticks: bool = True) -> None:
    if ticks:
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
        ax.set_zlabel("z (m)")
        ax.tick_params(labelsize=6)
    else:
        ax.set_xticklabels([])
        ax.set_yticklabels([])
        ax.set_zticklabels([])


def _scatter(ax: Any, points: np.ndarray, size: float = 0.6, **kw: Any) -> None:
    if len(points):
        ax.scatter(points[:, 0], points[:, 1], points[:, 2], s=size, depthshade=False,
                   linewidths=0, **kw)


def draw_plant(shown: ShownCycle, plt: Any) -> Any:
    """The ground truth P^o from the side and from above, coloured by organ."""
    gt, organ = _subsample(shown.ground_truth, 3 * MAX_POINTS, shown.organ)
    colours = np.array([ORGAN_COLOURS[ORGANS[o]] for o in organ])
    fig = plt.figure(figsize=(10, 5.4), dpi=110)
    for i, (elev, azim, side) in enumerate(((8, -60, "from the side"), (55, 30, "from above"))):
        ax = fig.add_subplot(1, 2, i + 1, projection="3d")
        _scatter(ax, gt, 1.0, c=colours)
        ax.view_init(elev=elev, azim=azim)
        _equal_axes(ax, shown.ground_truth)
        _label_axes(ax)
        ax.set_title(side, fontsize=9)
    present = [ORGANS[o] for o in np.unique(shown.organ)]
    handles = [plt.Line2D([], [], ls="", marker="o", color=ORGAN_COLOURS[o], label=o)
               for o in present]
    fig.legend(handles=handles, loc="lower center", ncol=len(handles), frameon=False)
    fig.suptitle(f"Plant {Path(shown.episode.plant).stem}: ground truth P^o, "
                 f"{len(shown.ground_truth)} points ({len(gt)} drawn), pose "
                 f"{shown.placement.label()}")
    return fig


def _draw_path(ax: Any, shown: ShownCycle, upto: int) -> None:
    """The chosen views 1..upto as a numbered polyline."""
    path = np.array([shown.position(v) for v in shown.views[:upto]])
    ax.plot(path[:, 0], path[:, 1], path[:, 2], "-", color="#d62728", lw=1.4, zorder=5)
    for k, p in enumerate(path):
        ax.text(p[0], p[1], p[2] + 0.025, str(k + 1), fontsize=8, color="#b00000",
                ha="center", fontweight="bold", zorder=6)


def _candidate_arrays(shown: ShownCycle) -> tuple[np.ndarray, np.ndarray]:
    pos = np.array([c.position_m for c in shown.candidates])
    axis = np.array([c.forward for c in shown.candidates])
    return pos, axis


def _scene(ax: Any, shown: ShownCycle, n_plant: int) -> np.ndarray:
    """The plant faintly, the candidates' optical axes, equal axes; the positions."""
    pos, axis = _candidate_arrays(shown)
    _scatter(ax, _subsample(shown.ground_truth, n_plant)[0], 0.4, c="#3a8f3a", alpha=0.5)
    ax.quiver(pos[:, 0], pos[:, 1], pos[:, 2], axis[:, 0], axis[:, 1], axis[:, 2],
              length=0.08, color="#555555", lw=0.7, arrow_length_ratio=0.35)
    _equal_axes(ax, np.vstack([pos, shown.ground_truth]), pad_m=0.05, zoom=1.15)
    ax.view_init(elev=28, azim=-70)
    return pos


def draw_views(shown: ShownCycle, plt: Any) -> Any:
    """Every candidate view (position, optical axis), coloured by visit order."""
    fig = plt.figure(figsize=(8, 6), dpi=110)
    ax = fig.add_subplot(projection="3d")
    pos = _scene(ax, shown, MAX_POINTS)
    order = np.full(len(pos), np.nan)
    order[shown.views] = np.arange(1, len(shown.views) + 1)
    rest = np.isnan(order)
    ax.scatter(*pos[rest].T, s=18, c="white", edgecolors="grey", depthshade=False)
    points = ax.scatter(*pos[~rest].T, s=40, c=order[~rest], cmap="plasma",
                        edgecolors="black", depthshade=False, vmin=1, vmax=len(shown.views))
    _draw_path(ax, shown, len(shown.views))
    _label_axes(ax)
    fig.colorbar(points, ax=ax, shrink=0.55, pad=0.14, label="visit order (1 = start view)")
    fig.suptitle(f"{shown.planner}: {len(shown.views)} of {len(pos)} candidate views "
                 f"(white: not visited; arrows: optical axes)", fontsize=10)
    return fig


def _grid(n: int, cols: int) -> tuple[int, int]:
    cols = min(cols, n)
    return -(-n // cols), cols


def draw_gains(shown: ShownCycle, plt: Any) -> Any | None:
    """One panel per choice: candidates coloured by the planner's scores before it."""
    steps = [k for k, g in enumerate(shown.gains) if g is not None]
    if not steps:
        return None
    import matplotlib as mpl

    values = np.concatenate([shown.gains[k][~_seen_before(shown, k)]  # type: ignore[index]
                             for k in steps])
    values = values[np.isfinite(values)]
    norm = mpl.colors.Normalize(values.min(), values.max()) if len(values) else None
    rows, cols = _grid(len(steps), 3)
    fig = plt.figure(figsize=(4.2 * cols + 1, 3.9 * rows), dpi=100)
    axes = []
    for i, k in enumerate(steps):
        ax = fig.add_subplot(rows, cols, i + 1, projection="3d")
        _gain_panel(ax, shown, k, norm)
        axes.append(ax)
    sm = mpl.cm.ScalarMappable(norm=norm, cmap="viridis")
    fig.colorbar(sm, ax=axes, shrink=0.6, label=shown.gain_label or "score")
    fig.suptitle(f"{shown.planner}: {shown.gain_label or 'score'} of every unvisited "
                 f"candidate before each choice (x: visited, red ring: chosen)", fontsize=11)
    return fig


def _seen_before(shown: ShownCycle, k: int) -> np.ndarray:
    """(M,) bool: the candidates visited before choice ``k``."""
    seen = np.zeros(len(shown.candidates), dtype=bool)
    seen[shown.views[:k + 1]] = True
    return seen


def _gain_panel(ax: Any, shown: ShownCycle, k: int, norm: Any) -> None:
    gains = shown.gains[k]
    assert gains is not None
    pos = _scene(ax, shown, MAX_POINTS // 4)
    seen = _seen_before(shown, k)
    ax.scatter(*pos[seen].T, s=14, c="grey", marker="x", depthshade=False)
    ax.scatter(*pos[~seen].T, s=30, c=gains[~seen], cmap="viridis", norm=norm,
               edgecolors="none", depthshade=False)
    chosen = shown.views[k + 1]
    ax.scatter(*pos[chosen], s=140, facecolors="none", edgecolors="red", linewidths=1.6,
               depthshade=False)
    _draw_path(ax, shown, k + 2)
    _label_axes(ax, ticks=False)
    best = gains[chosen]
    ax.set_title(f"view {k + 2}: chose candidate {chosen} (score {best:.4g})", fontsize=8)


def draw_clouds(shown: ShownCycle, plt: Any) -> Any:
    """P^a after every view: earlier points green, the view's new points orange."""
    n = len(shown.views)
    rows, cols = _grid(n, 5)
    fig = plt.figure(figsize=(3.0 * cols, 3.6 * rows), dpi=100)
    for k, view in enumerate(shown.views):
        ax = fig.add_subplot(rows, cols, k + 1, projection="3d")
        new = shown.new_points(k)
        old = shown.cloud_after(k)[:len(shown.cloud_after(k)) - len(new)]
        share = len(new) / max(len(new) + len(old), 1)
        n_new = int(round(MAX_POINTS * share))
        _scatter(ax, _subsample(old, MAX_POINTS - n_new)[0], 0.5, c=OLD_COLOUR)
        _scatter(ax, _subsample(new, n_new)[0], 0.7, c=NEW_COLOUR)
        cam = shown.position(view)
        _equal_axes(ax, shown.ground_truth)
        ax.view_init(elev=15, azim=float(np.degrees(np.arctan2(cam[1], cam[0]))))
        _label_axes(ax, ticks=False)
        ratio = f", R {shown.state.recon_ratio[k]:.2f}" if shown.state.recon_ratio else ""
        ax.set_title(f"{k + 1}: view {view}{ratio}\n{len(new)} new of "
                     f"{len(shown.cloud_after(k))} points", fontsize=8)
    fig.suptitle("Accumulated cloud P^a after each view, seen from that view's side "
                 "(orange: the view's new points)", fontsize=11)
    return fig


def draw_recon_ratio(shown: ShownCycle, plt: Any) -> Any:
    """R per view, with the measured IG of each view as bars."""
    s = shown.state
    steps = np.arange(1, len(s.history) + 1)
    fig, ax = plt.subplots(figsize=(6.4, 4), dpi=110)
    bars = ax.twinx()
    bars.bar(steps, s.ig, color="#9ecae1", width=0.6, label="measured IG (Eq. 2)")
    bars.set_ylim(0, 1.05)
    bars.set_ylabel("measured IG of the view (Eq. 2)", color="#3182bd")
    ax.set_zorder(bars.get_zorder() + 1)
    ax.patch.set_visible(False)
    if s.recon_ratio:
        ax.plot(steps, s.recon_ratio, "o-", color="#d62728", label="R")
        for x, r, v in zip(steps, s.recon_ratio, s.history, strict=True):
            ax.annotate(str(v), (x, r), textcoords="offset points", xytext=(0, 6),
                        ha="center", fontsize=7)
    for tau in (0.8, 0.9):
        ax.axhline(tau, color="grey", lw=0.6, ls="--")
    ax.set_ylim(0, 1.05)
    ax.set_xticks(steps)
    ax.set_xlabel("number of views (labels: candidate index)")
    ax.set_ylabel("reconstruction ratio R", color="#d62728")
    ax.grid(alpha=0.3)
    final = f", final R {s.recon_ratio[-1]:.3f}" if s.recon_ratio else ""
    ax.set_title(f"{shown.planner} on {Path(shown.episode.plant).stem}{final}")
    fig.tight_layout()
    return fig


# -- Rerun ------------------------------------------------------------------------------
def rerun_module() -> Any:
    """``rerun`` (the rerun-sdk package), or a clear error saying how to install it."""
    try:
        import rerun
    except ImportError:
        raise ValueError(f"rerun needs the rerun-sdk package: {RERUN_HINT}") from None
    return rerun


def log_rerun(shown: ShownCycle, path: Path, scenario: Scenario) -> Path:
    """Log the cycle to a Rerun recording: the candidates as camera frusta, then per view
    P^a, its new points, the path, R and the planner's scores as bars."""
    rr = rerun_module()
    rec = rr.RecordingStream("sslnbv_show")
    path.parent.mkdir(parents=True, exist_ok=True)
    rec.save(str(path))
    rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    rec.log("world/ground_truth", rr.Points3D(shown.ground_truth, colors=[90, 154, 90],
                                              radii=0.001), static=True)
    _log_candidates(rr, rec, shown, scenario)
    for k, view in enumerate(shown.views):
        _set_step(rec, k + 1)
        _log_step(rr, rec, shown, k, view)
    rec.flush()
    return path


def _log_candidates(rr: Any, rec: Any, shown: ShownCycle, scenario: Scenario) -> None:
    cam = scenario.camera
    for i, pose in enumerate(shown.candidates):
        entity = f"world/candidates/{i}"
        rec.log(entity, rr.Transform3D(translation=pose.position_m,
                                       quaternion=rr.Quaternion(xyzw=pose.quaternion_xyzw)),
                static=True)
        rec.log(entity, rr.Pinhole(image_from_camera=cam.matrix, width=cam.width_px,
                                   height=cam.height_px, image_plane_distance=0.05),
                static=True)


def _log_step(rr: Any, rec: Any, shown: ShownCycle, k: int, view: int) -> None:
    rec.log("world/accumulated", rr.Points3D(shown.cloud_after(k), colors=[138, 168, 138],
                                             radii=0.0015))
    rec.log("world/new", rr.Points3D(shown.new_points(k), colors=[255, 127, 14],
                                     radii=0.002))
    path = np.array([shown.position(v) for v in shown.views[:k + 1]])
    rec.log("world/path", rr.LineStrips3D([path], colors=[214, 39, 40]))
    rec.log("world/chosen", rr.Points3D(path[-1:], colors=[214, 39, 40], radii=0.015,
                                        labels=[f"{k + 1}: view {view}"]))
    scalar = getattr(rr, "Scalars", None) or rr.Scalar
    if shown.state.recon_ratio:
        rec.log("metrics/recon_ratio", scalar(shown.state.recon_ratio[k]))
    rec.log("metrics/ig", scalar(shown.state.ig[k]))
    gains = shown.gains[k - 1] if k else None
    if gains is not None:
        rec.log("gains", rr.BarChart(np.nan_to_num(gains, nan=0.0)))


def _set_step(rec: Any, step: int) -> None:
    if hasattr(rec, "set_time"):
        rec.set_time("step", sequence=step)
    else:  # rerun-sdk before 0.23
        rec.set_time_sequence("step", step)
