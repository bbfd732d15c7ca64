"""Load a plant from a mesh file (OBJ, PLY, STL, GLB/glTF, DAE) into a :class:`PlantMesh`.

Organ labels come from object, group or material names where the file has them
(``leaf``, ``stem``, ``petiole``, ``fruit``, ``flower``; Helios' ``writeOBJ`` names its
objects ``leaf``, ``petiolule``, ``petiole``, ``shoot``), otherwise ``other``. Faces whose
material has an alpha texture (OBJ ``map_d``, or a colour texture with transparency; glTF
``alphaMode`` MASK or BLEND) are re-tessellated along the mask, so masked leaves keep
their outline. glTF files (Y-up by specification) are turned Z-up. The result is in
metres, centred on the origin with its base at z = 0.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from sslnbv.world.alphamask import load_alpha, register_alpha, tessellate_masked
from sslnbv.world.mesh import ORGANS, PlantMesh, normalize_placement

MESH_SUFFIXES: tuple[str, ...] = (".obj", ".ply", ".stl", ".glb", ".gltf", ".dae")
"""File types :func:`load_mesh_file` reads."""

UNIT_SCALE_M: dict[str, float] = {"m": 1.0, "mm": 1e-3}
"""Length of one file unit in metres."""

MAX_MESH_BYTES = 2 * 2**30
"""The largest mesh file read: a plant model is megabytes; a bigger file is read whole
into memory several times over (parsing, then triangles), so it is refused first."""
MM_GUESS_EXTENT = 10.0
"""A file without units whose largest extent exceeds this is taken to be in millimetres."""

Y_UP_TO_Z_UP = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])
"""Rotation taking a Y-up model (glTF) to our Z-up world: (x, y, z) -> (x, -z, y)."""

_ORGAN_WORDS: tuple[tuple[str, tuple[str, ...]], ...] = (
    ("petiole", ("petiol",)),  # before "leaf": Helios' "petiolule" is a leaflet stalk
    ("leaf", ("leaf", "leaves", "blade", "foliage")),
    ("fruit", ("fruit", "berry")),
    ("flower", ("flower", "petal", "blossom")),
    ("stem", ("stem", "internode", "shoot", "stalk", "peduncle", "branch", "trunk")),
)


def organ_from_name(name: str) -> int:
    """Index into :data:`ORGANS` guessed from an object, group or material name."""
    low = name.lower()
    for organ, words in _ORGAN_WORDS:
        if any(w in low for w in words):
            return ORGANS.index(organ)
    return ORGANS.index("other")


def _read_scene(path: Path) -> Any:
    """The file as a trimesh Scene; every failure becomes one ValueError."""
    import trimesh

    kwargs: dict[str, Any] = {"force": "scene", "process": False}
    if path.suffix.lower() == ".obj":
        kwargs["split_objects"] = True
    try:
        return trimesh.load(str(path), **kwargs)
    except ImportError as exc:
        hint = " (DAE needs pycollada: pip install pycollada)" if path.suffix.lower() == ".dae" \
            else ""
        raise ValueError(f"cannot read mesh file {path}: missing library {exc.name}{hint}") from exc
    except Exception as exc:
        raise ValueError(
            f"cannot read mesh file {path}: {type(exc).__name__}: {exc}. Check that the file "
            f"is a complete, valid {path.suffix.lower()[1:].upper()} file (re-export it from "
            "your modelling tool)."
        ) from exc


def _mask_key(geom: Any, folder: Path) -> str | None:
    """Texture key of a geometry's alpha mask, or None when its faces are opaque."""
    visual = getattr(geom, "visual", None)
    material = getattr(visual, "material", None)
    if material is None or getattr(visual, "uv", None) is None:
        return None
    map_d = (getattr(material, "kwargs", None) or {}).get("map_d")
    if map_d:
        candidate = folder / " ".join(map_d)
        if candidate.is_file():
            return str(candidate)
    image = getattr(material, "image", None)  # SimpleMaterial (OBJ map_Kd)
    if image is None and getattr(material, "alphaMode", None) in ("MASK", "BLEND"):
        image = getattr(material, "baseColorTexture", None)  # glTF PBR
    if image is None:
        return None
    key = register_alpha(f"{folder}::{getattr(material, 'name', '')}::{id(image)}", image)
    return key if load_alpha(key) is not None else None


