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
    onehot = nearest == torch.arange(dist.shape[-1], device=dist.device)  # ONNX-traceable
    return onehot & inside & active.unsqueeze(-1)


def ordered_release(offer: torch.Tensor, need: torch.Tensor) -> torch.Tensor:
    """Quantities ``q[B, N, M, K]`` released by agents, served in agent-index order.

    ``offer[B, N, M, K]`` is what agent ``i`` can give consumer ``m`` (its supply where it is
    at ``m``, zero elsewhere); ``need[B, M, K]`` is what the consumer still takes.
    """
    before = offer.cumsum(dim=1) - offer  # supply offered by lower-index agents
    room = (need.unsqueeze(1) - before).clamp_min(0.0)
    return torch.minimum(offer, room)


# ----- the same rules on per-agent tensors (``ResourceEnv.delivery``; design.md "Swarm scale")
# An agent is at one consumer at most, so the [B, N, M, K] offers above hold at most K
# non-zeros per agent. The functions below keep that consumer's index and the agent's [B, N, K]
# quantities instead: O(N K) after the distances, with the same values (see each one).


def consumer_index(dist: torch.Tensor, radius: torch.Tensor, active: torch.Tensor) -> torch.Tensor:
    """``[B, N]`` long: the consumer agent i is at (``at_consumer``'s rule), -1 for none. On
    the CPU by the one-pass kernel ``_kernels.nearest_inside`` (the same indices; docs/design.md,
    "Swarm scale")."""
    kernel = dist.device.type == "cpu" and dist.dtype in (torch.float32, torch.float64)
    if kernel and radius.dtype == dist.dtype and dist.dim() == 3 and dist.shape[-1] > 0:
        from lgtc.env._kernels import nearest_inside  # numba: loaded on first use

        out = torch.empty(dist.shape[:2], dtype=torch.long)
        rad = radius.detach().expand(dist.shape[0], dist.shape[2]).contiguous().numpy()
        act = active.detach().expand(dist.shape[:2]).contiguous().numpy()
        nearest_inside(dist.detach().contiguous().numpy(), rad, act, out.numpy())
        return out
    inside = dist <= radius.unsqueeze(1)  # [B, N, M]
    nearest = dist.masked_fill(~inside, float("inf")).argmin(dim=-1)  # [B, N]
    at = inside.gather(-1, nearest.unsqueeze(-1)).squeeze(-1) & active
    return torch.where(at, nearest, -1)


class _Segments:
    """The agents at a consumer, per (environment, consumer), in increasing agent index: the
    layout ``[B M, L, ...]`` (``L`` the most agents at one consumer) on which
    ``ordered_release_at`` runs ``ordered_release``'s cumulative sum."""

    def __init__(self, consumer: torch.Tensor, M: int) -> None:
        B = consumer.shape[0]
        b, i = (consumer >= 0).nonzero(as_tuple=True)  # row-major: agents in index order
        key = b * M + consumer[b, i]  # the (environment, consumer) of each agent at one
        order = torch.sort(key, stable=True).indices  # stable: index order within a segment
        self.b, self.i, self.key = b[order], i[order], key[order]
        cnt = torch.bincount(self.key, minlength=B * M)
        self.rank = (
            torch.arange(len(self.key), device=consumer.device) - (cnt.cumsum(0) - cnt)[self.key]
        )
        self.rows, self.width = B * M, max(1, int(cnt.max()) if cnt.numel() else 1)

    def layout(self, x: torch.Tensor) -> torch.Tensor:
        """``x [B, N, K]`` of the agents at a consumer -> ``[B M, L, K]`` (0 on padding)."""
        out = x.new_zeros(self.rows, self.width, x.shape[-1])
        out[self.key, self.rank] = x[self.b, self.i]
        return out


def ordered_release_at(
    consumer: torch.Tensor, offer: torch.Tensor, need: torch.Tensor
) -> torch.Tensor:
    """``ordered_release`` on per-agent offers: ``q [B, N, K]`` released by agent i at its
    consumer ``consumer [B, N]`` (-1: none, then q = 0) from ``offer [B, N, K]`` and
    ``need [B, M, K]``. The values are those of the dense rule, bit for bit: torch's
    cumulative sum adds in index order (in double for float32), and the zeros the dense
    ``[B, N, M, K]`` offer holds between the agents at a consumer add nothing."""
    B, _, K = offer.shape
    M = need.shape[1]
    seg = _Segments(consumer, M)
    q = torch.zeros_like(offer)
    if seg.key.numel() == 0:
        return q
    lay = seg.layout(offer)  # [B M, L, K]
    before = lay.cumsum(dim=1) - lay
    room = (need.reshape(B * M, 1, K) - before).clamp_min(0.0)
    q[seg.b, seg.i] = torch.minimum(lay, room)[seg.key, seg.rank]
    return q


def per_consumer(consumer: torch.Tensor, x: torch.Tensor, M: int) -> torch.Tensor:
    """``sum_{i at m} x_i``, ``[B, M, K]``, of per-agent ``x [B, N, K]`` (agent index order;
    the dense ``x.sum(1)`` of ``[B, N, M, K]`` adds the same terms, in torch's reduction order:
    equal to rounding, exactly where at most two agents are at a consumer)."""
    B, _, K = x.shape
    at = consumer >= 0
    flat = (torch.arange(B, device=x.device).unsqueeze(1) * M + consumer.clamp_min(0))[at]
    out = x.new_zeros(B * M, K).index_add_(0, flat, x[at])
    return out.view(B, M, K)


# ----- either form: ``at`` is at_consumer's one-hot [b, N, M] (dense) or consumer_index's
# [b, N] (sparse); quantities are [b, N, M, K] or [b, N, K] accordingly
def release(at: torch.Tensor, supply: torch.Tensor, need: torch.Tensor) -> torch.Tensor:
    """``ordered_release`` of the agents' ``supply [b, N, K]`` at their consumers ``at``."""
    if at.dim() == 2:
        return ordered_release_at(at, supply, need)
    return ordered_release(at.unsqueeze(-1).to(supply.dtype) * supply.unsqueeze(2), need)


def received(at: torch.Tensor, x: torch.Tensor, M: int) -> torch.Tensor:
    """What the consumers receive, ``[b, M, K]``, of the agents' quantities ``x``."""
    return per_consumer(at, x, M) if at.dim() == 2 else x.sum(1)


def outstanding(
    at: torch.Tensor,
    supply: torch.Tensor,
    demand0: torch.Tensor,
    remaining: torch.Tensor,
    pers: torch.Tensor,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Outstanding demand ``[b, M, K]`` and the persistent delivery (``[b, N, M, K]``, or
    ``[b, N, K]`` with ``at`` a consumer index) of the agents' ``supply [b, N, K]`` at ``at``,
    from the dealt demand ``demand0 [b, M, K]``, the open instantaneous demand ``remaining``
    and ``pers [K]`` (1.0 on a persistent kind, 0.0 on an instantaneous one;
    docs/semantics.md §1)."""
    deliv = release(at, supply * pers, demand0 * pers)
    got = received(at, deliv, demand0.shape[1])
    out = remaining * (1.0 - pers) + (demand0 * pers - got).clamp_min(0.0)
    return out, deliv
