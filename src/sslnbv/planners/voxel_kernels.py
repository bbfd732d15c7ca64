"""Compiled kernels of the Voxel-NBV baseline: map update and candidate information gain.

Three implementations of the same gain, selected by :mod:`sslnbv.planners.voxel`:

* :func:`reference_candidate_gains` — plain numpy, slow, written to be read and trusted;
  the tests compare the fast paths against it;
* :func:`numba_candidate_gains` — CPU, ``parallel=True`` with ``prange`` over rays;
* :func:`torch_candidate_gains` — any torch device (a GPU when one is passed in; the CPU
  works too, which is how the tests check it).

All three sample every ray at the same depths, look up the voxel that contains each
sample (nearest voxel, no interpolation), and treat samples outside the grid as empty
space that carries no gain and blocks nothing. An optional ``region`` (a uint8 grid, see
:func:`surface_region`) limits the voxels whose entropy counts; every voxel still
occludes.

Gain kinds (integer codes shared by the kernels)
------------------------------------------------
``GAIN_TRANSMITTANCE_ENTROPY`` (0)
    ``sum T * H(p)`` with opacity ``sigmoid(1e7 (p - 0.51))`` and ``T`` the shifted
    cumulative product of ``1 - opacity`` (the authors' code).
``GAIN_OCCLUSION_AWARE`` (1)
    ``sum p_vis * H(p)`` with ``p_vis`` the shifted cumulative product of ``1 - p``
    (Isler et al. 2016).
``GAIN_UNOBSERVED`` (2)
    as (1), but only voxels with ``unknown_lo <= p <= unknown_hi`` add their entropy.

Entropies are in nats.
"""

from __future__ import annotations

import os
from typing import TYPE_CHECKING

import numba
import numpy as np

if TYPE_CHECKING:
    import torch

if not {"NUMBA_THREADING_LAYER", "NUMBA_THREADING_LAYER_PRIORITY"} & set(os.environ):
    # OpenMP first: torch runs on OpenMP too, so the two share one thread pool, and an
    # old TBB (found on the development machine) is not probed with a warning per run.
    _LAYERS = ["omp", "tbb", "workqueue"]
    numba.config.THREADING_LAYER_PRIORITY = _LAYERS  # type: ignore[attr-defined]

GAIN_TRANSMITTANCE_ENTROPY = 0
GAIN_OCCLUSION_AWARE = 1
GAIN_UNOBSERVED = 2

OPACITY_SHARPNESS = 1e7
"""Slope of the opacity sigmoid of the transmittance-entropy gain."""
OPACITY_THRESHOLD = 0.51
"""Occupancy probability at which that sigmoid crosses 0.5."""
_SIGMOID_CLIP = 40.0
# exp(-40) = 4e-18 is below float64 epsilon, so clipping the sigmoid argument to +-40
# changes 1 - opacity by less than rounding, and avoids exp overflow under fastmath.
_MIN_TRANSMITTANCE = 1e-12
# A ray whose transmittance fell below this has nothing left to see: its remaining
# samples can add at most 128 * ln 2 * 1e-12 nats, far below any tolerance.

_FASTMATH = {"nsz", "arcp", "contract", "afn", "reassoc"}  # no "nnan"/"ninf"


# --------------------------------------------------------------------------- reference


def _entropy_nats(p: np.ndarray) -> np.ndarray:
    """Binary entropy in nats of occupancy probabilities ``p`` (any shape)."""
    q = np.clip(p, 1e-300, 1.0 - 1e-16)
    return -(q * np.log(q) + (1.0 - q) * np.log(1.0 - q))


def _one_ray_gain(
    probs: np.ndarray, counted: np.ndarray, gain_kind: int, unknown_lo: float,
    unknown_hi: float,
) -> float:
    """Gain of one ray from the occupancy probabilities of its in-grid samples, in order;
    ``counted`` (bool, same shape) marks the samples whose entropy counts."""
    if gain_kind == GAIN_TRANSMITTANCE_ENTROPY:
        arg = np.clip(OPACITY_SHARPNESS * (probs - OPACITY_THRESHOLD), -_SIGMOID_CLIP,
                      _SIGMOID_CLIP)
        opacity = 1.0 / (1.0 + np.exp(-arg))
    else:
        opacity = probs
    transmittance = np.concatenate([[1.0], np.cumprod(1.0 - opacity)[:-1]])
    weight = _entropy_nats(probs)
    if gain_kind == GAIN_UNOBSERVED:
        weight = np.where((probs >= unknown_lo) & (probs <= unknown_hi), weight, 0.0)
    return float(np.sum(transmittance * np.where(counted, weight, 0.0)))


