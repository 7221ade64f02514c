"""Resource delivery for one step, as pure tensor functions (docs/semantics.md §1).

Ordering rule: when several agents are at the same consumer on the same step, they are served
in increasing agent index. Agent ``i`` releases ``q_i = clip(de - sum_{j<i at m} so_j, 0, so_i)``
so that ``sum_i q_i = min(de, sum_i so_i)``: exactly what the consumer loses.
"""

from __future__ import annotations

import torch


def at_consumer(dist: torch.Tensor, radius: torch.Tensor, active: torch.Tensor) -> torch.Tensor:
    """One-hot ``[B, N, M]`` (bool): the consumer an agent is *at*.

    An agent is at ``m`` when ``|p_i - d_m| <= R_m``; where areas overlap, at the nearest one.
    Disabled agents are at no consumer. ``radius`` is ``[B, M]``, or ``[B, N, M]`` when each
    agent's row lists its own consumers (``dist`` then holds those pairs only).
    """
    inside = dist <= (radius if radius.dim() == dist.dim() else radius.unsqueeze(1))
    masked = dist.masked_fill(~inside, float("inf"))
    nearest = masked.argmin(dim=-1, keepdim=True)  # [B, N, 1]
    onehot = torch.zeros_like(inside).scatter_(-1, nearest, True)
    return onehot & inside & active.unsqueeze(-1)


def ordered_release(offer: torch.Tensor, need: torch.Tensor) -> torch.Tensor:
    """Quantities ``q[B, N, M, K]`` released by agents, served in agent-index order.

    ``offer[B, N, M, K]`` is what agent ``i`` can give consumer ``m`` (its supply where it is
    at ``m``, zero elsewhere); ``need[B, M, K]`` is what the consumer still takes.
    """
    before = offer.cumsum(dim=1) - offer  # supply offered by lower-index agents
    room = (need.unsqueeze(1) - before).clamp_min(0.0)
    return torch.minimum(offer, room)
