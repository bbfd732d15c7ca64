"""The plant registry: built-in tomato (T1-T10) and pepper (P1-P3) plants, and mesh files.

The paper (Sec. 3.1, Fig. 5) uses ten tomato models in two classes, A (T1-T5, simpler)
and B (T6-T10, more complex: more leaves, trusses with fruit), and three pepper plants
(P1-P3) for S2. Ours are grown with Helios (:mod:`sslnbv.world.helios`) and made dense
enough to occlude themselves about as much as the paper's plants: young Helios tomatoes
are sparse, so the leaves are enlarged (``prototype_scale``), leaflets added
(``leaves_per_petiole``) and the stem given more, shorter internodes; class B also
gets trusses with fruit. The leaves alternate at about 180 deg (:data:`PHYLLOTAXY_DEG`),
as on greenhouse tomatoes, so a plant is flattish and which views are taken matters:
the Oracle reaches R = 0.9 at least 3 views before Random (``sslnbv plants --calibrate``).

Generated meshes are cached as ``.npz`` under ``$SSLNBV_CACHE/plants`` (default
``~/.cache/sslnbv/plants``), keyed by a hash of the spec and :data:`CODE_VERSION`.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import tempfile
import zipfile
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from sslnbv.files import cache_root
from sslnbv.progress import text_table
from sslnbv.world.mesh import ORGANS, PlantMesh, toy_plant, triangle_areas

log = logging.getLogger(__name__)

CODE_VERSION = 2
"""Bump when the mesh a spec produces changes (Helios extraction, masking, parameters)."""

TOY_ID = "toy"
"""A registry id for :func:`sslnbv.world.mesh.toy_plant` (no Helios; for tests)."""

_LEAF = "mainstem.phytomer_parameters.leaf"
_INTERNODE = "mainstem.phytomer_parameters.internode"

PHYLLOTAXY_DEG = (170.0, 190.0)
"""Uniform range of the tomato phyllotactic angle: alternating, near-distichous leaves, as
greenhouse tomatoes grow (Helios' default, 97.5-177.5 deg, spreads the leaves all round
the stem). A flattish plant makes the choice of view matter: face-on views see much more
than edge-on ones, so the Oracle pulls well ahead of Random."""


@dataclass(frozen=True)
class PlantSpec:
    """Everything that decides one built-in plant.

    Attributes
    ----------
    id : str
        ``"T1"`` ... ``"T10"``, ``"RT1"`` ... ``"RT3"``, ``"P1"`` ... ``"P3"``.
    species : str
        ``"tomato"`` or ``"pepper"``.
    plant_class : str
        ``"A"`` (simpler tomato), ``"B"`` (more complex tomato), ``"R"`` (RW's older
        greenhouse tomato) or ``"P"`` (pepper).
    age_days : float
        Plant age handed to Helios.
    seed : int
        Helios random seed.
    target_height_m : float
        Height the plant is scaled to.
    overrides : tuple of (str, value)
        Helios shoot-parameter overrides (see :mod:`sslnbv.world.helios`).
    """

    id: str
    species: str
    plant_class: str
    age_days: float
    seed: int
    target_height_m: float
    overrides: tuple[tuple[str, Any], ...] = field(default_factory=tuple)

    def key(self) -> str:
        """Cache key: a hash of the spec, the code version and the Helios version."""
        payload = json.dumps(
            {"spec": asdict(self), "code": CODE_VERSION, "helios": _helios_version()},
            sort_keys=True, default=str,
        )
        return hashlib.sha256(payload.encode()).hexdigest()[:16]


def _helios_version() -> str:
    try:
        from importlib.metadata import version

        return version("pyhelios3d")
    except Exception:  # noqa: BLE001 - any failure just means "unknown"
        return "unknown"


def _tomato(
    pid: str, cls: str, seed: int, age: float, height: float, leaf_x: float, nodes: int,
    internode_m: float, side_shoot_p: tuple[float, float] = (0.0, 0.0), truss_p: float = 0.0,
    phyllotaxy_deg: tuple[float, float] = PHYLLOTAXY_DEG,
) -> PlantSpec:
    """A tomato spec; the knobs are the ones that set how much the plant occludes itself.

    ``leaf_x`` scales the leaf size (Helios ``prototype_scale``), ``side_shoot_p`` is the
    (min, max) bud-break probability of side shoots, ``truss_p`` that of trusses and
    ``phyllotaxy_deg`` the (min, max) of the uniform phyllotactic angle.
    """
    overrides: dict[str, Any] = {
        f"{_LEAF}.prototype_scale": f"x{leaf_x}",
        f"{_LEAF}.leaves_per_petiole": 9,
        f"{_INTERNODE}.phyllotactic_angle": tuple(float(a) for a in phyllotaxy_deg),
        "mainstem.max_nodes": nodes,
        "mainstem.internode_length_max": internode_m,
        "mainstem.vegetative_bud_break_probability_min": side_shoot_p[0],
        "mainstem.vegetative_bud_break_probability_max": side_shoot_p[1],
    }
    if truss_p > 0:
        overrides["mainstem.flower_bud_break_probability"] = truss_p
    return PlantSpec(pid, "tomato", cls, age, seed, height, tuple(sorted(overrides.items())))


def _pepper(pid: str, seed: int, age: float, height: float, leaf_x: float) -> PlantSpec:
    overrides = {f"{_LEAF}.prototype_scale": f"x{leaf_x}"}
    return PlantSpec(pid, "pepper", "P", age, seed, height, tuple(sorted(overrides.items())))


_SPECS: dict[str, PlantSpec] = {
    s.id: s
    for s in (
        # Side shoots are left off: Helios breaks them by chance, and one side shoot more or
        # less swings the difficulty from easy to unreconstructable (R(33) < 0.9).
        # Leaves alternate at ~180 deg (PHYLLOTAXY_DEG), so each plant is flattish.
        # class A: 19-21 nodes of 9-leaflet leaves, no trusses
        _tomato("T1", "A", 11, 50, 0.45, 3.85, 19, 0.030),
        _tomato("T2", "A", 12, 50, 0.50, 3.75, 20, 0.030),
        _tomato("T3", "A", 13, 52, 0.48, 4.0, 20, 0.028),
        _tomato("T4", "A", 14, 50, 0.52, 4.1, 20, 0.030),
        _tomato("T5", "A", 15, 55, 0.55, 3.75, 21, 0.029),
        # class B: older, 24-26 nodes, larger leaves, trusses with fruit
        _tomato("T6", "B", 16, 85, 0.50, 3.9, 24, 0.030, truss_p=0.5),
        _tomato("T7", "B", 17, 85, 0.55, 4.0, 24, 0.029, truss_p=0.5),
        _tomato("T8", "B", 18, 88, 0.52, 3.9, 25, 0.028, truss_p=0.6),
        _tomato("T9", "B", 19, 88, 0.58, 3.9, 25, 0.030, truss_p=0.6),
        _tomato("T10", "B", 20, 90, 0.60, 4.0, 26, 0.028, truss_p=0.5),
        # RW: greenhouse tomatoes grown apart from T1-T10 (own seeds), older and larger,
        # so that RW's networks, pre-trained on all of T1-T10, meet none of its test plants
        _tomato("RT1", "R", 31, 100, 0.62, 4.1, 27, 0.029, truss_p=0.6),
        _tomato("RT2", "R", 32, 105, 0.65, 3.8, 28, 0.028, truss_p=0.6),
        _tomato("RT3", "R", 33, 110, 0.68, 3.7, 28, 0.030, truss_p=0.7),
        # peppers (S2)
        _pepper("P1", 21, 70, 0.45, 1.6),
        _pepper("P2", 22, 80, 0.50, 1.7),
        _pepper("P3", 23, 90, 0.55, 1.6),
    )
}

PLANT_IDS: tuple[str, ...] = tuple(_SPECS)
"""Built-in plant ids: T1-T5 (class A), T6-T10 (class B), RT1-RT3 (RW's greenhouse
tomatoes, class R), P1-P3 (pepper)."""


def plant_spec(pid: str) -> PlantSpec:
    """The spec of a built-in plant.

    Raises
    ------
    ValueError
        If ``pid`` is not a built-in id.
    """
    if pid not in _SPECS:
        raise _unknown_id(pid)
    return _SPECS[pid]


def _unknown_id(pid: str) -> ValueError:
    return ValueError(f"unknown plant id {pid!r}; valid ids: {', '.join(PLANT_IDS)}, "
                      f"{TOY_ID!r}, or a mesh file path (.obj, .ply, .stl, .glb, .dae)")


def plant_cache_dir() -> Path:
    """``$SSLNBV_CACHE/plants``, or ``~/.cache/sslnbv/plants`` when the variable is unset."""
    return cache_root() / "plants"


def _save_npz(path: Path, mesh: PlantMesh) -> None:
    """Write a mesh atomically (a temporary file in the same folder, then os.replace)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.stem, suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            np.savez_compressed(
                f, vertices=mesh.vertices, triangles=mesh.triangles, organ=mesh.organ,
                meta=np.array(json.dumps(mesh.meta)),
            )
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def _load_npz(path: Path, spec: PlantSpec) -> PlantMesh | None:
    """The cached mesh, or None (with a warning) when the file is unreadable."""
    try:
        with np.load(path) as z:
            meta = json.loads(str(z["meta"]))
            return PlantMesh(spec.id, z["vertices"], z["triangles"], z["organ"],
                             spec.species, spec.plant_class, meta)
    except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile) as err:
        log.warning("plant cache entry %s is corrupt (%s: %s); rebuilding it", path,
                    type(err).__name__, err)
        return None


