"""Graph utilities: the 1-hop graph filter and the support matrix S (paper §III.B, Remark).

``S`` is the left-normalized adjacency ``D^-1 A`` of the communication graph, batched
``[B, N, N]``; row ``i`` holds agent ``i``'s incoming weights, so ``(S X)_i`` is the mean of
its neighbours' rows of ``X`` (zero for an isolated agent). Each product ``S X`` is one
neighbour exchange.

**Dense or sparse.** ``S`` is dense ``[B, N, N]``; for large sparse graphs the same products are
evaluated on neighbour lists (``Neighbors``: ``[B, N, k]`` indices and weights, ``k`` the
largest degree), O(N k) instead of O(N^2). ``graph_view`` picks the form (``GRAPH_MODES``):
'auto' takes the lists when ``N >= SPARSE_MIN_AGENTS`` and ``k <= N / SPARSE_MAX_FILL``
(measured in ``benchmarks/scale.py``: a dense ``bmm`` is faster on dense graphs, e.g. the
default radius C = 1 in Q = [-1, 1]^2, where k is a third of N or more).
"""

from __future__ import annotations

import torch
from torch import nn

from lgtc.env.graph import Neighbors

GRAPH_MODES = ("auto", "dense", "sparse")
SPARSE_MIN_AGENTS = 256
SPARSE_MAX_FILL = 8


def neighbors_of(S: torch.Tensor, nz: torch.Tensor | None = None) -> Neighbors:
    """``S [B, N, N] -> Neighbors`` with ``k = max(1, largest row count of non-zeros)``;
    O(B N^2) once, then every product on the lists is O(B N k). ``nz``: ``S != 0`` if the
    caller has it."""
    B, N, _ = S.shape
    nz = S != 0 if nz is None else nz
    cnt = nz.sum(-1)  # [B, N]
    k = max(1, int(cnt.max()) if cnt.numel() else 1)
    b, i, j = nz.nonzero(as_tuple=True)  # row-major: rows in order, j increasing in a row
    start = torch.cumsum(cnt.reshape(-1), 0) - cnt.reshape(-1)  # first entry of each row
    slot = torch.arange(b.numel(), device=S.device) - start[b * N + i]
    idx = torch.arange(N, device=S.device).expand(B, N).unsqueeze(-1).repeat(1, 1, k)
    idx[b, i, slot] = j
    w = torch.zeros(B, N, k, dtype=S.dtype, device=S.device)
    w[b, i, slot] = S[b, i, j]
    mask = torch.zeros(B, N, k, dtype=torch.bool, device=S.device)
    mask[b, i, slot] = True
    return Neighbors(idx, w, mask)


def graph_view(S: torch.Tensor, mode: str = "auto") -> torch.Tensor | Neighbors:
    """``S`` itself ('dense') or its ``Neighbors`` ('sparse'); 'auto' as in the module doc."""
    if mode not in GRAPH_MODES:
        raise ValueError(f"graph mode {mode!r} is invalid: accepted values are {GRAPH_MODES}")
    N = S.shape[-1]
    if mode == "dense" or (mode == "auto" and N < SPARSE_MIN_AGENTS):
        return S
    nz = S != 0
    if mode == "auto" and int(nz.sum(-1).max()) * SPARSE_MAX_FILL > N:
        return S
    return neighbors_of(S, nz)


