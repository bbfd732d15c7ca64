"""The PC-NBV network (Zeng et al. 2020) that SSL-NBV uses to predict IG, section 2.1.2.

Layout (defaults of :class:`NetworkConfig`, M candidates)::

    points (B, N, 3 + c) --1x1 conv--> 24 --dense EdgeConv--> 84 --prep 24, dense--> 144
        --> 204 --> 264 = F0          (each block: output = dense(prep(x)) ++ x)
    G0 = max_N F0 (264);  F1 = F0 ++ tile(G0) ++ tile(V)   (264 + 264 + M)
    F2 = SAGAN self-attention(F1), gamma initialised 0
    G1 = max_N MLP1(F2)              (1024, 1024)
    G_hat = MLP2(G1)                 (1024, 512, 256, M)

As in PU-GAN's feature extractor (which PC-NBV uses), the first 1x1 conv has no
activation and acts as block 1's prep conv, neighbours are found in the feature space of
each block's input with the point itself excluded, and the last layer of every dense block
is linear. All remaining hidden conv / linear layers get BatchNorm + ReLU (the public
PyTorch port adds the BatchNorm); the attention convs have ReLU but no BatchNorm, and the
last MLP1 layer and the output layer are linear, as in the original TensorFlow code.

Organ channels (ours, issue #35; :attr:`NetworkConfig.input_organs`): PC-NBV reads the
coordinates of the fused cloud only, so it cannot tell which of its points are fruit.
SSL-Semantic-NBV, the authors' semantic follow-up, gives its network the segmentation as
well; here each point may carry c extra input channels beside x, y, z, one per organ, 1
where the segmenter labelled the point that organ and 0 otherwise (unknown points
included): points (B, N, 3 + c). The channels enter the first 1x1 conv only, so they
reach every feature; the neighbours of the first dense EdgeConv block are still found
from the coordinates alone, in the space of the first conv's x, y, z columns (exactly the
neighbours of an xyz-only network with the same weights), so a label changes what an
edge carries (the labels of both ends, through [x_i, x_j - x_i]) but never which points
are joined; the later blocks find neighbours in their input's feature space, as in
PC-NBV, that feature space now holding the labels too. An xyz-only network widened with
:func:`with_input_organs` gets zero weights for the new channels and predicts exactly
what it did.

Features are kept channels-last, ``(B, N, C)``, so every 1x1 conv is one ``nn.Linear``
matmul over all points. Every product goes through ``F.linear`` with its bias, so under
bf16 autocast (``NetworkConfig.precision``) activations stay bfloat16 from layer to layer
instead of being promoted back to fp32 by an fp32 bias.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from collections.abc import Iterator
from contextlib import contextmanager
from typing import TYPE_CHECKING, TypeVar, cast

import numba
import numpy as np
import torch
import torch.nn.functional as F  # noqa: N812 - the usual name
from torch import nn

from sslnbv.geometry.cloud import sample_points as sample_points  # the trainers' import
from sslnbv.learning.config import NetworkConfig
from sslnbv.learning.edgeconv_kernels import dense_edgeconv
from sslnbv.world.mesh import ORGANS

if TYPE_CHECKING:
    from sslnbv.env.cycle import CycleState

M = TypeVar("M", bound=nn.Module)


def pick_device() -> torch.device:
    """CUDA if available, else CPU."""
    return torch.device("cuda" if torch.cuda.is_available() else "cpu")


PRECISIONS = ("fp32", "bf16", "auto")


@functools.cache
def bf16_is_fast(device: torch.device) -> bool:
    """Whether ``device`` multiplies bfloat16 matrices natively: AMX or AVX512-BF16 on
    the CPU (torch's own CPU capability checks), bf16 tensor cores on CUDA."""
    if device.type == "cuda":
        return torch.cuda.is_bf16_supported()
    return bool(torch.cpu._is_amx_tile_supported() or torch.cpu._is_avx512_bf16_supported())


def resolve_precision(precision: str, device: torch.device) -> str:
    """``fp32`` or ``bf16`` for ``precision`` (one of :data:`PRECISIONS`) on ``device``."""
    if precision not in PRECISIONS:
        raise ValueError(f"unknown precision {precision!r}; choose one of "
                         f"{', '.join(PRECISIONS)}")
    if precision == "auto":
        return "bf16" if bf16_is_fast(device) else "fp32"
    return precision


@contextmanager
def flushed_denormals() -> Iterator[None]:
    """Treat subnormal floats as zero inside the block (torch's CPU math).

    After some hundred updates Adam's second moments and many gradients fall into the
    subnormal range, and x86 arithmetic on them is slow: a `fast` training step measured
    2.4 s with subnormals and 0.65 s without (values below 1e-38 are affected). Scoped, not
    global: with flush-to-zero on, SciPy's cKDTree segfaults on degenerate clouds (points
    on a line), so the flag is cleared again on exit.
    """
    torch.set_flush_denormal(True)
    try:
        yield
    finally:
        torch.set_flush_denormal(False)


class _LinearBlock(nn.Module):
    """Linear (a 1x1 conv on channels-last features), optional BatchNorm, optional ReLU."""

    def __init__(self, c_in: int, c_out: int, bn: bool, relu: bool) -> None:
        super().__init__()
        self.linear = nn.Linear(c_in, c_out)
        self.bn = nn.BatchNorm1d(c_out) if bn else None
        self.relu = relu

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """x : (..., c_in) -> (..., c_out); BatchNorm statistics over all leading dims."""
        return self.post(self.linear(x))

    def post(self, y: torch.Tensor) -> torch.Tensor:
        """BatchNorm and ReLU of a pre-activation y : (..., c_out)."""
        if self.bn is not None:
            y = self.bn(y.reshape(-1, y.shape[-1])).reshape(y.shape)
        return torch.relu(y) if self.relu else y


def knn_indices(x: torch.Tensor, k: int) -> torch.Tensor:
    """Indices of the k nearest neighbours of every point, the point itself excluded
    (an exact duplicate of it may be one).

    x : (B, N, C) -> (B, N, k) long, in no particular order (every use takes the max over
    the neighbours). No gradient flows through the choice, so no graph is kept for it.
    On the CPU :func:`nearest_k`, distances and choice fused per point (at one thread
    0.8x the time of ``cdist`` and a selection pass with 32 clouds of 256 points, k = 8,
    0.66x with 512, k = 16); on CUDA ``cdist`` and ``topk``. Distances in fp32 whatever
    the dtype of ``x``.
    """
    with torch.no_grad():
        if x.device.type == "cpu":
            b, n, _ = x.shape
            idx = nearest_k(x.float().transpose(1, 2).contiguous().numpy(), k)
            return torch.from_numpy(idx).reshape(b, n, k)
        dist = torch.cdist(x.float(), x.float())
        dist.diagonal(dim1=-2, dim2=-1).fill_(torch.inf)  # not its own neighbour
        return dist.topk(k, dim=-1, largest=False, sorted=False).indices


@numba.njit(cache=True, nogil=True)  # the overlapped learner's thread
def nearest_k(xt: np.ndarray, k: int) -> np.ndarray:
    """The k nearest other points of every point of every cloud, (B, C, N) -> (B, N, k)
    int64 column indices, in no particular order.

    Per point: its squared distances to all N (:func:`_squared_distances`), the few
    columns that can be among the k smallest (:func:`_candidates`, branch-free), then
    the k smallest of those by insertion (:func:`_insert_smallest`). A point with fewer
    than k finite distances (NaN features of a diverged network) keeps columns 0, 1, ...
    in the slots left, so every index stays valid.
    """
    n_clouds, _, n = xt.shape
    out = np.empty((n_clouds, n, k), dtype=np.int64)
    dist, lane, best = np.empty(n, xt.dtype), np.empty(k, xt.dtype), np.empty(k, xt.dtype)
    cand = np.empty(n, np.int64)
    for b in range(n_clouds):
        for i in range(n):
            _squared_distances(xt[b], i, dist)
            dist[i] = np.inf  # not its own neighbour (an exact duplicate may be)
            n_cand = _candidates(dist, lane, cand)
            _insert_smallest(dist, cand[:n_cand], best, out[b, i])
    return out


@numba.njit(cache=True)
def _squared_distances(xt, i, dist):
    """dist[j] = |x_j - x_i|^2, xt (C, N): a channel at a time along contiguous rows,
    so the loop over j vectorises."""
    dist[:] = 0
    for c in range(xt.shape[0]):
        row, xi = xt[c], xt[c, i]
        for j in range(xt.shape[1]):
            d = row[j] - xi
            dist[j] += d * d


@numba.njit(cache=True)
def _candidates(dist, lane, cand):
    """Columns of ``dist`` that can be among its k = len(lane) smallest, in increasing
    order, into ``cand``; returns their count (about 3 k of 256 or 512 points).

    The bound is the largest of k lane minima (lane q: columns q, q + k, ...): k distinct
    values lie at or below it, so the k smallest do too. A NaN never is a candidate; a
    row with fewer than k finite values has an infinite bound and keeps all of them.
    """
    k = lane.shape[0]
    lane[:] = np.inf
    for r in range(dist.shape[0] // k):
        seg = dist[r * k:(r + 1) * k]
        for q in range(k):
            lane[q] = seg[q] if seg[q] < lane[q] else lane[q]
    bound = lane.max()
    n_cand = 0
    for j in range(dist.shape[0]):  # branch-free: few columns pass, at random places
        cand[n_cand] = j
        n_cand += dist[j] <= bound
    return n_cand


@numba.njit(cache=True)
def _insert_smallest(dist, cand, best, idx):
    """The k = len(idx) smallest of ``dist[cand]`` into ``idx`` (slots without a finite
    value keep 0, 1, ...) by insertion into the sorted list ``best``."""
    k = idx.shape[0]
    for j in range(k):
        best[j], idx[j] = np.inf, j
    for c in cand:
        v = dist[c]
        if v < best[k - 1]:
            m = k - 1
            while m > 0 and best[m - 1] > v:
                best[m], idx[m] = best[m - 1], idx[m - 1]
                m -= 1
            best[m], idx[m] = v, c


def gather_neighbours(x: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
    """x : (B, N, C), idx : (B, N, k) -> (B, N, k, C) neighbour features."""
    b, n, c = x.shape
    offset = torch.arange(b, device=x.device).view(b, 1, 1) * n
    return x.reshape(b * n, c)[(idx + offset).reshape(-1)].reshape(b, n, idx.shape[-1], c)


class DenseEdgeConv(nn.Module):
    """PU-GAN dense EdgeConv: ``layers`` convs on edge features, densely concatenated.

    Input (B, N, C) -> output (B, N, C + layers * growth), max over the k neighbours.
    Layer 0 sees the edge feature [x_i, x_j - x_i]; layer l sees [z_{l-1}, ..., z_0, x_i]
    (newest first); the output is max_k [z_{L-1}, ..., z_0] ++ x_i.
    """

    def __init__(self, c_in: int, growth: int, layers: int, k: int, bn: bool) -> None:
        super().__init__()
        self.k, self.c_in, self.growth = k, c_in, growth
        widths = [2 * c_in] + [c_in + i * growth for i in range(1, layers)]
        self.convs = nn.ModuleList(
            _LinearBlock(w, growth, bn=bn and i < layers - 1, relu=i < layers - 1)
            for i, w in enumerate(widths)
        )
        self.out_channels = c_in + layers * growth

    def forward(self, x: torch.Tensor, knn_of: torch.Tensor | None = None) -> torch.Tensor:
        """x : (B, N, C) -> (B, N, C + layers * growth): :meth:`forward_fused` for fp32
        parameters on the CPU (its kernels' only case), :meth:`forward_eager` elsewhere.

        ``knn_of`` (B, N, C'): find the neighbours there instead of in ``x`` (the first
        block of a network with organ channels: the coordinates' part of ``x``)."""
        weight = cast(_LinearBlock, self.convs[0]).linear.weight
        fused = x.device.type == "cpu" and weight.dtype == torch.float32
        return self.forward_fused(x, knn_of) if fused else self.forward_eager(x, knn_of)

    def forward_eager(self, x: torch.Tensor, knn_of: torch.Tensor | None = None
                      ) -> torch.Tensor:
        """Same function as :meth:`forward_reference`, computed without materialising the
        (B, N, k, .) concatenations: a linear map of [x_i, x_j - x_i] is split into a
        per-point term and a gathered per-neighbour term, and the x_i columns of later
        layers are applied once per point and broadcast over the k neighbours.
        """
        c = self.c_in
        idx = knn_indices(x if knn_of is None else knn_of, self.k)
        convs = cast(list[_LinearBlock], list(self.convs))
        w, b = convs[0].linear.weight, convs[0].linear.bias
        per_point = F.linear(x, w[:, :c] - w[:, c:], b)  # (B, N, g)
        zs = [convs[0].post(gather_neighbours(F.linear(x, w[:, c:]), idx)
                            + per_point.unsqueeze(2))]
        for conv in convs[1:]:
            w, b = conv.linear.weight, conv.linear.bias
            n_new = len(zs) * self.growth
            centre_term = F.linear(x, w[:, n_new:], b).unsqueeze(2)  # (B, N, 1, g)
            zs.insert(0, conv.post(F.linear(torch.cat(zs, dim=-1), w[:, :n_new])
                                   + centre_term))
        return torch.cat([*(z.amax(dim=2) for z in zs), x], dim=-1)

    def forward_fused(self, x: torch.Tensor, knn_of: torch.Tensor | None = None
                      ) -> torch.Tensor:
        """Same function as :meth:`forward_eager` on the CPU, the edge work done by the
        fused kernels of :mod:`~sslnbv.learning.edgeconv_kernels` (forward and backward),
        the per-point terms of every layer by one matrix product here.

        In fp32 under bf16 autocast too (the block is memory-bound, bf16 gains nothing
        there); the output has the dtype of ``x``, as the eager path's under autocast.
        """
        c, g = self.c_in, self.growth
        idx = knn_indices(x if knn_of is None else knn_of, self.k)
        convs = cast(list[_LinearBlock], list(self.convs))
        w0 = convs[0].linear.weight
        with torch.autocast("cpu", enabled=False):
            # per-point rows [a, p, c_1, ..., c_{L-1}]: layer 0's edge (i, j) is a_j + p_i
            # with a = x Wj^T, p = x (Wi - Wj)^T + b_0; layer l's x_i term is c_l
            w = torch.cat([w0[:, c:], w0[:, :c] - w0[:, c:],
                           *(conv.linear.weight[:, i * g:] for i, conv in enumerate(convs[1:], 1))])
            b = torch.cat([torch.zeros_like(convs[0].linear.bias),
                           *(conv.linear.bias for conv in convs)])
            centre = torch.matmul(w, x.float().transpose(1, 2)) + b.unsqueeze(-1)  # (B, ., N)
            edge_w = torch.cat([w0.new_empty(0), *(conv.linear.weight[:, :i * g].flatten()
                                                   for i, conv in enumerate(convs[1:], 1))])
            bns = [conv.bn for conv in convs if conv.bn is not None]
            maxes = dense_edgeconv(centre, idx, edge_w, bns, g)  # (B, L g, N)
        return torch.cat([maxes.transpose(1, 2).to(x.dtype), x], dim=-1)

    def forward_reference(self, x: torch.Tensor, knn_of: torch.Tensor | None = None
                          ) -> torch.Tensor:
        """The literal PU-GAN computation on explicit edge features; for tests."""
        neighbours = gather_neighbours(x, knn_indices(x if knn_of is None else knn_of,
                                                      self.k))
        centre = x.unsqueeze(2).expand_as(neighbours)
        y = torch.cat([centre, neighbours - centre], dim=-1)  # edge features (B, N, k, 2C)
        y = torch.cat([self.convs[0](y), centre], dim=-1)
        for conv in self.convs[1:]:
            y = torch.cat([conv(y), y], dim=-1)
        return y.amax(dim=2)


class FeatureExtractor(nn.Module):
    """Points (B, N, 3 + c) -> per-point features F0 (B, N, out_channels); c organ
    channels (:attr:`NetworkConfig.input_organs`, the module docstring)."""

    def __init__(self, cfg: NetworkConfig) -> None:
        super().__init__()
        bn, p = cfg.batchnorm, cfg.prep_channels
        # no activation (PU-GAN layer0); block 1's prep conv
        self.stem = nn.Linear(cfg.in_channels, p)
        self.preps = nn.ModuleList()
        self.blocks = nn.ModuleList()
        channels = p
        for i in range(cfg.n_blocks):
            self.preps.append(nn.Identity() if i == 0 else _LinearBlock(channels, p, bn, True))
            block = DenseEdgeConv(p, cfg.growth, cfg.dense_layers, cfg.knn, bn)
            self.blocks.append(block)
            channels += block.out_channels
        self.out_channels = channels

    def forward(self, points: torch.Tensor) -> torch.Tensor:
        """points : (B, N, 3 + c) -> F0 : (B, N, out_channels)."""
        x, knn_of = self.embed(points)
        for prep, block in zip(self.preps, self.blocks, strict=True):
            x = torch.cat([block(prep(x), knn_of), x], dim=-1)
            knn_of = None  # later blocks: their input's feature space
        return x

    def embed(self, points: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor | None]:
        """The first 1x1 conv of ``points`` and, with organ channels, the space the first
        block finds neighbours in: the conv's x, y, z columns alone (bias included), the
        first conv of the xyz-only network. None without channels (the conv itself)."""
        n_in = self.stem.in_features
        if points.shape[-1] != n_in:
            raise ValueError(f"the network takes points of {n_in} channels (x, y, z"
                             f"{' and its organ channels' if n_in > 3 else ''}), got "
                             f"{points.shape[-1]}: draw them with network_points()")
        if points.shape[-1] == 3:
            return self.stem(points), None
        w = self.stem.weight
        xyz = F.linear(points[..., :3], w[:, :3], self.stem.bias)
        return xyz + F.linear(points[..., 3:], w[:, 3:]), xyz


class SelfAttention(nn.Module):
    """SAGAN self-attention over points: x + gamma * softmax(g f^T) h, gamma starts at 0."""

    def __init__(self, channels: int) -> None:
        super().__init__()
        self.f = nn.Linear(channels, channels // 4)
        self.g = nn.Linear(channels, channels // 4)
        self.h = nn.Linear(channels, channels)
        self.gamma = nn.Parameter(torch.zeros(1))

    def forward(self, per_point: torch.Tensor, shared: torch.Tensor) -> torch.Tensor:
        """Attention over x = per_point ++ tile(shared): (B, N, C - S), (B, 1, S) -> (B, N, C).

        F1's G0 and V columns are the same for every point, so their part of each 1x1
        conv is computed once per cloud, not once per point (a tenth of the forward's
        FLOPs with the paper's widths; the result is the same function).
        """
        f, g, h = (torch.relu(_split_linear(conv, per_point, shared))
                   for conv in (self.f, self.g, self.h))
        beta = torch.softmax(g @ f.transpose(1, 2), dim=-1)  # (B, N, N)
        attended = beta @ h
        x = torch.cat([per_point, shared.expand(-1, per_point.shape[1], -1)], dim=-1)
        return _ScaledResidual.apply(x.to(attended.dtype), self.gamma.to(attended.dtype),
                                     attended)


class _ScaledResidual(torch.autograd.Function):
    """``x + gamma * a`` for a one-element ``gamma``, in one pass each way: forward one
    ``addcmul``, backward ``grad * gamma`` for ``a``, ``grad`` itself for ``x`` and one
    dot product for ``gamma`` (autograd's generic rule makes two more full-size passes:
    ``grad * a`` materialised, then summed)."""

    @staticmethod
    def forward(ctx, x, gamma, a):
        ctx.save_for_backward(gamma, a)
        return torch.addcmul(x, gamma, a)

    @staticmethod
    def backward(ctx, grad):
        gamma, a = ctx.saved_tensors
        d_gamma = d_a = None
        if ctx.needs_input_grad[1]:  # in fp32 whatever the dtype of the activations
            d_gamma = torch.dot(grad.reshape(-1).float(), a.reshape(-1).float())
            d_gamma = d_gamma.reshape(gamma.shape).to(gamma.dtype)
        if ctx.needs_input_grad[2]:
            d_a = grad * gamma
        return grad, d_gamma, d_a


def _split_linear(layer: nn.Linear, per_point: torch.Tensor,
                  shared: torch.Tensor) -> torch.Tensor:
    """``layer(per_point ++ tile(shared))`` without tiling: (B, N, C - S), (B, 1, S)."""
    c = per_point.shape[-1]
    w = layer.weight
    return F.linear(per_point, w[:, :c]) + F.linear(shared, w[:, c:], layer.bias)


def _mlp(widths: list[int], bn: bool, last_linear: bool) -> nn.Sequential:
    n = len(widths) - 1
    return nn.Sequential(*(
        _LinearBlock(widths[i], widths[i + 1], bn=bn and not (last_linear and i == n - 1),
                     relu=not (last_linear and i == n - 1))
        for i in range(n)
    ))


def max_over_points(x: torch.Tensor, keepdim: bool = False) -> torch.Tensor:
    """x : (B, N, C) -> (B, C) (or (B, 1, C)), the max over the N points.

    With a graph ``torch.max``: its backward scatters the gradient to the saved argmax,
    where ``amax``'s compares all of x with the max and counts the ties (forward plus
    backward 0.3-0.45x of amax's at the `fast` and paper shapes). A tie's gradient goes
    to one of them, not split among them: another valid subgradient. Without a graph
    ``amax``, whose forward is 2-15x faster than ``max`` with its indices.
    """
    if torch.is_grad_enabled() and x.requires_grad:
        return x.max(dim=1, keepdim=keepdim).values
    return x.amax(dim=1, keepdim=keepdim)


class PCNBVNet(nn.Module):
    """Predicts the IG of all M candidate views from (P^a_t, V_t), section 2.1.2.

    Parameters
    ----------
    cfg : NetworkConfig
        Widths and sizes.
    n_candidates : int
        M, the number of candidate views.

    ``cfg.precision`` is resolved for the device of the input; the output layer and the
    predictions are fp32 either way.
    """

    def __init__(self, cfg: NetworkConfig, n_candidates: int) -> None:
        super().__init__()
        self.cfg, self.n_candidates = cfg, n_candidates
        resolve_precision(cfg.precision, torch.device("cpu"))  # a bad name fails here
        self.features = FeatureExtractor(cfg)
        c0 = self.features.out_channels
        c1 = 2 * c0 + n_candidates
        self.attention = SelfAttention(c1)
        self.mlp1 = _mlp([c1, *cfg.mlp1], cfg.batchnorm, last_linear=True)
        self.mlp2 = _mlp([cfg.mlp1[-1], *cfg.mlp2, n_candidates], cfg.batchnorm, True)

    def forward(self, points: torch.Tensor, view_state: torch.Tensor) -> torch.Tensor:
        """points : (B, N, 3 + c), view_state : (B, M) -> predicted IG G_hat : (B, M), fp32
        (c = len(cfg.input_organs): :func:`network_points` samples them)."""
        bf16 = resolve_precision(self.cfg.precision, points.device) == "bf16"
        with torch.autocast(points.device.type, torch.bfloat16, enabled=bf16):
            f0 = self.features(points)
            hidden = self.head(f0, view_state)
        # The output layer in fp32: bf16 keeps 8 bits of mantissa, so bf16 outputs near
        # 0.8 come in steps of 1/256 and close views would tie; this layer is tiny.
        return self.mlp2[-1](hidden.float())

    def head(self, f0: torch.Tensor, view_state: torch.Tensor) -> torch.Tensor:
        """F0 (B, N, C0), V (B, M) -> the last hidden layer of MLP2 (B, mlp2[-1]): G0, F1,
        self-attention, MLP1 and its max, MLP2 but its output layer. Plain torch ops only
        (the EdgeConv kernels sit in :attr:`features`)."""
        g0 = max_over_points(f0, keepdim=True)
        f2 = self.attention(f0, torch.cat([g0, view_state.unsqueeze(1).to(g0.dtype)], dim=-1))
        g1 = max_over_points(self.mlp1(f2))
        return self.mlp2[:-1](g1)


def init_weights(net: M, generator: torch.Generator) -> M:
    """Re-draw every Linear layer's parameters from ``generator`` (PyTorch's default
    scheme: Kaiming-uniform weights, uniform(+-1/sqrt(fan_in)) biases), so weight
    initialisation never touches the global torch RNG. Returns ``net``."""
    for module in net.modules():
        if isinstance(module, nn.Linear):
            nn.init.kaiming_uniform_(module.weight, a=math.sqrt(5), generator=generator)
            bound = 1.0 / math.sqrt(module.in_features)
            nn.init.uniform_(module.bias, -bound, bound, generator=generator)
    return net


def build_network(
    cfg: NetworkConfig, n_candidates: int, device: torch.device, generator: torch.Generator
) -> PCNBVNet:
    """A freshly initialised :class:`PCNBVNet` on ``device``."""
    return init_weights(PCNBVNet(cfg, n_candidates), generator).to(device)


def count_parameters(net: nn.Module) -> int:
    """Trainable parameters."""
    return sum(p.numel() for p in net.parameters() if p.requires_grad)


@torch.inference_mode()
def predict_ig(net: PCNBVNet, points: np.ndarray, visited: np.ndarray,
               device: torch.device) -> np.ndarray:
    """Predicted IG of every candidate, in eval mode: for one state, points (N, 3) float
    (already sampled) and visited (M,) bool -> (M,) float32; for B states, (B, N, 3) and
    (B, M) -> (B, M), in one forward pass.
    """
    single = np.ndim(points) == 2
    p = torch.as_tensor(points, dtype=torch.float32, device=device)
    v = torch.as_tensor(visited, dtype=torch.float32, device=device)
    if single:
        p, v = p.unsqueeze(0), v.unsqueeze(0)
    was_training = net.training
    net.eval()
    with flushed_denormals():
        out = net(p, v).float().cpu().numpy()
    net.train(was_training)
    return out[0] if single else out


def organ_channels(organs: np.ndarray, input_organs: tuple[str, ...]) -> np.ndarray:
    """(n, c) float32 organ channels of points labelled ``organs`` (n,) (indices into
    ORGANS, or UNKNOWN): column j is 1 where a point is ``input_organs[j]``, else 0."""
    wanted = np.array([ORGANS.index(o) for o in input_organs], dtype=np.intp)
    return (np.asarray(organs)[:, None] == wanted[None, :]).astype(np.float32)


def network_points(state: CycleState, cfg: NetworkConfig,
                   rng: np.random.Generator) -> np.ndarray:
    """The network's input drawn from a cycle's state: ``cfg.n_points`` points of P^a_t,
    (n_points, 3) float32, or (n_points, 3 + c) with the organ channels of
    ``cfg.input_organs``, each point's the label the cycle's segmenter gave it in the
    capture it was fused from (:meth:`~sslnbv.env.cycle.CycleState.accumulated_organs`;
    never the ground truth). The same draws of ``rng`` either way.

    Raises
    ------
    ValueError
        With organ channels, where the segmenter could not label the cycle's first
        capture (the simulated one on a dataset or a sensor).
    """
    if not cfg.input_organs:
        return sample_points(state.accumulated, cfg.n_points, rng)
    if state.observations and state.observations[0].organ is None:
        raise ValueError(f"the network reads the segmenter's {', '.join(cfg.input_organs)} "
                         f"labels of every point (input_organs), but this cycle's segmenter "
                         f"cannot label its captures (the simulated one knows the organs of "
                         f"simulated plants only): plug in a model (segmenter "
                         f"module:factory, docs: semantic.md), or use an xyz-only network")
    channels = organ_channels(state.accumulated_organs(), cfg.input_organs)
    return sample_points(np.hstack([state.accumulated, channels]), cfg.n_points, rng)


def with_input_organs(net: PCNBVNet, input_organs: tuple[str, ...]) -> PCNBVNet:
    """``net`` taking the organ channels of ``input_organs`` as well (``net`` itself
    where it already does): an xyz-only network's first layer extended by zero weights
    for the new channels, every other weight copied, so the result predicts exactly what
    ``net`` did until training moves them (fine-tuning a plant-trained network into one
    that sees the fruit).

    Raises
    ------
    ValueError
        Where ``net`` already reads other organ channels.
    """
    have = net.cfg.input_organs
    if tuple(input_organs) == have:
        return net
    if have:
        raise ValueError(f"the network reads the organ channels {', '.join(have)}, not "
                         f"{', '.join(input_organs) or 'none'}: keep its input_organs "
                         f"(leave the setting out), or start from an xyz-only network")
    wider = PCNBVNet(dataclasses.replace(net.cfg, input_organs=tuple(input_organs)),
                     net.n_candidates)
    state = net.state_dict()
    w = state["features.stem.weight"]
    state["features.stem.weight"] = torch.cat(
        [w, w.new_zeros(w.shape[0], len(input_organs))], dim=1)
    wider.load_state_dict(state)
    return wider.to(w.device).train(net.training)