def reference_candidate_gains(
    log_odds: np.ndarray,
    grid_origin_m: np.ndarray,
    voxel_size_m: float,
    ray_origins_m: np.ndarray,
    ray_directions: np.ndarray,
    sample_depths_m: np.ndarray,
    gain_kind: int = GAIN_TRANSMITTANCE_ENTROPY,
    unknown_lo: float = 0.2,
    unknown_hi: float = 0.8,
    region: np.ndarray | None = None,
) -> np.ndarray:
    """Information gain of each candidate view, one ray and one sample at a time.

    Parameters
    ----------
    log_odds : (nx, ny, nz) float
        Occupancy log-odds of the grid.
    grid_origin_m : (3,) float
        World position of the grid's low corner.
    voxel_size_m : float
        Edge length of a voxel.
    ray_origins_m : (c, 3) float
        Camera centre of each candidate.
    ray_directions : (c, r, 3) float
        World-frame ray directions of each candidate, scaled so that a ray parameter
        equals the depth along the optical axis.
    sample_depths_m : (s,) float
        Depths at which every ray is sampled, increasing.
    gain_kind : int
        One of the ``GAIN_*`` codes.
    unknown_lo, unknown_hi : float
        Probability range of "unknown" voxels, used by ``GAIN_UNOBSERVED`` only.
    region : (nx, ny, nz) uint8, optional
        Non-zero where a voxel's entropy counts (default: everywhere).

    Returns
    -------
    gains : (c,) float
        Sum of the per-ray gains of each candidate, in nats.
    """
    shape = np.array(log_odds.shape)
    gains = np.zeros(len(ray_origins_m))
    for c in range(len(ray_origins_m)):
        for direction in ray_directions[c]:
            points_m = ray_origins_m[c] + sample_depths_m[:, None] * direction
            index = np.floor((points_m - grid_origin_m) / voxel_size_m).astype(np.int64)
            inside = np.all((index >= 0) & (index < shape), axis=1)
            if not inside.any():
                continue
            ix, iy, iz = index[inside].T
            probs = 1.0 / (1.0 + np.exp(-log_odds[ix, iy, iz].astype(np.float64)))
            counted = np.ones(len(ix), bool) if region is None else region[ix, iy, iz] > 0
            gains[c] += _one_ray_gain(probs, counted, gain_kind, unknown_lo, unknown_hi)
    return gains


# --------------------------------------------------------------------------- numba


@numba.njit(cache=True, fastmath=_FASTMATH, inline="always")
def _sample_terms(
    log_odds_value: float, gain_kind: int, unknown_lo: float, unknown_hi: float
) -> tuple[float, float]:
    """(entropy weight, 1 - opacity) of one sample from its voxel's log-odds."""
    e = np.exp(-log_odds_value)
    p = 1.0 / (1.0 + e)
    # H(p) in nats written in log-odds: (1 - p) * l + log(1 + exp(-l)).
    weight = (1.0 - p) * log_odds_value + np.log1p(e)
    if gain_kind == GAIN_TRANSMITTANCE_ENTROPY:
        arg = OPACITY_SHARPNESS * (p - OPACITY_THRESHOLD)
        if arg > _SIGMOID_CLIP:
            transmit = 1.0 / (1.0 + np.exp(_SIGMOID_CLIP))
        elif arg < -_SIGMOID_CLIP:
            transmit = 1.0
        else:
            transmit = 1.0 - 1.0 / (1.0 + np.exp(-arg))
    else:
        transmit = 1.0 - p
        if gain_kind == GAIN_UNOBSERVED and (p < unknown_lo or p > unknown_hi):
            weight = 0.0
    return weight, transmit