def support_view(
    S: torch.Tensor, active: torch.Tensor, mode: str = "auto"
) -> tuple[torch.Tensor, torch.Tensor | Neighbors]:
    """``(mask_support(S, active), graph_view(of it, mode))``: the masked support ``[B, N, N]``
    and its form for the products (itself, or its ``Neighbors`` ``[B, N, k]``), the same
    tensors bit for bit. Where the lists are possible ('sparse', or 'auto' at
    ``N >= SPARSE_MIN_AGENTS``) on contiguous CPU float32 / float64 tensors without autograd,
    by the kernels ``_kernels.masked_support`` (the products and the row counts of non-zeros
    in one pass: no ``[B, N, N]`` bool or int64 copies) and ``_kernels.neighbor_lists``
    (docs/design.md, "Swarm scale"); elsewhere by the torch functions. The masked support is still
    made in full:
    ``Encoded.S`` / ``Aux.S`` return it, and ``Aux.degree`` (the regularizer's rate in
    training) and ``relative.carrier_rank`` read it."""
    if mode not in GRAPH_MODES:
        raise ValueError(f"graph mode {mode!r} is invalid: accepted values are {GRAPH_MODES}")
    if not _view_kernel_applies(S, active, mode):
        masked = mask_support(S, active)
        return masked, graph_view(masked, mode)
    from lgtc.models._kernels import masked_support, neighbor_lists  # numba: on first use

    B, N, _ = S.shape
    masked = torch.empty_like(S, memory_format=torch.contiguous_format)
    cnt = torch.empty((B, N), dtype=torch.long)
    a = active.to(S.dtype).contiguous()  # as mask_support's factor
    most = masked_support(S.numpy(), a.numpy(), masked.numpy(), cnt.numpy())
    if mode == "auto" and most * SPARSE_MAX_FILL > N:
        return masked, masked
    k = max(1, most)
    idx = torch.empty((B, N, k), dtype=torch.long)
    w = torch.empty((B, N, k), dtype=S.dtype)
    mask = torch.empty((B, N, k), dtype=torch.bool)
    neighbor_lists(masked.numpy(), cnt.numpy(), idx.numpy(), w.numpy(), mask.numpy())
    return masked, Neighbors(idx, w, mask)


def obs_support_view(
    obs, mode: str = "auto"
) -> tuple[torch.Tensor | None, torch.Tensor | Neighbors]:
    """``support_view(obs.S, obs.active, mode)`` of an observation, from its neighbour lists
    (``Obs.neighbors``) where they give the same answer without forming ``S``: the lists are
    taken ('sparse', or 'auto' at ``N >= SPARSE_MIN_AGENTS`` with the largest degree at most
    ``N / SPARSE_MAX_FILL``) and every listed agent is active (the mask is then the identity:
    ``S a_i a_j = S``). Returns ``(None, Neighbors)`` there, the lists cut to the largest
    degree (at least 1), the same tensors as ``support_view``'s; elsewhere ``support_view``'s
    answer (which reads ``obs.S``, built from the lists if need be)."""
    if mode not in GRAPH_MODES:
        raise ValueError(f"graph mode {mode!r} is invalid: accepted values are {GRAPH_MODES}")
    nbr, active = obs.neighbors, obs.active
    N = obs.agent_pos.shape[1]
    if nbr is not None and (mode == "sparse" or (mode == "auto" and N >= SPARSE_MIN_AGENTS)):
        B, _, k = nbr.idx.shape
        cnt = nbr.mask.sum(-1)  # [B, N]
        most = int(cnt.max()) if cnt.numel() else 0
        j_on = torch.gather(active, 1, nbr.idx.reshape(B, -1)).view_as(nbr.mask)
        inert = bool((nbr.mask & ~(j_on & active.unsqueeze(-1))).any())
        if not inert and not (mode == "auto" and most * SPARSE_MAX_FILL > N):
            k = max(1, most)
            return None, Neighbors(*(v[..., :k] for v in nbr))
    return support_view(obs.S, active, mode)


def _view_kernel_applies(S: torch.Tensor, active: torch.Tensor, mode: str) -> bool:
    """Whether ``support_view(S, active, mode)`` may take the kernels: lists possible, CPU,
    float32 / float64, ``S [B, N, N]`` contiguous (the torch product keeps ``S``'s layout,
    which the reductions on it follow) with ``B N > 0``, ``active [B, N]``, no autograd; not
    while torch traces or compiles the call (an export's graph must hold torch's ops)."""
    N = S.shape[-1]
    return (
        not (torch.jit.is_tracing() or torch.compiler.is_compiling())
        and (mode == "sparse" or (mode == "auto" and N >= SPARSE_MIN_AGENTS))
        and S.device.type == "cpu"
        and active.device.type == "cpu"
        and S.dtype in (torch.float32, torch.float64)
        and S.dim() == 3
        and S.shape[1] == N
        and tuple(active.shape) == tuple(S.shape[:2])
        and S.numel() > 0
        and S.is_contiguous()
        and not (S.requires_grad or active.requires_grad)
    )


