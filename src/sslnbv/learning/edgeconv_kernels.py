"""Fused CPU kernels of one dense EdgeConv block (PU-GAN, Li et al. 2019; PC-NBV's feature
extractor), forward and hand-written backward, behind a ``torch.autograd.Function``.

Per point and neighbour (an *edge*, B * N * k of them) a block is a chain of tiny matrix
products (growth g outputs), BatchNorm and ReLU, then a max over the k neighbours. In
PyTorch's eager mode each step is a memory-bound pass over (B * N * k, g) rows, the max's
backward alone four of them (a `fast` training step spent 60 % of its time there). Here a
layer is one pass per cloud over its k N edges (64 KB a channel block with the `fast`
preset: in cache), channels as rows so every loop runs along a contiguous row and
vectorises whatever g is. BatchNorm needs the whole batch's statistics between layers, so
the passes go layer by layer, cloud by cloud, on one thread.

The per-point part of every layer (the x_i columns) is a proper matrix product and stays
in PyTorch: the kernels take it as ``centre`` (B, (L+1) g, N), rows ``[a, p, c_1, ...,
c_{L-1}]``, where layer 0's pre-activation of edge (i, j) is ``a[j] + p[i]`` and layer l's
is ``c_l[i]`` plus its edge inputs [z_{l-1}, ..., z_0] (newest first) times W_l[:, :l g].
"""

from __future__ import annotations

import numba
import numpy as np
import torch
from torch import nn
from torch.autograd.function import once_differentiable

_ZERO = np.float32(0.0)


# -- per-cloud building blocks: rows are channels, columns the k N edges (neighbour-major:
# edge (n, j) is column j N + n, so a max or sum over the neighbours and the broadcast of a
# per-point row are k contiguous row segments) -----------------------------------------------
_FAST = {"contract", "reassoc"}  # FMA and vectorised sums; NaN and inf keep their meaning


@numba.njit(cache=True, fastmath=_FAST)
def _linear_acc(w, z, u):
    """u += w @ z: w (g, c), z (c, E), u (g, E). Four inputs per pass over a row of u."""
    c, n = w.shape[1], z.shape[1]
    for o in range(w.shape[0]):
        for i in range(0, c - 3, 4):
            w0, w1, w2, w3 = w[o, i], w[o, i + 1], w[o, i + 2], w[o, i + 3]
            for e in range(n):
                u[o, e] += w0 * z[i, e] + w1 * z[i + 1, e] + w2 * z[i + 2, e] + w3 * z[i + 3, e]
        for i in range(c - c % 4, c):
            wi = w[o, i]
            for e in range(n):
                u[o, e] += wi * z[i, e]


@numba.njit(cache=True, fastmath=_FAST)
def _outer_acc(du, z, dw):
    """dw += du @ z^T: du (g, E), z (c, E), dw (g, c)."""
    for o in range(du.shape[0]):
        for i in range(z.shape[0]):
            s = np.float32(0.0)
            for e in range(du.shape[1]):
                s += du[o, e] * z[i, e]
            dw[o, i] += s


@numba.njit(cache=True)
def _relu_affine(u, scale, shift, z):
    """z = relu(u * scale + shift) per channel: u, z (c, E); scale, shift (c,). NaN stays."""
    for i in range(u.shape[0]):
        s, t = scale[i], shift[i]
        for e in range(u.shape[1]):
            v = u[i, e] * s + t
            z[i, e] = _ZERO if v < _ZERO else v


