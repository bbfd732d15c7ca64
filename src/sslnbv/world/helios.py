"""Tomato and pepper plants grown with Helios (``pyhelios3d``), as labelled triangle meshes.

Helios builds a plant from its species library at a given age; every primitive it makes is
a triangle, and each belongs to an organ (leaf, internode, petiole, peduncle, flower,
fruit). Leaflets are textured triangles whose texture has an alpha mask, so they are
re-tessellated along the mask (:mod:`sslnbv.world.alphamask`) to get the true leaflet
outline. The plant is then scaled to a target height and centred with its base at z = 0.

Shoot-parameter overrides
-------------------------
``overrides`` maps a dotted path into Helios' shoot-parameter dict
(``PlantArchitecture.getCurrentShootParameters``) to a value, e.g.
``{"mainstem.max_nodes": 22, "mainstem.phytomer_parameters.leaf.prototype_scale": "x1.6"}``.
The first part is the shoot type. A number sets a Helios random parameter to that
constant; a ``(lo, hi)`` tuple makes it uniform on that range; ``"x<f>"`` multiplies its
parameters (a uniform range stays a range); any other value (a dict, a bool) replaces the
entry as it is.
"""

from __future__ import annotations

import copy
from collections.abc import Mapping
from typing import Any

import numpy as np

from sslnbv.world.alphamask import DEFAULT_CELLS_LONG, tessellate_masked
from sslnbv.world.mesh import ORGANS, PlantMesh, normalize_placement, triangle_areas
from sslnbv.world.meshfile import concat_parts

HELIOS_SPECIES: dict[str, str] = {"tomato": "tomato", "pepper": "capsicum"}
"""Our species name -> Helios library model."""


def _import_helios() -> tuple[Any, Any, Any]:
    try:
        from pyhelios import Context, PlantArchitecture
        from pyhelios.types import vec3
    except ImportError as exc:  # pragma: no cover - pyhelios3d is a core dependency
        raise ImportError(
            "building the built-in plants needs Helios: pip install pyhelios3d"
        ) from exc
    return Context, PlantArchitecture, vec3


def apply_overrides(params: dict, overrides: Mapping[str, Any], shoot_type: str) -> dict:
    """A copy of one shoot type's parameter dict with the overrides for it applied.

    Parameters
    ----------
    params : dict
        Helios shoot parameters, as ``getCurrentShootParameters`` returns them.
    overrides : mapping
        Dotted path (starting with the shoot type) -> value; see the module docstring.
    shoot_type : str
        Only overrides whose first part is this shoot type are applied.

    Raises
    ------
    ValueError
        If a path does not exist in ``params``.
    """
    out = copy.deepcopy(params)
    for path, value in overrides.items():
        head, _, rest = path.partition(".")
        if head != shoot_type:
            continue
        node = out
        keys = rest.split(".")
        for key in keys[:-1]:
            if not isinstance(node, dict) or key not in node:
                raise ValueError(f"shoot override {path!r}: no parameter {key!r} in Helios")
            node = node[key]
        leaf_key = keys[-1]
        if not isinstance(node, dict) or leaf_key not in node:
            raise ValueError(f"shoot override {path!r}: no parameter {leaf_key!r} in Helios")
        node[leaf_key] = _override_value(node[leaf_key], value, path)
    return out


def _override_value(current: Any, value: Any, path: str) -> Any:
    """The new value of one parameter: a constant, a scaled copy, or a replacement."""
    is_random = isinstance(current, dict) and "distribution" in current
    if isinstance(value, str) and value.startswith("x"):
        factor = float(value[1:])
        if is_random:
            return {**current, "parameters": [p * factor for p in current["parameters"]]}
        if isinstance(current, int | float) and not isinstance(current, bool):
            return current * factor
        raise ValueError(f"shoot override {path!r}: cannot scale a {type(current).__name__}")
    if is_random and isinstance(value, int | float) and not isinstance(value, bool):
        return {"distribution": "constant", "parameters": [float(value)]}
    if is_random and isinstance(value, tuple):
        if len(value) != 2 or not all(isinstance(v, int | float) for v in value):
            raise ValueError(f"shoot override {path!r}: a range is (lo, hi), got {value!r}")
        return {"distribution": "uniform", "parameters": [float(v) for v in value]}
    return value