def _build(spec: PlantSpec) -> PlantMesh:
    from sslnbv.world.helios import build_helios_plant

    mesh = build_helios_plant(
        spec.id, spec.species, spec.age_days, spec.seed, spec.target_height_m,
        dict(spec.overrides), spec.plant_class,
    )
    # store vertices as float32 so a fresh build and a cache hit give identical arrays
    v = mesh.vertices.astype(np.float32).astype(np.float64)
    meta = {**mesh.meta, "plant_class": spec.plant_class, "cache_key": spec.key()}
    return PlantMesh(spec.id, v, mesh.triangles, mesh.organ, spec.species, spec.plant_class, meta)


def build_plant(pid: str, use_cache: bool = True) -> PlantMesh:
    """A built-in plant, from the cache when it is there (else built and cached)."""
    spec = plant_spec(pid)
    path = plant_cache_dir() / f"{spec.id}-{spec.key()}.npz"
    if use_cache and path.is_file():
        cached = _load_npz(path, spec)
        if cached is not None:
            return cached
    mesh = _build(spec)
    if use_cache:
        _save_npz(path, mesh)
    return mesh


def _looks_like_path(s: str) -> bool:
    from sslnbv.world.meshfile import MESH_SUFFIXES

    return Path(s).suffix.lower() in MESH_SUFFIXES or os.sep in s or "/" in s


