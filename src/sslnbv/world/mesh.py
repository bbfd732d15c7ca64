"""The plant mesh: plain triangles with an organ label per triangle."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

ORGANS: tuple[str, ...] = ("leaf", "stem", "petiole", "fruit", "flower", "other")
"""Organ names; ``PlantMesh.organ`` holds indices into this tuple."""


@dataclass(frozen=True)
class PlantMesh:
    """A plant as a triangle mesh in metres, centred on the origin with its base at z = 0.

    Attributes
    ----------
    name : str
        Plant id (``"T3"``) or the file stem of an external mesh.
    vertices : (n, 3) float
        Vertex positions in metres.
    triangles : (m, 3) int
        Vertex indices of each triangle.
    organ : (m,) int
        Index into :data:`ORGANS` for each triangle.
    species : str
        ``"tomato"``, ``"pepper"`` or ``"external"``.
    plant_class : str
        ``"A"`` (simpler tomato), ``"B"`` (more complex tomato), ``"P"`` (pepper) or ``"-"``.
    """

    name: str
    vertices: np.ndarray
    triangles: np.ndarray
    organ: np.ndarray
    species: str = "external"
    plant_class: str = "-"
    meta: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        v = np.ascontiguousarray(self.vertices, dtype=np.float64)
        t = np.ascontiguousarray(self.triangles, dtype=np.int32)
        o = np.ascontiguousarray(self.organ, dtype=np.uint8)
        if v.ndim != 2 or v.shape[1] != 3 or t.ndim != 2 or t.shape[1] != 3:
            raise ValueError(f"plant {self.name!r}: vertices and triangles must be (n, 3) arrays")
        if len(t) == 0:
            raise ValueError(f"plant {self.name!r}: the mesh has no triangles")
        if not np.all(np.isfinite(v)):
            raise ValueError(f"plant {self.name!r}: the mesh has NaN or infinite vertices")
        if t.min() < 0 or t.max() >= len(v):
            raise ValueError(f"plant {self.name!r}: triangle indices out of range")
        if o.shape != (len(t),):
            raise ValueError(f"plant {self.name!r}: need one organ label per triangle")
        object.__setattr__(self, "vertices", v)
        object.__setattr__(self, "triangles", t)
        object.__setattr__(self, "organ", o)

    @property
    def height_m(self) -> float:
        return float(self.vertices[:, 2].max() - self.vertices[:, 2].min())

    @property
    def area_m2(self) -> float:
        return float(triangle_areas(self.vertices, self.triangles).sum())


def triangle_areas(vertices: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """(m,) area of each triangle in square metres."""
    a, b, c = (vertices[triangles[:, i]] for i in range(3))
    return 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1)


def normalize_placement(vertices: np.ndarray) -> np.ndarray:
    """Centre vertices on the origin in x, y (bounding-box centre) with the base at z = 0."""
    v = np.asarray(vertices, dtype=np.float64)
    lo, hi = v.min(axis=0), v.max(axis=0)
    offset = np.array([(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, lo[2]])
    return v - offset


def toy_plant(
    n_leaves: int = 6, height_m: float = 0.3, seed: int = 0, name: str = "toy"
) -> PlantMesh:
    """A small procedural plant (a stem and flat elliptic leaves) for tests and demos.

    It needs no plant-architecture library, builds in milliseconds and occludes itself,
    so every part of the pipeline can be exercised on it.
    """
    rng = np.random.default_rng(seed)
    verts: list[np.ndarray] = []
    tris: list[np.ndarray] = []
    organs: list[np.ndarray] = []

    def add(v: np.ndarray, t: np.ndarray, organ: str) -> None:
        base = sum(len(x) for x in verts)
        verts.append(v)
        tris.append(t + base)
        organs.append(np.full(len(t), ORGANS.index(organ)))

    # stem: a thin square prism
    r, ring = 0.006, np.array([[1, 1], [-1, 1], [-1, -1], [1, -1]]) * 0.006
    stem_v = np.vstack([np.c_[ring, np.zeros(4)], np.c_[ring, np.full(4, height_m)]])
    stem_t = np.array([[i, (i + 1) % 4, 4 + i] for i in range(4)]
                      + [[(i + 1) % 4, 4 + (i + 1) % 4, 4 + i] for i in range(4)])
    add(stem_v, stem_t, "stem")
    # leaves: ellipses fanned around the stem, 137.5 degree phyllotaxis
    k = 12
    ang = np.linspace(0, 2 * np.pi, k, endpoint=False)
    for i in range(n_leaves):
        z = height_m * (0.25 + 0.7 * i / max(n_leaves - 1, 1))
        phi = np.radians(137.5 * i) + rng.uniform(-0.2, 0.2)
        length, width = rng.uniform(0.08, 0.12), rng.uniform(0.04, 0.06)
        tilt = rng.uniform(-0.4, 0.2)
        local = np.c_[length / 2 * (1 + np.cos(ang)), width / 2 * np.sin(ang), np.zeros(k)]
        local = np.vstack([[length / 2, 0, 0], local])
        ct, st = np.cos(tilt), np.sin(tilt)
        local = local @ np.array([[ct, 0, -st], [0, 1, 0], [st, 0, ct]]).T
        cp, sp = np.cos(phi), np.sin(phi)
        world = local @ np.array([[cp, -sp, 0], [sp, cp, 0], [0, 0, 1]]).T
        world += np.array([r * cp, r * sp, z])
        fan = np.array([[0, 1 + j, 1 + (j + 1) % k] for j in range(k)])
        add(world, fan, "leaf")
    v = normalize_placement(np.vstack(verts))
    return PlantMesh(name, v, np.vstack(tris), np.concatenate(organs), "toy", "-")
