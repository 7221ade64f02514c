"""Communication graph and geometry helpers (docs/semantics.md §1)."""

from __future__ import annotations

import torch


def pairwise_dist(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Euclidean distances ``[B, P, Q]`` between ``a[B, P, n]`` and ``b[B, Q, n]``.

    Computed from differences (not the ``|a|^2 + |b|^2 - 2ab`` trick) so that zero distances
    are exact and thresholds are reproducible.
    """
    return (a.unsqueeze(2) - b.unsqueeze(1)).norm(dim=-1)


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
    CPU the k nearest come from one pass per row (``_graph_kernels.nearest_k``: the same ``A``
    bit for bit, faster at every N measured, 10 to 3000; issue 22); elsewhere from ``topk``."""
    d = pairwise_dist(pos, pos) if dist is None else dist  # [B, N, N]
    N = pos.shape[1]
    kernel = d.device.type == "cpu" and d.dtype in (torch.float32, torch.float64)
    if max_neighbors is not None and max_neighbors < N - 1 and kernel:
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
    ``dtype``, by the kernel ``_graph_kernels.nearest_k`` on CPU tensors; ``radius`` in ``d``'s
    dtype, as torch compares ``d <= radius``."""
    from lgtc.env._graph_kernels import nearest_k  # numba: loaded on first use

    A = torch.zeros(d.shape, dtype=dtype)
    dn = d.detach().contiguous().numpy()
    act = active.detach().expand(d.shape[:2]).contiguous().numpy()
    nearest_k(dn, dn.dtype.type(radius), act, int(k), A.numpy())
    return A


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
    """The graph support ``S[B, N, N]`` used by the model: left-normalized adjacency."""
    return left_normalize(adjacency(pos, radius, active, dist, max_neighbors))