def grow_helios_plant(
    species: str, age_days: float, seed: int, overrides: Mapping[str, Any] | None = None
) -> tuple[Any, Any, int]:
    """Grow one plant in a fresh Helios context.

    Returns
    -------
    context, plant_architecture, plant_id
        Keep ``context`` alive while reading the geometry.
    """
    if species not in HELIOS_SPECIES:
        raise ValueError(f"unknown species {species!r}; choose one of {sorted(HELIOS_SPECIES)}")
    context_cls, arch_cls, vec3 = _import_helios()
    ctx = context_cls()
    ctx.seedRandomGenerator(int(seed))
    arch = arch_cls(ctx)
    arch.disableMessages()  # silences the C++ progress bar too
    arch.loadPlantModelFromLibrary(HELIOS_SPECIES[species])
    overrides = dict(overrides or {})
    for shoot_type in sorted({p.split(".", 1)[0] for p in overrides}):
        base = arch.getCurrentShootParameters(shoot_type)
        arch.defineShootType(shoot_type, apply_overrides(base, overrides, shoot_type))
    plant_id = arch.buildPlantInstanceFromLibrary(vec3(0.0, 0.0, 0.0), float(age_days))
    return ctx, arch, plant_id


def _organ_uuids(arch: Any) -> list[tuple[str, list[int]]]:
    """(organ name, primitive UUIDs) for every organ type Helios labels."""
    return [
        ("leaf", arch.getAllLeafUUIDs()),
        ("stem", arch.getAllInternodeUUIDs()),
        ("petiole", arch.getAllPetioleUUIDs()),
        ("stem", arch.getAllPeduncleUUIDs()),  # a truss stalk is stem tissue for us
        ("flower", arch.getAllFlowerUUIDs()),
        ("fruit", arch.getAllFruitUUIDs()),
    ]


def _triangle_arrays(ctx: Any, uuids: list[int]) -> tuple[np.ndarray, np.ndarray, list[str]]:
    """Corners (m, 3, 3), UVs (m, 3, 2; NaN when untextured) and texture files of triangles.

    Helios patches (four corners) are split into two triangles (0, 1, 2) and (0, 2, 3).
    """
    flat, offsets = ctx.getPrimitiveVertices(uuids)
    n_corners = np.diff(offsets).astype(int) // 3
    if np.any((n_corners != 3) & (n_corners != 4)):
        raise ValueError(f"Helios returned primitives with {sorted(set(n_corners))} corners; "
                         "only triangles and patches are supported")
    uv_flat, uv_offsets = ctx.getPrimitiveTextureUV(uuids)
    has_uv = np.diff(uv_offsets).astype(int) == 2 * n_corners
    textures = ctx.getPrimitiveTextureFile(uuids)
    flat = np.asarray(flat, dtype=np.float64)
    uv_flat = np.asarray(uv_flat, dtype=np.float64)
    xyz_parts: list[np.ndarray] = []
    uv_parts: list[np.ndarray] = []
    tex_out: list[str] = []
    for k, split in ((3, [[0, 1, 2]]), (4, [[0, 1, 2], [0, 2, 3]])):
        sel = np.flatnonzero(n_corners == k)
        if len(sel) == 0:
            continue
        corners = flat[offsets[sel, None] + np.arange(3 * k)].reshape(-1, k, 3)
        uv = np.full((len(sel), k, 2), np.nan)
        with_uv = has_uv[sel]
        if with_uv.any():
            starts = np.asarray(uv_offsets)[sel[with_uv], None]
            uv[with_uv] = uv_flat[starts + np.arange(2 * k)].reshape(-1, k, 2)
        for tri in split:
            xyz_parts.append(corners[:, tri])
            uv_parts.append(uv[:, tri])
            tex_out.extend(textures[i] for i in sel)
    return np.concatenate(xyz_parts), np.concatenate(uv_parts), tex_out


def plant_triangles(
    ctx: Any, arch: Any, cells_long: int = DEFAULT_CELLS_LONG
) -> tuple[np.ndarray, np.ndarray, np.ndarray, dict]:
    """All triangles of a grown plant with organ labels; textured organs follow their mask.

    Returns
    -------
    vertices : (n, 3) float
    triangles : (m, 3) int
    organ : (m,) int
        Index into :data:`sslnbv.world.mesh.ORGANS`.
    stats : dict
        ``leaf_patch_area_m2`` (textured leaf triangles before masking) and
        ``leaf_masked_area_m2`` (after), in Helios units (metres, before scaling).
    """
    seen: set[int] = set()
    parts: list[tuple[np.ndarray, np.ndarray, int]] = []
    stats = {"leaf_patch_area_m2": 0.0, "leaf_masked_area_m2": 0.0}
    for organ, uuids in _organ_uuids(arch):
        uuids = [u for u in uuids if u not in seen]
        seen.update(uuids)
        if uuids:
            parts.extend(_organ_parts(ctx, uuids, organ, cells_long, stats))
    rest = [u for u in ctx.getAllUUIDs() if u not in seen]
    if rest:
        parts.extend(_organ_parts(ctx, rest, "other", cells_long, stats))
    if not parts:
        raise ValueError("Helios built a plant without any geometry; try a larger age_days")
    return concat_parts(parts) + (stats,)