def gather_rows(X: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
    """``X [B, R, F]`` at ``idx [B, N, k]`` -> ``[B, N, k, F]`` (row ``j = idx_bik`` of ``X_b``;
    one ``index_select`` of whole rows on the flattened batch, several times faster than a
    ``gather`` with an expanded index)."""
    B, N, k = idx.shape
    R, F = X.shape[1], X.shape[-1]
    off = (torch.arange(B, device=idx.device) * R).view(B, 1, 1)
    return X.reshape(B * R, F).index_select(0, (idx + off).reshape(-1)).reshape(B, N, k, F)


def propagate(S: torch.Tensor | Neighbors, X: torch.Tensor) -> torch.Tensor:
    """One neighbour exchange ``S X`` (``[B, N, F]``), dense or on neighbour lists."""
    if isinstance(S, Neighbors):
        return (S.w.unsqueeze(-1) * gather_rows(X, S.idx)).sum(-2)
    return torch.bmm(S, X)


def mask_support(S: torch.Tensor, active: torch.Tensor) -> torch.Tensor:
    """Zero the rows and columns of disabled agents: ``S_ij * a_i * a_j``.

    Args:
        S: ``[B, N, N]`` support matrix.
        active: ``[B, N]`` bool.

    Returns:
        ``[B, N, N]``; a disabled agent neither receives nor sends messages.
    """
    a = active.to(S.dtype)
    return S * a.unsqueeze(-1) * a.unsqueeze(-2)


def out_degree_weight(S: torch.Tensor) -> torch.Tensor:
    """``d_i = sum_j |S_ij|``, ``[B, N, N] -> [B, N]`` (1 for a connected agent of ``D^-1 A``,
    0 for an isolated one). Enters the contraction rate (``regularizer``)."""
    return S.abs().sum(dim=-1)


def normalized_adjacency(
    pos: torch.Tensor, radius: float, active: torch.Tensor | None = None
) -> torch.Tensor:
    """``S = D^-1 A`` with ``A_ij = 1`` iff ``|p_i - p_j| <= radius``, ``i != j``, both active.

    A reference construction (for tests and benchmarks; the environment builds its own).

    Args:
        pos: ``[B, N, n]`` positions.
        radius: communication radius C.
        active: ``[B, N]`` bool or None (all active).

    Returns:
        ``[B, N, N]`` row-stochastic rows, zero rows for isolated or disabled agents.
    """
    dist = torch.cdist(pos, pos)
    n = pos.shape[-2]
    adj = (dist <= radius) & ~torch.eye(n, dtype=torch.bool, device=pos.device)
    if active is not None:
        adj = adj & active.unsqueeze(-1) & active.unsqueeze(-2)
    adj = adj.to(pos.dtype)
    deg = adj.sum(dim=-1, keepdim=True)
    return adj / deg.clamp(min=1.0)


class GraphFilter(nn.Module):
    """1-hop graph filter ``Y = sum_{k=0..1} S^k X W_k + b`` (one neighbour exchange).

    Evaluated as ``[X, S X] [W_0; W_1] + b`` with one fused matmul.

    Args:
        in_dim: input features per agent.
        out_dim: output features per agent.
        bias: whether to add ``b`` (``1_N (x) b``, the same for every agent).
    """

    def __init__(self, in_dim: int, out_dim: int, bias: bool = True) -> None:
        super().__init__()
        self.lin = nn.Linear(2 * in_dim, out_dim, bias=bias)

    def forward(self, S: torch.Tensor | Neighbors, X: torch.Tensor) -> torch.Tensor:
        """``S [B, N, N]`` (or its ``Neighbors``), ``X [B, N, in] -> [B, N, out]``."""
        return self.lin(torch.cat([X, propagate(S, X)], dim=-1))