@numba.njit(cache=True)
def _max_k(z, out, arg):
    """out[c, n] = max_j z[c, j N + n] and its first argmax; NaN wins, as in torch.amax.
    z (c, k N); out, arg (c, N)."""
    n_points = out.shape[1]
    for i in range(z.shape[0]):
        best, best_j = out[i], arg[i]
        best[:], best_j[:] = z[i, :n_points], 0
        for j in range(1, z.shape[1] // n_points):
            zj, jj = z[i, j * n_points:(j + 1) * n_points], np.int32(j)
            for n in range(n_points):
                wins = (zj[n] > best[n]) | (zj[n] != zj[n])  # branch-free: vectorised
                best[n] = zj[n] if wins else best[n]
                best_j[n] = jj if wins else best_j[n]


@numba.njit(cache=True)
def _route_max(grad, arg, dz):
    """The max's backward: dz[c, arg[c, n] N + n] += grad[c, n]. grad, arg (c, N)."""
    n_points = grad.shape[1]
    for i in range(grad.shape[0]):
        for n in range(n_points):
            dz[i, arg[i, n] * n_points + n] += grad[i, n]


@numba.njit(cache=True)
def _sum_k(du, d):
    """d[c, n] = sum_j du[c, j N + n]: du (c, k N), d (c, N)."""
    n_points = d.shape[1]
    for i in range(du.shape[0]):
        d[i] = du[i, :n_points]
        for j in range(1, du.shape[1] // n_points):
            d[i] += du[i, j * n_points:(j + 1) * n_points]


@numba.njit(cache=True, fastmath=_FAST)
def _moments(u, out):
    """Mean and sum of squared deviations of every channel, u (c, E) -> out (2, c); summed
    in float32 over one cloud, two passes (no cancellation), merged in float64."""
    for i in range(u.shape[0]):
        s = np.float32(0.0)
        for e in range(u.shape[1]):
            s += u[i, e]
        mean, q = np.float32(s / u.shape[1]), np.float32(0.0)
        for e in range(u.shape[1]):
            d = u[i, e] - mean
            q += d * d
        out[0, i], out[1, i] = mean, q


@numba.njit(cache=True, fastmath=_FAST)
def _relu_mask_sums(dz, z, u, mean, invstd, red):
    """ReLU's backward in place, dz (c, E) where z > 0, then BatchNorm's sums
    red (2, c) = (sum dz, sum dz xhat), xhat = (u - mean) invstd."""
    for i in range(dz.shape[0]):
        s0, s1, m = np.float32(0.0), np.float32(0.0), mean[i]
        for e in range(dz.shape[1]):
            v = dz[i, e] if z[i, e] > _ZERO else _ZERO
            dz[i, e] = v
            s0 += v
            s1 += v * (u[i, e] - m)
        red[0, i], red[1, i] = s0, s1 * invstd[i]


@numba.njit(cache=True)
def _edge_weights(edge_w, layer, g):
    """Layer ``layer``'s edge weights W_l[:, :l g] (g, l g), a view of the flat vector."""
    start = g * g * layer * (layer - 1) // 2
    return edge_w[start:start + g * g * layer].reshape(g, g * layer)


# -- forward ---------------------------------------------------------------------------------
@numba.njit(cache=True)
def _forward_cloud(layer, centre, idx, w, affine, u, z, cur, out, arg, moments):
    """Layer ``layer`` of one cloud: its pre-activation (kept in ``u[layer]`` with its
    moments (2, g), unless it is the linear last layer), the max over k of z_{layer-1},
    final now, and of the last layer's output.

    centre ((L+1) g, N); idx (k, N); w (g, layer g) edge weights; affine (4, L-1, g);
    u (L-1, g, k N); z, cur (g, k N) scratch; out, arg (L g, N).
    """
    g, (k, n_points) = w.shape[0], idx.shape
    n_layers = out.shape[0] // g
    last = layer == n_layers - 1
    pre = cur if last else u[layer]
    for o in range(g):
        src, ctr = centre[o], centre[(layer + 1) * g + o]
        for j in range(k):
            row = pre[o, j * n_points:(j + 1) * n_points]
            if layer == 0:  # [x_i, x_j - x_i] W0^T = a[j] + p[i]
                nbr = idx[j]
                for n in range(n_points):
                    row[n] = src[nbr[n]] + ctr[n]
            else:
                row[:] = ctr
    for m in range(layer):
        _relu_affine(u[m], affine[2, m], affine[3, m], z)
        if m == layer - 1:
            col = (n_layers - layer) * g
            _max_k(z, out[col:col + g], arg[col:col + g])
        col = (layer - 1 - m) * g
        _linear_acc(w[:, col:col + g], z, pre)
    if last:
        _max_k(pre, out[:g], arg[:g])
    else:
        _moments(pre, moments)


@numba.njit(cache=True)
def _set_affine(affine, layer, gamma, beta, mean, biased_var, eps):
    """BatchNorm of ``layer`` as z = relu(u scale + shift): affine rows mean, invstd,
    scale, shift."""
    invstd = 1.0 / np.sqrt(biased_var + eps)
    affine[0, layer], affine[1, layer] = mean, invstd
    affine[2, layer], affine[3, layer] = gamma * invstd, beta - mean * gamma * invstd


@numba.njit(cache=True, nogil=True)  # the overlapped learner's thread
def dense_edgeconv_forward(centre, idx, edge_w, gamma, beta, mean, var, batch_stats, eps, g):
    """The block's max features and what its backward needs.

    centre (B, (L+1) g, N) float32 per-point terms; idx (B, k, N) int64 neighbours within
    each cloud (neighbour-major); edge_w: W_l[:, :l g] of l = 1..L-1, flattened and
    concatenated; gamma, beta, mean, var (Lb, g): BatchNorm of layers 0..L-2 (Lb = L-1),
    or Lb = 0 for none; mean and var are the running statistics, ignored (and returned
    as the batch's, var unbiased) when ``batch_stats``.

    Returns out (B, L g, N) = [max_k z_{L-1}, ..., max_k z_0], its argmax (int32), u
    (B, L-1, g, k N) the pre-activations, affine (4, L-1, g) their mean, invstd, scale and
    shift (0, 1, 1, 0 without BatchNorm), and mean, var.
    """
    n_clouds, k, n_points = idx.shape
    n_layers, n_bn = centre.shape[1] // g - 1, gamma.shape[0]
    u = np.empty((n_clouds, n_layers - 1, g, n_points * k), np.float32)
    out = np.empty((n_clouds, n_layers * g, n_points), np.float32)
    arg = np.empty(out.shape, np.int32)
    z, cur = np.empty((g, n_points * k), np.float32), np.empty((g, n_points * k), np.float32)
    moments = np.empty((n_clouds, 2, g))
    affine = np.zeros((4, n_layers - 1, g), np.float32)
    affine[1:3] = 1.0
    mean, var = mean.copy(), var.copy()
    if not batch_stats:
        for layer in range(n_bn):
            _set_affine(affine, layer, gamma[layer], beta[layer], mean[layer], var[layer], eps)
    n_total = n_clouds * n_points * k
    for layer in range(n_layers):
        w = _edge_weights(edge_w, layer, g)
        for b in range(n_clouds):
            _forward_cloud(layer, centre[b], idx[b], w, affine, u[b], z, cur, out[b], arg[b],
                           moments[b])
        if batch_stats and layer < n_bn:  # Chan et al.'s merge of the clouds' moments
            cloud_mean = moments[:, 0]
            m = cloud_mean.sum(axis=0) / n_clouds
            sq = moments[:, 1].sum(axis=0) + n_points * k * ((cloud_mean - m) ** 2).sum(axis=0)
            mean[layer], var[layer] = m, sq / (n_total - 1)
            _set_affine(affine, layer, gamma[layer], beta[layer], m, sq / n_total, eps)
    return out, arg, u, affine, mean, var


# -- backward --------------------------------------------------------------------------------
@numba.njit(cache=True)
def _backward_cloud(layer, grad, arg, idx, w, u, affine, alpha, offset, dh, du, z, d_centre,
                    d_w, red):
    """Layer ``layer``'s backward on one cloud.

    Its pre-activation gradient du is the routed max gradient for the linear last layer,
    else BatchNorm's backward du = scale dh + alpha u + offset, the batch sums folded
    into alpha and offset (L-1, g). du goes to its centre row of ``d_centre`` ((L+1) g, N)
    (layer 0: also scattered into the gathered rows), to ``d_w`` (g, layer g), and to dz
    of every earlier layer, accumulated in ``dh`` (L-1, g, k N). Then z_{layer-1} is
    complete: its max gradient is added, the ReLU mask applied and its BatchNorm sums go
    to ``red`` (2, g). grad, arg (L g, N); idx (k, N); u (L-1, g, k N); du, z (g, k N) scratch.
    """
    g, (k, n_points) = w.shape[0], idx.shape
    n_layers = grad.shape[0] // g
    last = layer == n_layers - 1
    if last:
        du[:] = 0
        _route_max(grad[:g], arg[:g], du)
    else:
        for o in range(g):
            s, a, c = affine[2, layer, o], alpha[layer, o], offset[layer, o]
            for e in range(du.shape[1]):
                du[o, e] = s * dh[layer, o, e] + a * u[layer, o, e] + c
    _sum_k(du, d_centre[(layer + 1) * g:(layer + 2) * g])
    if layer == 0:
        for o in range(g):
            for j in range(k):
                for n in range(n_points):
                    d_centre[o, idx[j, n]] += du[o, j * n_points + n]
    for m in range(layer):
        col = (layer - 1 - m) * g
        _relu_affine(u[m], affine[2, m], affine[3, m], z)
        _outer_acc(du, z, d_w[:, col:col + g])
        if last:  # the first contribution
            dh[m] = 0
        _linear_acc(w[:, col:col + g].T, du, dh[m])
        if m == layer - 1:
            col = (n_layers - layer) * g
            _route_max(grad[col:col + g], arg[col:col + g], dh[m])
            _relu_mask_sums(dh[m], z, u[m], affine[0, m], affine[1, m], red)


@numba.njit(cache=True, nogil=True)  # the overlapped learner's thread
def dense_edgeconv_backward(grad, arg, idx, edge_w, u, affine, n_bn, batch_stats, g):
    """Gradients of the block from ``grad`` (B, L g, N), the gradient of its max features,
    and what :func:`dense_edgeconv_forward` returned. ``n_bn``: layers with BatchNorm.

    Returns d_centre (B, (L+1) g, N), d_edge_w (like edge_w), d_gamma and d_beta (n_bn, g).
    """
    n_clouds, k, n_points = idx.shape
    n_layers = grad.shape[1] // g
    n_total = n_clouds * n_points * k
    d_centre = np.zeros((n_clouds, (n_layers + 1) * g, n_points), np.float32)
    d_edge_w = np.zeros_like(edge_w)
    d_gamma, d_beta = np.zeros((n_bn, g), np.float32), np.zeros((n_bn, g), np.float32)
    alpha, offset = np.zeros_like(affine[0]), np.zeros_like(affine[0])
    dh = np.empty_like(u)
    du, z = np.empty((g, n_points * k), np.float32), np.empty((g, n_points * k), np.float32)
    red = np.zeros((n_clouds, 2, g), np.float32)
    for layer in range(n_layers - 1, -1, -1):
        w, d_w = _edge_weights(edge_w, layer, g), _edge_weights(d_edge_w, layer, g)
        for b in range(n_clouds):
            _backward_cloud(layer, grad[b], arg[b], idx[b], w, u[b], affine, alpha, offset,
                            dh[b], du, z, d_centre[b], d_w, red[b])
        m = layer - 1
        if 0 <= m < n_bn:
            s_dh = red[:, 0].astype(np.float64).sum(axis=0)
            s_dhx = red[:, 1].astype(np.float64).sum(axis=0)
            d_beta[m], d_gamma[m] = s_dh, s_dhx
            if batch_stats:  # the batch statistics' own gradient
                scale, invstd = affine[2, m], affine[1, m]
                alpha[m] = -scale * invstd * s_dhx / n_total
                offset[m] = -scale * s_dh / n_total - alpha[m] * affine[0, m]
    return d_centre, d_edge_w, d_gamma, d_beta


# -- autograd --------------------------------------------------------------------------------
class DenseEdgeConvFunction(torch.autograd.Function):
    """The block's max features (B, L g, N) from ``centre``, ``edge_w``, ``gamma`` and
    ``beta`` (the differentiable inputs, shapes as in :func:`dense_edgeconv_forward`);
    also returns the BatchNorm mean and unbiased variance used (non-differentiable)."""

    @staticmethod
    def forward(ctx, centre, edge_w, gamma, beta, idx, mean, var, batch_stats, eps, g):
        out, arg, u, affine, mean, var = dense_edgeconv_forward(
            centre.detach().numpy(), idx.numpy(), edge_w.detach().numpy(),
            gamma.detach().numpy(), beta.detach().numpy(), mean.numpy(), var.numpy(),
            batch_stats, eps, g)
        ctx.save_for_backward(edge_w)
        ctx.kernel_state = (arg, idx.numpy(), u, affine, gamma.shape[0], batch_stats, g)
        mean, var = torch.from_numpy(mean), torch.from_numpy(var)
        ctx.mark_non_differentiable(mean, var)
        return torch.from_numpy(out), mean, var

    @staticmethod
    @once_differentiable
    def backward(ctx, grad, _mean, _var):
        (edge_w,) = ctx.saved_tensors
        arg, idx, u, affine, n_bn, batch_stats, g = ctx.kernel_state
        grads = dense_edgeconv_backward(grad.contiguous().numpy(), arg, idx,
                                        edge_w.detach().numpy(), u, affine, n_bn,
                                        batch_stats, g)
        return (*map(torch.from_numpy, grads), None, None, None, None, None, None)


def dense_edgeconv(centre: torch.Tensor, idx: torch.Tensor, edge_w: torch.Tensor,
                   bns: list[nn.BatchNorm1d], g: int) -> torch.Tensor:
    """Max features (B, L g, N) of a dense EdgeConv block, float32, on the CPU.

    centre (B, (L+1) g, N) and edge_w as in :func:`dense_edgeconv_forward`; idx (B, N, k)
    neighbours within each cloud; ``bns``: the BatchNorm layers of layers 0..L-2 (none
    for a block without BatchNorm), which normalise with the batch's statistics and
    update their running ones when in training mode, as ``nn.BatchNorm1d`` does.
    """
    batch_stats = bool(bns) and bns[0].training  # a block's layers share one mode
    if bns:
        gamma, beta = torch.stack([bn.weight for bn in bns]), torch.stack([bn.bias for bn in bns])
        stats = [_running_stats(bn) for bn in bns]
        mean, var = torch.stack([m for m, _, _ in stats]), torch.stack([v for _, v, _ in stats])
    else:
        gamma = beta = mean = var = centre.new_empty(0, g)
    out, batch_mean, batch_var = DenseEdgeConvFunction.apply(
        centre, edge_w, gamma, beta, idx.transpose(1, 2).contiguous(), mean, var, batch_stats,
        bns[0].eps if bns else 0.0, g)
    if batch_stats:
        for bn, m, v in zip(bns, batch_mean, batch_var, strict=True):
            _update_running_stats(bn, m, v)
    return out


@torch.no_grad()
def _update_running_stats(bn: nn.BatchNorm1d, mean: torch.Tensor, var: torch.Tensor) -> None:
    """``bn``'s running statistics after a training batch of ``mean`` and unbiased ``var``,
    as ``nn.BatchNorm1d`` updates them; ``momentum=None`` is the cumulative average."""
    running_mean, running_var, n_batches = _running_stats(bn)
    n_batches.add_(1)
    factor = 1.0 / float(n_batches) if bn.momentum is None else bn.momentum
    running_mean.mul_(1 - factor).add_(mean, alpha=factor)
    running_var.mul_(1 - factor).add_(var, alpha=factor)


def _running_stats(bn: nn.BatchNorm1d) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """``bn``'s running mean, variance and batch count (the network's layers track them)."""
    if bn.running_mean is None or bn.running_var is None or bn.num_batches_tracked is None:
        raise ValueError("a BatchNorm layer without running statistics "
                         "(track_running_stats=False): the fused EdgeConv needs them")
    return bn.running_mean, bn.running_var, bn.num_batches_tracked