def _organ_parts(
    ctx: Any, uuids: list[int], organ: str, cells_long: int, stats: dict
) -> list[tuple[np.ndarray, np.ndarray, int]]:
    """Mesh pieces (vertices, triangles, organ index) of one organ's primitives."""
    xyz, uv, textures = _triangle_arrays(ctx, uuids)
    textured = ~np.isnan(uv[:, 0, 0]) & np.array([bool(t) for t in textures])
    parts = []
    plain = ~textured
    if organ == "leaf":
        # untextured "leaf" primitives are the petiolules (leaflet stalks)
        plain_organ = ORGANS.index("petiole")
    else:
        plain_organ = ORGANS.index(organ)
    if plain.any():
        m = int(plain.sum())
        parts.append((xyz[plain].reshape(-1, 3), _seq(m), plain_organ))
    tex_idx = np.flatnonzero(textured)
    for texture in sorted({textures[i] for i in tex_idx}):
        sel = tex_idx[[textures[i] == texture for i in tex_idx]]
        v, t, _ = tessellate_masked(xyz[sel], uv[sel], texture, cells_long)
        if organ == "leaf":
            stats["leaf_patch_area_m2"] += _area(xyz[sel].reshape(-1, 3), _seq(len(sel)))
            stats["leaf_masked_area_m2"] += _area(v, t)
        if len(t):
            parts.append((v, t, ORGANS.index(organ)))
    return parts


def _seq(m: int) -> np.ndarray:
    """(m, 3) triangles over 3 m unshared vertices."""
    return np.arange(3 * m).reshape(m, 3)


def _area(vertices: np.ndarray, triangles: np.ndarray) -> float:
    return float(triangle_areas(vertices, triangles).sum())


def build_helios_plant(
    name: str,
    species: str,
    age_days: float,
    seed: int,
    target_height_m: float,
    overrides: Mapping[str, Any] | None = None,
    plant_class: str = "-",
    cells_long: int = DEFAULT_CELLS_LONG,
) -> PlantMesh:
    """Grow a Helios plant and return it as a :class:`PlantMesh` of the target height.

    Parameters
    ----------
    name : str
        Plant id stored in the mesh.
    species : str
        ``"tomato"`` or ``"pepper"`` (Helios ``tomato`` / ``capsicum``).
    age_days : float
        Plant age handed to Helios.
    seed : int
        Helios random seed (``Context.seedRandomGenerator``): same seed, same plant.
    target_height_m : float
        The plant is scaled uniformly to this height.
    overrides : mapping, optional
        Shoot-parameter overrides (module docstring).
    plant_class : str
        Class label stored in the mesh.
    cells_long : int
        Mask grid resolution for the leaves (:func:`sslnbv.world.alphamask.tessellate_masked`).
    """
    if target_height_m <= 0:
        raise ValueError(f"target_height_m must be positive, got {target_height_m}")
    ctx, arch, plant_id = grow_helios_plant(species, age_days, seed, overrides)
    vertices, triangles, organ, stats = plant_triangles(ctx, arch, cells_long)
    helios_height_m = float(np.ptp(vertices[:, 2]))
    scale = target_height_m / helios_height_m
    vertices = normalize_placement(vertices * scale)
    meta = {
        "source": "helios",
        "helios_species": HELIOS_SPECIES[species],
        "age_days": float(age_days),
        "seed": int(seed),
        "helios_height_m": helios_height_m,
        "scale": scale,
        "leaf_count": int(arch.getPlantLeafCount(plant_id)),
        "leaf_patch_area_m2": stats["leaf_patch_area_m2"] * scale**2,
        "leaf_masked_area_m2": stats["leaf_masked_area_m2"] * scale**2,
    }
    return PlantMesh(name, vertices, triangles, organ, species, plant_class, meta)