def plant_label(pid_or_path: str) -> str:
    """The plant's name in file layouts (a dataset's ``DIR/<plant>/``): the built-in id,
    or a mesh file's stem (``plants/T3.obj`` -> ``T3``)."""
    key = str(pid_or_path)
    return Path(key).stem if key not in _SPECS and _looks_like_path(key) else key


def load_plant(pid_or_path: str, units: str | None = None) -> PlantMesh:
    """A plant by built-in id (``"T3"``, ``"P1"``, ``"toy"``) or from a mesh file path.

    Parameters
    ----------
    pid_or_path : str
        Built-in id or a path to an OBJ/PLY/STL/GLB/DAE file.
    units : {"m", "mm"} or None
        Units of a mesh file (ignored for built-in ids); see
        :func:`sslnbv.world.meshfile.load_mesh_file`.

    Raises
    ------
    ValueError
        Unknown id, or a file that cannot be used (the message says why).
    """
    key = str(pid_or_path)
    if key == TOY_ID:
        return toy_plant()
    if key in _SPECS:
        return build_plant(key)
    if _looks_like_path(key) or Path(key).exists():
        from sslnbv.world.meshfile import load_mesh_file

        return load_mesh_file(key, units)
    raise _unknown_id(key)


def list_plants() -> list[dict]:
    """One row per built-in plant: id, species, class, height_m, triangles, leaf_area_m2."""
    rows = []
    for pid in PLANT_IDS:
        mesh = build_plant(pid)
        leaf = mesh.organ == ORGANS.index("leaf")
        rows.append({
            "id": pid, "species": mesh.species, "class": mesh.plant_class,
            "height_m": round(mesh.height_m, 3), "triangles": len(mesh.triangles),
            "leaf_area_m2": round(float(triangle_areas(mesh.vertices, mesh.triangles[leaf]).sum()),
                                  4),
        })
    return rows


def plants_table(rows: list[dict]) -> Any:
    """The rows of :func:`list_plants` as a Rich table (``sslnbv plants``)."""
    return text_table("Built-in plants", ("id", "species", "class", "height_m", "triangles"),
                      [(r["id"], r["species"], r["class"], f"{r['height_m']:.3f}",
                        str(r["triangles"])) for r in rows])
