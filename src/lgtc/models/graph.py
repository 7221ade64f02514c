"""Graph utilities: the 1-hop graph filter and the support matrix S (paper §III.B, Remark).

``S`` is the left-normalized adjacency ``D^-1 A`` of the communication graph, batched
``[B, N, N]``; row ``i`` holds agent ``i``'s incoming weights, so ``(S X)_i`` is the mean of
its neighbours' rows of ``X`` (zero for an isolated agent). Each product ``S X`` is one
neighbour exchange.
"""

from __future__ import annotations

import torch
from torch import nn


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

    def forward(self, S: torch.Tensor, X: torch.Tensor) -> torch.Tensor:
        """``S [B, N, N], X [B, N, in] -> [B, N, out]``."""
        return self.lin(torch.cat([X, torch.bmm(S, X)], dim=-1))