@numba.njit(cache=True, inline="always", fastmath=_FASTMATH)
def _clip_axis(origin: float, direction: float, lo: float, hi: float, t_enter: float,
               t_exit: float) -> tuple[float, float]:
    """``(t_enter, t_exit)`` narrowed to where the ray lies between ``lo`` and ``hi`` on
    one axis (``t_enter > t_exit``: never)."""
    if direction != 0.0:
        t0, t1 = (lo - origin) / direction, (hi - origin) / direction
        if t0 > t1:
            t0, t1 = t1, t0
        return max(t_enter, t0), min(t_exit, t1)
    if origin < lo or origin > hi:
        return np.inf, -np.inf
    return t_enter, t_exit


@numba.njit(cache=True, fastmath=_FASTMATH, inline="always")
def _slab_interval(
    origin: np.ndarray, direction: np.ndarray, lo: np.ndarray, hi: np.ndarray
) -> tuple[float, float]:
    """Ray parameters where ``origin + t * direction`` enters and leaves the box."""
    t_enter, t_exit = -np.inf, np.inf
    for a in range(3):
        t_enter, t_exit = _clip_axis(origin[a], direction[a], lo[a], hi[a], t_enter, t_exit)
    return t_enter, t_exit


@numba.njit(cache=True)
def _ray_gain(
    log_odds: np.ndarray, lo: np.ndarray, hi: np.ndarray, voxel_size_m: float,
    origin: np.ndarray, direction: np.ndarray, depths_m: np.ndarray, depth_step_m: float,
    gain_kind: int, unknown_lo: float, unknown_hi: float, region: np.ndarray,
    use_region: bool, blocks: np.ndarray, use_blocks: bool,
) -> float:
    """Gain of one ray; only the samples inside the grid's box are visited, and with
    ``use_blocks`` only those in a block of :func:`_gain_blocks`."""
    t_enter, t_exit = _slab_interval(origin, direction, lo, hi)
    if t_exit < t_enter:
        return 0.0
    # One sample of slack each side; the index check below is what decides.
    k0 = max(0, int(np.floor((t_enter - depths_m[0]) / depth_step_m)) - 1)
    k1 = min(len(depths_m), int(np.ceil((t_exit - depths_m[0]) / depth_step_m)) + 2)
    nx, ny, nz = log_odds.shape
    total, transmittance = 0.0, 1.0
    # Runs of equal log-odds (unseen prior, cleared space) are the rule along a ray:
    # reuse the last sample's terms instead of recomputing exp and log1p (exact).
    last_value, weight, transmit = np.nan, 0.0, 1.0
    for k in range(k0, k1):
        # Same operations in the same order as the reference (no fastmath here), so a
        # sample on a voxel face falls in the same voxel in both.
        t = depths_m[k]
        ix = int(np.floor((origin[0] + t * direction[0] - lo[0]) / voxel_size_m))
        iy = int(np.floor((origin[1] + t * direction[1] - lo[1]) / voxel_size_m))
        iz = int(np.floor((origin[2] + t * direction[2] - lo[2]) / voxel_size_m))
        if ix < 0 or iy < 0 or iz < 0 or ix >= nx or iy >= ny or iz >= nz:
            continue
        if use_blocks and not blocks[ix >> _BLOCK_SHIFT, iy >> _BLOCK_SHIFT,
                                     iz >> _BLOCK_SHIFT]:
            continue  # adds nothing, transmits exactly 1: skipping it is exact
        value = np.float64(log_odds[ix, iy, iz])  # float32 maths would cost 1e-7 rel.
        if value != last_value:
            last_value = value
            weight, transmit = _sample_terms(value, gain_kind, unknown_lo, unknown_hi)
        if not use_region or region[ix, iy, iz]:
            total += transmittance * weight
        transmittance *= transmit
        if transmittance < _MIN_TRANSMITTANCE:
            break
    return total


@numba.njit(cache=True, parallel=True)
def _numba_ray_gains(
    log_odds: np.ndarray, lo: np.ndarray, hi: np.ndarray, voxel_size_m: float,
    ray_origins_m: np.ndarray, ray_directions: np.ndarray, depths_m: np.ndarray,
    depth_step_m: float, gain_kind: int, unknown_lo: float, unknown_hi: float,
    region: np.ndarray, use_region: bool, blocks: np.ndarray, use_blocks: bool,
) -> np.ndarray:
    """(c, r) gain of every ray of every candidate."""
    n_cand, n_rays = ray_directions.shape[0], ray_directions.shape[1]
    out = np.zeros((n_cand, n_rays))
    for flat in numba.prange(n_cand * n_rays):
        c, r = flat // n_rays, flat % n_rays
        out[c, r] = _ray_gain(log_odds, lo, hi, voxel_size_m, ray_origins_m[c],
                              ray_directions[c, r], depths_m, depth_step_m,
                              gain_kind, unknown_lo, unknown_hi, region, use_region,
                              blocks, use_blocks)
    return out