def _geometry_parts(scene: Any, folder: Path) -> list[tuple[np.ndarray, np.ndarray, int]]:
    """(vertices, triangles, organ) of every mesh instance in the scene, in file units."""
    parts = []
    for node in scene.graph.nodes_geometry:
        transform, geom_name = scene.graph[node]
        geom = scene.geometry[geom_name]
        faces = np.asarray(getattr(geom, "faces", np.zeros((0, 3))), dtype=np.int64)
        if faces.ndim != 2 or faces.shape[1] != 3 or len(faces) == 0:
            continue  # point clouds and line sets carry no surface
        v = np.asarray(geom.vertices, dtype=np.float64)
        v = v @ transform[:3, :3].T + transform[:3, 3]
        organ = organ_from_name(f"{node} {geom_name}")
        key = _mask_key(geom, folder)
        if key is not None:
            uv = np.asarray(geom.visual.uv, dtype=np.float64)
            v, faces, _ = tessellate_masked(v[faces], uv[faces], key)
        if len(faces):
            parts.append((v, faces, organ))
    return parts


def _resolve_units(path: Path, scene: Any, extent: float, units: str | None) -> tuple[float, str]:
    """(scale to metres, how the units were decided)."""
    if units is not None:
        if units not in UNIT_SCALE_M:
            raise ValueError(f"units must be one of {sorted(UNIT_SCALE_M)}, got {units!r}")
        return UNIT_SCALE_M[units], f"given: {units}"
    if path.suffix.lower() in (".glb", ".gltf"):
        return 1.0, "file: glTF is in metres"
    file_units = getattr(scene, "units", None)
    if file_units:
        from trimesh.units import unit_conversion

        try:
            return float(unit_conversion(file_units, "m")), f"file: {file_units}"
        except (ValueError, KeyError):
            pass
    if extent > MM_GUESS_EXTENT:
        return 1e-3, f"guessed: mm (extent {extent:.3g} > {MM_GUESS_EXTENT:g}; pass units='m' " \
                     "to override)"
    return 1.0, f"guessed: m (extent {extent:.3g} <= {MM_GUESS_EXTENT:g}; pass units='mm' " \
                "to override)"


def load_mesh_file(path: str | Path, units: str | None = None) -> PlantMesh:
    """Read a plant mesh file as a :class:`PlantMesh` in metres.

    Parameters
    ----------
    path : str or Path
        An OBJ, PLY, STL, GLB/glTF or DAE file.
    units : {"m", "mm"} or None
        Length unit of the file. None: use the unit the file states (glTF, DAE), else
        guess millimetres when the largest extent exceeds 10; ``meta["units"]`` says which.

    Raises
    ------
    ValueError
        If the file is missing, of an unsupported type, unreadable or has no triangles.
    """
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in MESH_SUFFIXES:
        raise ValueError(
            f"unsupported mesh file type {suffix or '(none)'!r} for {path}; use one of "
            f"{', '.join(MESH_SUFFIXES)} (convert it, e.g. with Blender or meshlab)"
        )
    if not path.is_file():
        raise ValueError(f"mesh file not found: {path} (check the path and the working folder)")
    size = path.stat().st_size
    if size > MAX_MESH_BYTES:
        raise ValueError(f"mesh file {path} holds {size / 2**30:.1f} GiB, more than the "
                         f"{MAX_MESH_BYTES / 2**30:.0f} GiB a plant model may (reading it "
                         f"whole could exhaust the memory): simplify or decimate the mesh")
    scene = _read_scene(path)
    parts = _geometry_parts(scene, path.parent)
    if not parts:
        raise ValueError(f"mesh file {path} holds no triangles (a point cloud or empty file?); "
                         "export the plant as a triangle mesh")
    vertices, triangles, organ = concat_parts(parts)
    up = "z"
    if suffix in (".glb", ".gltf"):  # glTF is Y-up by specification; we are Z-up
        vertices, up = vertices @ Y_UP_TO_Z_UP.T, "y (glTF), turned to z"
    extent = float(np.ptp(vertices, axis=0).max())
    scale, how = _resolve_units(path, scene, extent, units)
    vertices = normalize_placement(vertices * scale)
    meta = {"source": str(path), "units": how, "scale_to_m": scale, "up_axis": up}
    return PlantMesh(path.stem, vertices, triangles, organ, "external", "-", meta)


def concat_parts(
    parts: list[tuple[np.ndarray, np.ndarray, int]],
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Stack (vertices (n, 3), triangles (m, 3), organ index) pieces into one mesh.

    Returns
    -------
    vertices : (N, 3) float
    triangles : (M, 3) int
    organ : (M,) uint8
    """
    verts, tris, organs, base = [], [], [], 0
    for v, t, organ in parts:
        verts.append(v)
        tris.append(t + base)
        organs.append(np.full(len(t), organ, dtype=np.uint8))
        base += len(v)
    return np.concatenate(verts), np.concatenate(tris), np.concatenate(organs)
