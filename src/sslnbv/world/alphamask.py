"""Turn alpha-masked textured triangles into plain triangles that follow the mask.

Plant-model leaves are usually a few textured triangles (or quads) whose texture has an
alpha channel: a renderer that ignores the mask sees rectangles instead of leaflets. Here
each textured triangle is replaced by the opaque cells of a grid laid over its texture:

1. the texture's alpha channel is averaged onto a grid of ``cells_long`` cells along its
   longer side (a cell is opaque when more than half of it is);
2. every cell whose centre lies inside the triangle's UV triangle belongs to that triangle;
3. per grid row, consecutive opaque cells of one triangle are merged into a run and each
   run becomes one quad (two triangles), mapped to 3D through the triangle's own
   UV -> 3D affine map.

Step 2 and 3 depend only on the texture and the UV triangle, so they are cached: a plant
whose leaflets all share one UV layout costs one rasterisation per distinct UV triangle.

UV convention: ``u`` runs left to right and ``v`` bottom to top of the image (OBJ and
Helios both use it), so image row 0 is ``v = 1``.
"""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path
from typing import Any

import numpy as np

DEFAULT_CELLS_LONG = 28
"""Grid cells along the texture's longer side (about 2 mm on a 6 cm leaflet)."""

_QUAD_SPLIT = np.array([[0, 1, 2], [0, 2, 3]])
"""Two triangles of a quad with corners in order (u0 v0, u1 v0, u1 v1, u0 v1)."""


_ALPHA: dict[str, np.ndarray | None] = {}
"""Alpha channels by texture key (a file path, or a name given to an in-memory image)."""


def alpha_of_image(image: Any) -> np.ndarray | None:
    """(h, w) float alpha in [0, 1] of a PIL image, or None when nothing is transparent."""
    has_alpha = image.mode in ("RGBA", "LA", "PA") or "transparency" in image.info
    if not has_alpha:
        return None
    alpha = np.asarray(image.convert("RGBA"), dtype=np.float32)[:, :, 3] / 255.0
    return alpha if alpha.min() < 0.5 else None


def register_alpha(key: str, image: Any) -> str:
    """Remember the alpha channel of an in-memory PIL image under ``key``; returns ``key``."""
    if key not in _ALPHA:
        _ALPHA[key] = alpha_of_image(image)
    return key


def load_alpha(key: str) -> np.ndarray | None:
    """(h, w) float alpha in [0, 1] of a texture, or None when it has no transparency.

    ``key`` is a registered name (:func:`register_alpha`) or an image file path.

    Raises
    ------
    ValueError
        If the image cannot be read.
    """
    if key not in _ALPHA:
        from PIL import Image

        try:
            with Image.open(key) as im:
                im.load()
                _ALPHA[key] = alpha_of_image(im)
        except OSError as exc:
            raise ValueError(f"cannot read texture image {key!r}: {exc}") from exc
    return _ALPHA[key]


@lru_cache(maxsize=64)
def mask_grid(path: str, cells_long: int = DEFAULT_CELLS_LONG) -> np.ndarray:
    """(rows, cols) bool opacity grid of a texture; row 0 is ``v = 0`` (the image bottom).

    Raises
    ------
    ValueError
        If the image has no alpha channel with transparent pixels.
    """
    alpha = load_alpha(path)
    if alpha is None:
        raise ValueError(f"texture {path!r} has no transparent pixels; nothing to mask")
    h_px, w_px = alpha.shape
    scale = cells_long / max(h_px, w_px)
    rows, cols = max(1, round(h_px * scale)), max(1, round(w_px * scale))
    r_edges = np.linspace(0, h_px, rows + 1).astype(int)
    c_edges = np.linspace(0, w_px, cols + 1).astype(int)
    # mean alpha per cell via a summed-area table
    sat = np.zeros((h_px + 1, w_px + 1))
    sat[1:, 1:] = alpha.cumsum(0).cumsum(1)
    r0, r1, c0, c1 = r_edges[:-1, None], r_edges[1:, None], c_edges[None, :-1], c_edges[None, 1:]
    total = sat[r1, c1] - sat[r0, c1] - sat[r1, c0] + sat[r0, c0]
    mean = total / np.maximum((r1 - r0) * (c1 - c0), 1)
    return np.ascontiguousarray((mean > 0.5)[::-1])  # flip rows so row 0 is v = 0


def _barycentric(points: np.ndarray, tri: np.ndarray) -> np.ndarray:
    """(n, 2) weights (w1, w2) of points in triangle (a, b, c): p = a + w1 (b-a) + w2 (c-a)."""
    e1, e2 = tri[1] - tri[0], tri[2] - tri[0]
    det = e1[0] * e2[1] - e1[1] * e2[0]
    d = points - tri[0]
    w1 = (d[:, 0] * e2[1] - d[:, 1] * e2[0]) / det
    w2 = (e1[0] * d[:, 1] - e1[1] * d[:, 0]) / det
    return np.c_[w1, w2]


def _row_runs(row: np.ndarray) -> list[tuple[int, int]]:
    """Half-open column ranges ``[start, stop)`` of the True runs in a 1-D bool array."""
    padded = np.r_[False, row, False].astype(np.int8)
    edges = np.flatnonzero(np.diff(padded))
    return list(zip(edges[::2].tolist(), edges[1::2].tolist(), strict=True))