def _uniform_step(sample_depths_m: np.ndarray) -> float:
    """The spacing of evenly spaced depths (the compiled kernels need even spacing)."""
    if len(sample_depths_m) == 1:
        return 1.0
    step = float(sample_depths_m[1] - sample_depths_m[0])
    if not np.allclose(np.diff(sample_depths_m), step, rtol=1e-9, atol=1e-12) or step <= 0:
        raise ValueError("the compiled kernels need evenly spaced, increasing sample depths")
    return step


def numba_candidate_gains(
    log_odds: np.ndarray,
    grid_origin_m: np.ndarray,
    voxel_size_m: float,
    ray_origins_m: np.ndarray,
    ray_directions: np.ndarray,
    sample_depths_m: np.ndarray,
    gain_kind: int = GAIN_TRANSMITTANCE_ENTROPY,
    unknown_lo: float = 0.2,
    unknown_hi: float = 0.8,
    region: np.ndarray | None = None,
) -> np.ndarray:
    """Same as :func:`reference_candidate_gains`, compiled for the CPU (numba)."""
    lo = np.asarray(grid_origin_m, dtype=np.float64)
    hi = lo + np.array(log_odds.shape) * voxel_size_m
    use_region = region is not None
    region = np.ascontiguousarray(region, dtype=np.uint8) if use_region else _NO_REGION
    # Empty-space skipping where it is exact: the region decides which entropy counts,
    # and the transmittance-entropy opacity of any p < 0.5 is exactly 0.
    use_blocks = use_region and gain_kind == GAIN_TRANSMITTANCE_ENTROPY
    blocks = _gain_blocks(log_odds, region) if use_blocks else _NO_REGION
    per_ray = _numba_ray_gains(
        log_odds, lo, hi, float(voxel_size_m),
        np.ascontiguousarray(ray_origins_m, dtype=np.float64),
        np.ascontiguousarray(ray_directions, dtype=np.float64),
        np.ascontiguousarray(sample_depths_m, dtype=np.float64),
        _uniform_step(sample_depths_m), int(gain_kind), float(unknown_lo), float(unknown_hi),
        region, use_region, blocks, use_blocks,
    )
    return per_ray.sum(axis=1)


_NO_REGION = np.ones((1, 1, 1), dtype=np.uint8)  # a typed stand-in the kernel never reads

_BLOCK_SHIFT = 2
"""Blocks of :func:`_gain_blocks` are 2**2 = 4 voxels on a side."""


@numba.njit(cache=True, parallel=True)
def _gain_blocks(log_odds: np.ndarray, region: np.ndarray) -> np.ndarray:
    """(nx/4, ny/4, nz/4) uint8, 1 for the 4^3-voxel blocks that hold a voxel in
    ``region`` or one with p >= 0.5 (log-odds >= 0).

    A sample anywhere else adds no entropy (outside the region) and, under the
    transmittance-entropy gain, transmits exactly 1 (its opacity sigmoid is clipped to 0),
    so the ray kernel skips it with the same result bit for bit. The blocks fit in cache
    where the grid (tens of MB) does not: scoring is two to three times faster.
    """
    nx, ny, nz = log_odds.shape
    size = 1 << _BLOCK_SHIFT
    out = np.zeros(((nx + size - 1) >> _BLOCK_SHIFT, (ny + size - 1) >> _BLOCK_SHIFT,
                    (nz + size - 1) >> _BLOCK_SHIFT), dtype=np.uint8)
    for bi in numba.prange(out.shape[0]):  # each task owns one slab of blocks
        for i in range(bi * size, min((bi + 1) * size, nx)):
            for j in range(ny):
                for k in range(nz):
                    if region[i, j, k] or log_odds[i, j, k] >= 0.0:
                        out[bi, j >> _BLOCK_SHIFT, k >> _BLOCK_SHIFT] = 1
    return out


