"""Communication graph and geometry helpers (docs/semantics.md §1)."""

from __future__ import annotations

import functools
import math
from typing import NamedTuple

import torch

#: From this many agents, on the CPU, a capped graph (``max_neighbors``) and the close pairs
#: are found on a uniform grid of cells (``grid_applies``: ``_kernels.grid_nearest_k`` and
#: ``grid_close_pairs``, the dense rules' values bit for bit) instead of from the ``[B, N, N]``
#: distances. Measured in ``docs/design.md`` (docs/design.md, "Swarm scale": the grid).
GRID_MIN_AGENTS = 256


class Neighbors(NamedTuple):
    """Neighbour lists of a support ``S`` (row ``i``: the ``j`` with ``S_ij != 0``, in
    increasing ``j``, padded with ``j = i`` and weight 0); ``lgtc.models.graph`` runs the
    network's products on them, and ``Obs.neighbors`` carries them from the env."""

    idx: torch.Tensor
    """[B, N, k] long, neighbour indices."""
    w: torch.Tensor
    """[B, N, k] the weights ``S_ij`` (0 on padding)."""
    mask: torch.Tensor
    """[B, N, k] bool, True on real neighbours."""


def pairwise_dist(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Euclidean distances ``[B, P, Q]`` between ``a[B, P, n]`` and ``b[B, Q, n]``.

    Computed from differences (not the ``|a|^2 + |b|^2 - 2ab`` trick) so that zero distances
    are exact and thresholds are reproducible. On the CPU (contiguous float32 / float64, 2 or 3
    coordinates, no autograd) by the kernel ``_kernels.pair_dist``, the same values bit
    for bit where ``_kernel_is_norm`` found it to reproduce torch's norm (docs/design.md, "Swarm
    scale").
    """
    if _kernel_applies(a, b):
        from lgtc.env._kernels import pair_dist  # numba: loaded on first use

        out = torch.empty((a.shape[0], a.shape[1], b.shape[1]), dtype=a.dtype)
        pair_dist(a.detach().numpy(), b.detach().numpy(), out.numpy())
        return out
    return _norm_of_differences(a, b)


def _norm_of_differences(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """``pairwise_dist`` as torch computes it: the norm of the differences."""
    return (a.unsqueeze(2) - b.unsqueeze(1)).norm(dim=-1)


def _kernel_applies(a: torch.Tensor, b: torch.Tensor) -> bool:
    """Whether ``pairwise_dist(a, b)`` may take the kernel ``_kernels.pair_dist``."""
    return (
        a.device.type == "cpu"
        and b.device.type == "cpu"
        and a.dtype == b.dtype
        and a.dtype in (torch.float32, torch.float64)
        and a.is_contiguous()  # else torch lays the differences out otherwise: other roundings
        and b.is_contiguous()
        and a.dim() == 3
        and b.dim() == 3
        and a.shape[0] == b.shape[0]
        and a.shape[2] == b.shape[2]
        and a.shape[2] in (2, 3)
        and not (a.requires_grad or b.requires_grad)
        and _kernel_is_norm(a.dtype)
    )


@functools.cache
def _kernel_is_norm(dtype: torch.dtype) -> bool:
    """Whether ``_kernels.pair_dist`` gives torch's norm of the differences bit for bit
    on a fixed probe (uniform, lattice and tiny coordinates in 2 and 3 dimensions): it holds
    where torch's CPU kernels use FMA (AVX2 / AVX-512); elsewhere torch's norm is kept."""
    from lgtc.env._kernels import pair_dist

    g = torch.Generator().manual_seed(22)
    for n in (2, 3):
        a = torch.rand(3, 67, n, generator=g, dtype=dtype) * 2 - 1
        b = torch.rand(3, 45, n, generator=g, dtype=dtype) * 2 - 1
        a[1], b[1] = (a[1] / 0.1).round() * 0.1, (b[1] * 1e3).round() / 1e3
        a[2], b[2] = a[2] * 1e-20, b[2] * 1e-20
        out = torch.empty((3, 67, 45), dtype=dtype)
        pair_dist(a.numpy(), b.numpy(), out.numpy())
        if not torch.equal(out, _norm_of_differences(a, b)):
            return False
    return True


def adjacency(
    pos: torch.Tensor,
    radius: float,
    active: torch.Tensor,
    dist: torch.Tensor | None = None,
    max_neighbors: int | None = None,
) -> torch.Tensor:
    """Adjacency ``A[B, N, N]`` (float): ``A_ij = 1`` iff ``i != j``, both active and
    ``|p_i - p_j| <= radius`` (the neighbourhood N_i of paper §II). ``dist`` may pass the
    agent-to-agent distances when the caller has them. ``max_neighbors = k``: agent ``i`` keeps
    only its ``k`` nearest such ``j`` (ties to the lower index), as a radio that tracks at
    most ``k`` peers (``EnvConfig.comm_max_neighbors``); ``A`` is then not symmetric. On the
    CPU the k nearest come from one pass per row (``_kernels.nearest_k``: the same ``A``
    bit for bit, faster at every N measured, 10 to 3000; docs/design.md, "Swarm scale"); elsewhere
    from ``topk``.
    Without ``dist``, where ``grid_applies``, on a grid of cells without the distances."""
    if dist is None and grid_applies(pos, radius, active, max_neighbors):
        return _grid_nearest(pos, radius, active, max_neighbors, normalize=False)
    d = pairwise_dist(pos, pos) if dist is None else dist  # [B, N, N]
    N = pos.shape[1]
    kernel = d.device.type == "cpu" and d.dtype in (torch.float32, torch.float64)
    kernel = kernel and d.dim() == 3 and tuple(d.shape[1:]) == (N, N)  # (else torch's error)
    if max_neighbors is not None and 1 <= max_neighbors < N - 1 and kernel:
        return _nearest_kernel(d, radius, active, max_neighbors, pos.dtype)
    eye = torch.eye(N, dtype=torch.bool, device=pos.device)
    both = active.unsqueeze(2) & active.unsqueeze(1)
    adj = (d <= radius) & both & ~eye
    if max_neighbors is not None and max_neighbors < N - 1:
        far = d.masked_fill(~adj, float("inf"))
        # the k-th nearest distance (the largest of the k smallest: topk is faster than kthvalue)
        kth = far.topk(max_neighbors, dim=-1, largest=False, sorted=False).values
        kth = kth.amax(-1, keepdim=True)
        near = adj & (far <= kth)
        if bool((near.sum(-1) > max_neighbors).any()):  # ties at the k-th distance
            less = far < kth
            tie = adj & (far == kth)  # at the k-th distance: the lowest indices fill what is left
            room = max_neighbors - less.sum(-1, keepdim=True)
            near = adj & (less | (tie & (tie.cumsum(-1) <= room)))
        adj = near
    return adj.to(pos.dtype)


def _nearest_kernel(
    d: torch.Tensor, radius: float, active: torch.Tensor, k: int, dtype: torch.dtype
) -> torch.Tensor:
    """``adjacency``'s k nearest neighbours (ties to the lower index), ``A[B, N, N]`` of
    ``dtype``, by the kernel ``_kernels.nearest_k`` on CPU tensors; ``radius`` in ``d``'s
    dtype, as torch compares ``d <= radius``."""
    from lgtc.env._kernels import nearest_k  # numba: loaded on first use

    A = torch.zeros(d.shape, dtype=dtype)
    dn = d.detach().contiguous().numpy()
    act = active.detach().expand(d.shape[:2]).contiguous().numpy()
    nearest_k(dn, dn.dtype.type(radius), act, int(k), A.numpy())
    return A


def grid_applies(
    pos: torch.Tensor, radius: float, active: torch.Tensor, max_neighbors: int | None
) -> bool:
    """Whether the capped graph of ``pos [B, N, n]`` is found on the grid of cells
    (``_kernels.grid_nearest_k``, and ``ResourceEnv.step``'s close pairs by
    ``_kernels.grid_close_pairs``): on the CPU from ``GRID_MIN_AGENTS`` agents, in 2
    coordinates, with ``1 <= max_neighbors < N - 1`` (else the graph is uncapped), a finite
    radius, and where ``pairwise_dist`` takes its kernel (whose arithmetic the grid's is)."""
    N = pos.shape[1] if pos.dim() == 3 else 0
    return (
        max_neighbors is not None
        and N >= GRID_MIN_AGENTS
        and 1 <= max_neighbors < N - 1
        and pos.shape[2] == 2
        and math.isfinite(radius)
        and tuple(active.shape) == tuple(pos.shape[:2])
        and active.device.type == "cpu"
        and _kernel_applies(pos, pos)
    )


def _grid_nearest(
    pos: torch.Tensor, radius: float, active: torch.Tensor, k: int, normalize: bool
) -> torch.Tensor:
    """``[B, N, N]`` of ``pos``'s dtype: ``adjacency``'s capped ``A`` (``normalize``: its
    ``left_normalize``), by ``_kernels.grid_nearest_k`` (zero-filled, then ``N k`` writes)."""
    from lgtc.env._kernels import grid_nearest_k  # numba: loaded on first use

    out = torch.zeros((pos.shape[0], pos.shape[1], pos.shape[1]), dtype=pos.dtype)
    p = pos.detach().numpy()
    act = active.detach().to(torch.bool).contiguous().numpy()
    grid_nearest_k(p, p.dtype.type(radius), act, int(k), normalize, out.numpy())
    return out


def left_normalize(adj: torch.Tensor) -> torch.Tensor:
    """``S = D^-1 A`` (rows sum to 1; an isolated agent has a zero row), per the paper's Remark."""
    deg = adj.sum(-1, keepdim=True)  # [B, N, 1]
    return adj / deg.clamp_min(1.0)


def support_matrix(
    pos: torch.Tensor,
    radius: float,
    active: torch.Tensor,
    dist: torch.Tensor | None = None,
    max_neighbors: int | None = None,
) -> torch.Tensor:
    """The graph support ``S[B, N, N]`` used by the model: left-normalized adjacency (where
    ``grid_applies`` and no ``dist`` is given, written at once by the grid's kernel: the same
    values, ``1 / deg`` in the dtype as ``left_normalize`` divides)."""
    if dist is None and grid_applies(pos, radius, active, max_neighbors):
        return _grid_nearest(pos, radius, active, max_neighbors, normalize=True)
    return left_normalize(adjacency(pos, radius, active, dist, max_neighbors))


def support_lists(
    pos: torch.Tensor, radius: float, active: torch.Tensor, max_neighbors: int
) -> Neighbors:
    """``support_matrix``'s ``S`` as ``Neighbors`` of width ``max_neighbors`` (where
    ``grid_applies``): the same neighbours and weights, without the ``[B, N, N]`` zero-fill
    (``_kernels.grid_nearest_lists``; ``dense_support`` gives ``S`` back, bit for bit)."""
    from lgtc.env._kernels import grid_nearest_lists  # numba: loaded on first use

    B, N, _ = pos.shape
    k = int(max_neighbors)
    idx = torch.empty((B, N, k), dtype=torch.long)
    w = torch.empty((B, N, k), dtype=pos.dtype)
    mask = torch.empty((B, N, k), dtype=torch.bool)
    p = pos.detach().numpy()
    act = active.detach().to(torch.bool).contiguous().numpy()
    grid_nearest_lists(p, p.dtype.type(radius), act, k, idx.numpy(), w.numpy(), mask.numpy())
    return Neighbors(idx, w, mask)


def dense_support(nbr: Neighbors) -> torch.Tensor:
    """The support ``S [..., N, N]`` of neighbour lists ``[..., N, k]`` (zeros, then each
    listed weight at its ``j``; the padding writes 0 on the diagonal, which is 0)."""
    shape = (*nbr.idx.shape[:-1], nbr.idx.shape[-2])
    S = torch.zeros(shape, dtype=nbr.w.dtype, device=nbr.w.device)
    return S.scatter_(-1, nbr.idx, nbr.w)