@lru_cache(maxsize=4096)
def _triangle_quads(path: str, cells_long: int, uv_key: tuple[float, ...]) -> np.ndarray:
    """(q, 4, 2) barycentric weights of the mask quads that belong to one UV triangle.

    An empty result means the triangle holds no cell centre: the caller decides by
    sampling the mask at the centroid.
    """
    grid = mask_grid(path, cells_long)
    rows, cols = grid.shape
    tri = np.asarray(uv_key, dtype=np.float64).reshape(3, 2)
    lo, hi = tri.min(axis=0), tri.max(axis=0)
    c0, c1 = max(int(np.floor(lo[0] * cols)), 0), min(int(np.ceil(hi[0] * cols)), cols)
    r0, r1 = max(int(np.floor(lo[1] * rows)), 0), min(int(np.ceil(hi[1] * rows)), rows)
    e1, e2 = tri[1] - tri[0], tri[2] - tri[0]
    if c1 <= c0 or r1 <= r0 or abs(e1[0] * e2[1] - e1[1] * e2[0]) < 1e-12:
        return np.zeros((0, 4, 2))
    cc, rr = np.meshgrid(np.arange(c0, c1), np.arange(r0, r1))
    centres = np.c_[(cc.ravel() + 0.5) / cols, (rr.ravel() + 0.5) / rows]
    w = _barycentric(centres, tri)
    eps = 1e-9
    inside = (w[:, 0] >= -eps) & (w[:, 1] >= -eps) & (w.sum(axis=1) <= 1 + eps)
    own = inside.reshape(cc.shape) & grid[r0:r1, c0:c1]
    corners_uv = []
    for i, row in enumerate(own):
        v0, v1 = (r0 + i) / rows, (r0 + i + 1) / rows
        for s, e in _row_runs(row):
            u0, u1 = (c0 + s) / cols, (c0 + e) / cols
            corners_uv.append([[u0, v0], [u1, v0], [u1, v1], [u0, v1]])
    if not corners_uv:
        return np.zeros((0, 4, 2))
    quads_uv = np.asarray(corners_uv)
    return _barycentric(quads_uv.reshape(-1, 2), tri).reshape(-1, 4, 2)


def _centroid_opaque(path: str, uv: np.ndarray) -> bool:
    """Whether the texture is opaque at the UV centroid of a triangle."""
    alpha = load_alpha(path)
    if alpha is None:
        return True
    h_px, w_px = alpha.shape
    u, v = uv.mean(axis=0)
    col = int(np.clip(u * w_px, 0, w_px - 1))
    row = int(np.clip((1.0 - v) * h_px, 0, h_px - 1))
    return bool(alpha[row, col] > 0.5)


def tessellate_masked(
    tri_xyz: np.ndarray,
    tri_uv: np.ndarray,
    texture_path: str | Path,
    cells_long: int = DEFAULT_CELLS_LONG,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Replace alpha-textured triangles by triangles covering only their opaque texels.

    Parameters
    ----------
    tri_xyz : (m, 3, 3) float
        Corner positions of each textured triangle.
    tri_uv : (m, 3, 2) float
        Texture coordinates of the same corners (``v`` up, OBJ convention).
    texture_path : str or Path
        Image whose alpha channel is the mask.
    cells_long : int
        Grid cells along the texture's longer side.

    Returns
    -------
    vertices : (n, 3) float
        New vertex positions (four per quad, three per triangle kept whole).
    triangles : (k, 3) int
        New triangles, two per quad.
    source : (k,) int
        Index of the input triangle each new triangle came from.
    """
    path = str(texture_path)
    tri_xyz = np.asarray(tri_xyz, dtype=np.float64)
    tri_uv = np.asarray(tri_uv, dtype=np.float64)
    if load_alpha(path) is None:  # no transparency: keep the triangles as they are
        m = len(tri_xyz)
        return tri_xyz.reshape(-1, 3), np.arange(3 * m).reshape(m, 3), np.arange(m)
    keys = np.round(tri_uv.reshape(len(tri_uv), 6), 6)
    uniq, inverse = np.unique(keys, axis=0, return_inverse=True)
    inverse = inverse.ravel()
    verts: list[np.ndarray] = []
    tris: list[np.ndarray] = []
    src: list[np.ndarray] = []
    n_verts = 0
    for k, key in enumerate(uniq):
        members = np.flatnonzero(inverse == k)
        w = _triangle_quads(path, cells_long, tuple(key.tolist()))
        if len(w) == 0:
            if _centroid_opaque(path, key.reshape(3, 2)):  # too small for a cell: keep it
                verts.append(tri_xyz[members].reshape(-1, 3))
                tris.append(n_verts + np.arange(3 * len(members)).reshape(-1, 3))
                src.append(members)
                n_verts += 3 * len(members)
            continue
        a = tri_xyz[members, 0]
        e1, e2 = tri_xyz[members, 1] - a, tri_xyz[members, 2] - a
        # (g, q, 4, 3) quad corners in 3D
        p = (a[:, None, None] + w[None, :, :, :1] * e1[:, None, None]
             + w[None, :, :, 1:] * e2[:, None, None])
        n_quads = p.shape[0] * p.shape[1]
        base = n_verts + 4 * np.arange(n_quads)[:, None, None]
        verts.append(p.reshape(-1, 3))
        tris.append((base + _QUAD_SPLIT).reshape(-1, 3))
        src.append(np.repeat(members, 2 * len(w)))
        n_verts += 4 * n_quads
    if not verts:
        return np.zeros((0, 3)), np.zeros((0, 3), dtype=np.int64), np.zeros(0, dtype=np.int64)
    return np.concatenate(verts), np.concatenate(tris), np.concatenate(src)