# --------------------------------------------------------------------------- torch


def torch_candidate_gains(
    log_odds: np.ndarray,
    grid_origin_m: np.ndarray,
    voxel_size_m: float,
    ray_origins_m: np.ndarray,
    ray_directions: np.ndarray,
    sample_depths_m: np.ndarray,
    gain_kind: int = GAIN_TRANSMITTANCE_ENTROPY,
    unknown_lo: float = 0.2,
    unknown_hi: float = 0.8,
    region: np.ndarray | None = None,
    device: str | torch.device = "cpu",
    max_samples_per_chunk: int = 1 << 22,
) -> np.ndarray:
    """Same as :func:`reference_candidate_gains`, batched in torch on ``device``.

    ``log_odds`` may already be a torch tensor on ``device`` (saves the upload).
    Rays are processed in chunks of at most ``max_samples_per_chunk`` samples.
    """
    import torch

    dev = torch.device(device)
    grid = torch.as_tensor(log_odds, device=dev).to(torch.float64)
    shape = torch.tensor(grid.shape, device=dev)
    flat_grid = grid.reshape(-1)
    flat_region = (None if region is None else
                   torch.as_tensor(np.asarray(region), device=dev).reshape(-1) > 0)
    lo = torch.as_tensor(np.asarray(grid_origin_m, dtype=np.float64), device=dev)
    depths = torch.as_tensor(np.asarray(sample_depths_m, dtype=np.float64), device=dev)
    origins = torch.as_tensor(np.asarray(ray_origins_m, dtype=np.float64), device=dev)
    dirs = torch.as_tensor(np.asarray(ray_directions, dtype=np.float64), device=dev)
    n_cand, n_rays = dirs.shape[:2]
    owner = torch.arange(n_cand, device=dev).repeat_interleave(n_rays)  # (c * r,)
    flat_origins, flat_dirs = origins[owner], dirs.reshape(-1, 3)
    rays_per_chunk = max(1, max_samples_per_chunk // len(depths))
    gains = torch.zeros(n_cand, dtype=torch.float64, device=dev)
    for start in range(0, n_cand * n_rays, rays_per_chunk):
        part = slice(start, start + rays_per_chunk)
        points_m = (flat_origins[part, None, :]
                    + depths[None, :, None] * flat_dirs[part, None, :])  # (r, s, 3)
        index = torch.floor((points_m - lo) / voxel_size_m).long()
        inside = ((index >= 0) & (index < shape)).all(dim=-1)  # (r, s)
        index = torch.where(inside[..., None], index, torch.zeros_like(index))
        flat = (index[..., 0] * shape[1] + index[..., 1]) * shape[2] + index[..., 2]
        counted = inside if flat_region is None else inside & flat_region[flat]
        per_ray = _torch_rays_gain(flat_grid[flat], inside, counted, gain_kind, unknown_lo,
                                   unknown_hi)
        gains.index_add_(0, owner[part], per_ray)
    return gains.cpu().numpy()


def _torch_rays_gain(
    values: torch.Tensor, inside: torch.Tensor, counted: torch.Tensor, gain_kind: int,
    unknown_lo: float, unknown_hi: float,
) -> torch.Tensor:
    """(r,) gain of each ray of a batch from the (r, s) log-odds of its samples;
    ``counted`` marks the in-grid samples whose entropy counts."""
    import torch

    probs = torch.sigmoid(values)
    q = probs.clamp(1e-300, 1.0 - 1e-16)
    weight = -(q * torch.log(q) + (1.0 - q) * torch.log1p(-q))
    if gain_kind == GAIN_TRANSMITTANCE_ENTROPY:
        arg = (OPACITY_SHARPNESS * (probs - OPACITY_THRESHOLD)).clamp(-_SIGMOID_CLIP,
                                                                      _SIGMOID_CLIP)
        transmit = 1.0 - torch.sigmoid(arg)
    else:
        transmit = 1.0 - probs
        if gain_kind == GAIN_UNOBSERVED:
            weight = torch.where((probs >= unknown_lo) & (probs <= unknown_hi), weight, 0.0)
    # Outside the grid: no gain, no occlusion; outside the region: no gain.
    weight = torch.where(counted, weight, 0.0)
    transmit = torch.where(inside, transmit, 1.0)
    transmittance = torch.cumprod(transmit, dim=1)
    transmittance = torch.cat([torch.ones_like(transmittance[:, :1]),
                               transmittance[:, :-1]], dim=1)
    return (transmittance * weight).sum(dim=1)


# --------------------------------------------------------------------------- gain region


def surface_region(log_odds: np.ndarray, radius_voxels: int) -> np.ndarray:
    """(nx, ny, nz) uint8: 1 within ``radius_voxels`` (Euclidean, in voxels) of a voxel
    that is occupied (p > 0.5), 0 elsewhere."""
    r = int(radius_voxels)
    span = np.arange(-r, r + 1)
    offsets = np.stack(np.meshgrid(span, span, span, indexing="ij"), -1).reshape(-1, 3)
    offsets = offsets[(offsets**2).sum(axis=1) <= r * r]
    region = np.zeros(log_odds.shape, dtype=np.uint8)
    _dilate_occupied(region, log_odds, offsets)
    return region


@numba.njit(cache=True)
def _dilate_occupied(region: np.ndarray, log_odds: np.ndarray, offsets: np.ndarray) -> None:
    """Set ``region`` to 1 at every ``offset`` from a voxel with log-odds > 0 (one pass
    over the grid: ``np.argwhere`` on it cost 40 ms a step)."""
    nx, ny, nz = region.shape
    for ci in range(nx):
        for cj in range(ny):
            for ck in range(nz):
                if not log_odds[ci, cj, ck] > 0.0:  # NaN is not occupied
                    continue
                for m in range(len(offsets)):
                    i, j, k = ci + offsets[m, 0], cj + offsets[m, 1], ck + offsets[m, 2]
                    if 0 <= i < nx and 0 <= j < ny and 0 <= k < nz:
                        region[i, j, k] = 1


# --------------------------------------------------------------------------- map update


@numba.njit(cache=True, inline="always", fastmath=_FASTMATH)
def _dda_axis(start: float, seg: float, lo: float, voxel_size_m: float, n: int,
              t_enter: float) -> tuple[int, int, float, float]:
    """One axis of the 3D DDA: (first voxel index, step, t of the first face crossing,
    t between two crossings)."""
    i = min(max(int(np.floor((start + t_enter * seg - lo) / voxel_size_m)), 0), n - 1)
    if seg > 0.0:
        return i, 1, (lo + (i + 1) * voxel_size_m - start) / seg, voxel_size_m / seg
    if seg < 0.0:
        return i, -1, (lo + i * voxel_size_m - start) / seg, -voxel_size_m / seg
    return i, 0, np.inf, np.inf


@numba.njit(cache=True, fastmath=_FASTMATH)
def _mark_traversed(
    flags: np.ndarray, lo: np.ndarray, hi: np.ndarray, voxel_size_m: float,
    start_m: np.ndarray, end_m: np.ndarray,
) -> None:
    """Set ``flags`` to 1 in every voxel the segment start -> end crosses (3D DDA).

    Scalars only, no per-ray arrays: a scan casts some 80,000 rays, and the arrays'
    allocations made this kernel four times slower.
    """
    sx, sy, sz = end_m[0] - start_m[0], end_m[1] - start_m[1], end_m[2] - start_m[2]
    t_enter, t_exit = _clip_axis(start_m[0], sx, lo[0], hi[0], -np.inf, np.inf)
    t_enter, t_exit = _clip_axis(start_m[1], sy, lo[1], hi[1], t_enter, t_exit)
    t_enter, t_exit = _clip_axis(start_m[2], sz, lo[2], hi[2], t_enter, t_exit)
    t_enter, t_exit = max(t_enter, 0.0), min(t_exit, 1.0)
    if t_exit < t_enter:
        return
    nx, ny, nz = flags.shape
    ix, stx, tx, dx = _dda_axis(start_m[0], sx, lo[0], voxel_size_m, nx, t_enter)
    iy, sty, ty, dy = _dda_axis(start_m[1], sy, lo[1], voxel_size_m, ny, t_enter)
    iz, stz, tz, dz = _dda_axis(start_m[2], sz, lo[2], voxel_size_m, nz, t_enter)
    for _ in range(nx + ny + nz + 3):
        flags[ix, iy, iz] = 1
        # Step along the axis whose next face is nearest (ties: the lowest axis).
        if ty < tx:
            axis = 2 if tz < ty else 1
        else:
            axis = 2 if tz < tx else 0
        if axis == 0:
            ix += stx
            if tx > t_exit or ix < 0 or ix >= nx:
                return
            tx += dx
        elif axis == 1:
            iy += sty
            if ty > t_exit or iy < 0 or iy >= ny:
                return
            ty += dy
        else:
            iz += stz
            if tz > t_exit or iz < 0 or iz >= nz:
                return
            tz += dz


@numba.njit(cache=True, parallel=True, fastmath=_FASTMATH)
def _mark_scan(
    flags: np.ndarray, lo: np.ndarray, hi: np.ndarray, voxel_size_m: float,
    camera_m: np.ndarray, endpoints_m: np.ndarray, hit: np.ndarray,
) -> None:
    """Flag one scan: 1 = traversed (free), 2 = a hit endpoint (occupied wins)."""
    for n in numba.prange(len(endpoints_m)):
        _mark_traversed(flags, lo, hi, voxel_size_m, camera_m, endpoints_m[n])
    # Second pass after all traversals: a surface voxel crossed by a grazing ray of the
    # same scan stays occupied (OctoMap's rule) instead of being eroded.
    nx, ny, nz = flags.shape
    for n in range(len(endpoints_m)):
        if not hit[n]:
            continue
        ix = int(np.floor((endpoints_m[n, 0] - lo[0]) / voxel_size_m))
        iy = int(np.floor((endpoints_m[n, 1] - lo[1]) / voxel_size_m))
        iz = int(np.floor((endpoints_m[n, 2] - lo[2]) / voxel_size_m))
        if 0 <= ix < nx and 0 <= iy < ny and 0 <= iz < nz:
            flags[ix, iy, iz] = 2


@numba.njit(cache=True, parallel=True)
def _apply_flags(
    log_odds: np.ndarray, flags: np.ndarray, free_update: float, hit_update: float,
    clamp_lo: float, clamp_hi: float,
) -> None:
    """Add one update per flagged voxel and clamp, in place."""
    flat_l, flat_f = log_odds.reshape(-1), flags.reshape(-1)
    for i in numba.prange(flat_l.size):
        f = flat_f[i]
        if f == 0:
            continue
        value = flat_l[i] + (hit_update if f == 2 else free_update)
        flat_l[i] = min(max(value, clamp_lo), clamp_hi)


def integrate_scan(
    log_odds: np.ndarray,
    grid_origin_m: np.ndarray,
    voxel_size_m: float,
    camera_m: np.ndarray,
    endpoints_m: np.ndarray,
    hit: np.ndarray,
    free_update: float,
    hit_update: float,
    clamp: tuple[float, float],
) -> None:
    """Update ``log_odds`` in place with one scan (each voxel at most once).

    Parameters
    ----------
    log_odds : (nx, ny, nz) float32, C-contiguous
        The map; modified in place (it is large, and the map is the planner's state).
    grid_origin_m : (3,) float
        World position of the grid's low corner.
    voxel_size_m : float
        Edge length of a voxel.
    camera_m : (3,) float
        Camera centre the rays start from.
    endpoints_m : (n, 3) float
        Ray ends in world coordinates.
    hit : (n,) bool
        Whether each endpoint is a measured surface (else the ray is free throughout).
    free_update, hit_update : float
        Log-odds added to traversed voxels and to hit voxels.
    clamp : (float, float)
        Log-odds bounds after the update.
    """
    lo = np.asarray(grid_origin_m, dtype=np.float64)
    hi = lo + np.array(log_odds.shape) * voxel_size_m
    flags = np.zeros(log_odds.shape, dtype=np.uint8)
    _mark_scan(flags, lo, hi, float(voxel_size_m), np.asarray(camera_m, dtype=np.float64),
               np.ascontiguousarray(endpoints_m, dtype=np.float64),
               np.ascontiguousarray(hit, dtype=np.bool_))
    _apply_flags(log_odds, flags, float(free_update), float(hit_update), float(clamp[0]),
                 float(clamp[1]))
