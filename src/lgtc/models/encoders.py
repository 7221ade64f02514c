"""DeepSets encoders of consumers and agents over resource kinds (paper §III.B, docs/semantics.md
§5).

Consumer features ``Phi_m = phi2( sum_l phi1(d_m, R_m, de_ml, kappa_ml) )`` and agent features
``Psi_i = psi2( sum_l psi1(p_i, so_il, kappa_il) )``: the sum runs over the kinds ``l`` that the
consumer demands (``de_ml > 0``) or the agent carries (``so_il > 0``), so the features are
invariant to the order in which the kinds are listed and a kind out of the set has no
influence at all. ``kappa_l`` is a learned kind embedding plus a learned depletion-mode
embedding (0 instantaneous, 1 persistent). ``phi1``: one ReLU layer of width H; ``phi2``:
Linear(H, G) - ReLU - Linear(G, G). Batched ``[B, P, ...]`` over P entities.

Implementation note: ``phi1``'s layer is affine in its concatenated input ``[ctx, q_l,
kappa_l]``, so it is evaluated as ``ctx W_c + q_l w_q + (E_kind[l] + E_mode[mode_l]) W_k + b``;
an embedding times ``W_k`` is itself an embedding, so the two tables are learned directly in
the layer's space (the same function class, fewer ops per call).
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager

import torch
import torch.nn.functional as F_
from torch import nn


class KindSetEncoder(nn.Module):
    """DeepSets over resource kinds: ``out = phi2( sum_{l : q_l > 0} phi1(ctx, q_l, kappa_l) )``.

    Args:
        ctx_dim: size of the per-entity context (``[d_m, R_m]`` for consumers, ``p_i`` for
            agents).
        n_kinds: K, size of the kind embedding table.
        hidden: width H of ``phi1`` (the element network).
        out_dim: G, width of the output features.
    """

    def __init__(self, ctx_dim: int, n_kinds: int, hidden: int, out_dim: int) -> None:
        super().__init__()
        self.ctx = nn.Linear(ctx_dim, hidden)
        self.qty = nn.Parameter(torch.empty(hidden).uniform_(-1.0, 1.0))  # as nn.Linear(1, H)
        self.kind_emb = nn.Parameter(0.5 * torch.randn(n_kinds, hidden))
        self.mode_emb = nn.Parameter(0.5 * torch.randn(2, hidden))
        self._frozen: tuple[torch.Tensor, torch.Tensor] | None = None
        self.phi2_in = nn.Linear(hidden, out_dim)
        self.phi2_out = nn.Linear(out_dim, out_dim)

    def kappa_table(self) -> tuple[torch.Tensor, torch.Tensor]:
        """``(E_kind + E_mode[0] [K, H], E_mode[1] - E_mode[0] [H])``, so that
        ``kappa_l = E_kind[l] + E_mode[mode_l] = table[l] + mode_l * diff`` (mode in {0, 1})."""
        return self.kind_emb + self.mode_emb[0], self.mode_emb[1] - self.mode_emb[0]

    @contextmanager
    def frozen(self) -> Iterator[KindSetEncoder]:
        """Inference-only: reuse one detached ``kappa_table`` until exit."""
        with torch.no_grad():
            self._frozen = self.kappa_table()
        try:
            yield self
        finally:
            self._frozen = None

    def forward(
        self,
        ctx: torch.Tensor,
        qty: torch.Tensor,
        kind_mode: torch.Tensor,
        kind_index: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """Encode entities from their context and per-kind quantities.

        Args:
            ctx: ``[B, P, c]`` context of P entities (consumers or agents).
            qty: ``[B, P, K]`` quantity per kind (demand or supply); kinds with ``qty == 0``
                are not in the entity's set and do not enter the sum.
            kind_mode: ``[K]``, depletion mode of each listed kind (0 or 1; long or float).
            kind_index: ``[K]`` long, identity of each listed kind (default ``0..K-1``);
                permuting the kind axis of ``qty``, ``kind_mode`` and ``kind_index`` together
                leaves the output unchanged.

        Returns:
            ``[B, P, G]`` features.
        """
        table, diff = self._frozen if self._frozen is not None else self.kappa_table()
        if kind_index is not None:
            table = table[kind_index]
        kappa = torch.addcmul(table, kind_mode.to(diff.dtype).unsqueeze(-1), diff)  # [K, H]
        base = F_.linear(ctx, self.ctx.weight, self.ctx.bias).unsqueeze(-2) + kappa
        h = torch.relu(torch.addcmul(base, qty.unsqueeze(-1), self.qty))  # [B, P, K, H]
        pooled = (h * (qty > 0).unsqueeze(-1)).sum(dim=-2)  # sum over {l : q_l > 0}, [B, P, H]
        p1, p2 = self.phi2_in, self.phi2_out
        return F_.linear(torch.relu(F_.linear(pooled, p1.weight, p1.bias)), p2.weight, p2.bias)


class ConsumerEncoder(KindSetEncoder):
    """``Phi_m = phi2(sum_l phi1(d_m, R_m, de_ml, kappa_ml))`` (paper Eq. for Phi_m).

    [choice] The interaction radius ``R_m`` is part of the consumer's context (the paper lists
    ``d_m, de_ml, kappa_ml``; ``R_m`` may be randomized, so the network sees it).
    """

    def __init__(self, dim: int, n_kinds: int, hidden: int, out_dim: int) -> None:
        super().__init__(dim + 1, n_kinds, hidden, out_dim)

    def encode(
        self,
        consumer_pos: torch.Tensor,
        consumer_radius: torch.Tensor,
        consumer_demand: torch.Tensor,
        kind_mode: torch.Tensor,
        kind_index: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """``[B, M, n], [B, M], [B, M, K], [K] -> Phi [B, M, G]``."""
        ctx = torch.cat([consumer_pos, consumer_radius.unsqueeze(-1)], dim=-1)
        return self(ctx, consumer_demand, kind_mode, kind_index)


class AgentEncoder(KindSetEncoder):
    """``Psi_i = psi2(sum_l psi1(p_i, so_il, kappa_il))`` over the kinds agent i carries."""

    def __init__(self, dim: int, n_kinds: int, hidden: int, out_dim: int) -> None:
        super().__init__(dim, n_kinds, hidden, out_dim)

    def encode(
        self,
        agent_pos: torch.Tensor,
        agent_supply: torch.Tensor,
        kind_mode: torch.Tensor,
        kind_index: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """``[B, N, n], [B, N, K], [K] -> Psi [B, N, G]``."""
        return self(agent_pos, agent_supply, kind_mode, kind_index)
