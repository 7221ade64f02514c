"""The LGTC cell: cluster-consensus graph ODE of paper §III.B, Eq. 6 (docs/semantics.md §5).

Team state ``x in R^{N x F}`` (batched ``[B, N, F]``), consumer features ``Phi [B, M, G]``,
input ``Delta [B, N, G]``, support ``S [B, N, N]``:

    Xi = softmax( tanh(Delta + x A_0 + S x A_1 + b_x) Phi^T )          [B, N, M]
    f  = relu( W Phi_{argmax_m Xi_i} + b )                              [B, N, F]
       (or, with ``gate="soft"``, f = sum_m Xi_im relu(W Phi_m + b): differentiable in Xi)
    x' = -(tau + f) o x - S x Abar + f o B_f,    Abar = A^T A (PSD)

with ``tau >= 0`` and ``B_f = tanh(raw) in (-1, 1)`` by construction (Assumption 1), and
``tau = softplus(raw) + rowsum|Abar|`` when ``ModelConfig.leak_dominates_coupling`` (default).

Solver: semi-implicit (fused) Euler, the linear leak implicit and the rest explicit,

    x <- (x + h (f o B_f - S x Abar)) / (1 + h (tau + f)).

Invariance of [-1, 1] (entry i, q; ``d_i = sum_j |S_ij| <= 1``, ``a_q = sum_r |Abar_qr|``): if
``|x| <= 1`` entry-wise then ``|num| <= 1 + h f_iq |B_q| + h d_i a_q``, so ``|x^+_iq| <= 1``
whenever

    tau_q + f_iq (1 - |B_q|) >= d_i a_q                                  (*)

for EVERY h > 0: (*) is the continuous-time condition (the vector field points inward on the
faces of the cube) and does not involve the step; it is tight (a neighbour state of signs
matching ``Abar_q`` attains the bound). With ``leak_dominates_coupling`` (*) holds for every
parameter value (``tau_q >= a_q >= d_i a_q``), so ``ModelConfig`` only asks ``h > 0`` finite.
Why this scheme: explicit Euler would need ``h (tau_q + f_iq + d_i a_q) <= 1`` as well, which no
config can guarantee since ``f`` is an unbounded ReLU; an exponential integrator keeps (*) too
but costs an ``exp`` per entry and unfold; the fused step is the LTC networks' solver, one
division. As h grows the map tends to the equilibrium map ``(f o B_f - S x Abar) / (tau + f)``,
still a contraction, so large steps stay well defined (the discrete rate ``c_h`` of
``regularizer`` falls below the continuous ``c``).

Contraction (same inputs ``f, S``): ``|dx^+_iq| <= (1 + h d_i a_q) / (1 + h (tau_q + f_iq))
||dx||_inf``, i.e. per unfold a factor ``exp(-h c_h)`` with ``c_h <= c = min(tau + f - d a)``,
the continuous rate of Theorem 1 (see ``regularizer.contraction_rate``).

Messages: per unfold each agent sends one vector, ``x_j [A_1 | -h Abar]`` (``exchange``: the
attention filter and the coupling share it), i.e. one neighbour exchange per unfold; U unfolds
reach U hops. The state of a disabled agent is not sent (its column of S is zero).
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from typing import NamedTuple

import torch
import torch.nn.functional as F_
from torch import nn

from lgtc.models.graph import Neighbors, gather_rows, propagate

#: ``LGTCCell.gate`` modes: the paper's hard selection, or the attention-weighted mix.
GATES = ("argmax", "soft")


def attention_logits(
    q: torch.Tensor, keys_t: torch.Tensor, bias: torch.Tensor | None = None
) -> torch.Tensor:
    """``q [B, N, G]`` against ``keys_t`` ``[B, G, M]`` (shared) or ``[B, N, G, M]`` (per agent),
    plus ``bias [B, N, M]``: the logits ``[B, N, M]`` of the attention Xi."""
    if keys_t.dim() == 3:
        logits = torch.bmm(q, keys_t)
    else:
        logits = torch.matmul(q.unsqueeze(-2), keys_t).squeeze(-2)
    return logits if bias is None else logits + bias


class CellParams(NamedTuple):
    """Tensors derived from the parameters alone (see ``LGTCCell.derived``)."""

    w_state: torch.Tensor
    """[F, 2(G + F)] = ``[A_0 | I | A_1 | -h Abar]``: with ``Z = x w_state`` and the exchange
    ``z = Z[:, :G+F] + S Z[:, G+F:]``, ``z = [x A_0 + S x A_1, x - h S x Abar]``."""
    one_plus_htau: torch.Tensor
    """[F]: ``1 + h tau``."""
    h_drive: torch.Tensor
    """[F]: ``h B_f``."""


class CellOutput(NamedTuple):
    """Result of one environment step of the cell (U unfolds)."""

    x: torch.Tensor
    """[B, N, F] next state."""
    xi: torch.Tensor | None
    """[B, N, M] attention of the last unfold (evaluated at the state before that unfold),
    ``[B, N, k]`` over each agent's consumer view when ``forward`` has ``consumer_view``;
    None from an intermediate ``unfold`` (``want_xi=False``)."""
    f: torch.Tensor
    """[B, N, F] gate of the last unfold."""
    selected: torch.Tensor
    """[B, N] long, consumer selected by each agent in the last unfold (a global consumer
    index after ``forward``, with or without a consumer view)."""


class LGTCCell(nn.Module):
    """Eq. 6 of the paper with the fused semi-implicit Euler solver.

    Args:
        feat_dim: G.
        state_dim: F.
        ode_step: h > 0, ODE time per unfold.
        unfolds: U >= 1, unfolds per ``forward`` call (one environment step).
        leak_dominates_coupling: see ``ModelConfig``.
        gate: ``'argmax'`` (the paper: the row of the selected consumer) or ``'soft'`` (the
            attention-weighted mix of the rows; see ``ModelConfig.gate``).
    """

    def __init__(
        self,
        feat_dim: int,
        state_dim: int,
        ode_step: float,
        unfolds: int,
        leak_dominates_coupling: bool = True,
        gate: str = "argmax",
    ) -> None:
        super().__init__()
        if not ode_step > 0 or unfolds < 1:
            raise ValueError(f"need ode_step > 0 and unfolds >= 1, got {ode_step}, {unfolds}")
        if gate not in GATES:
            raise ValueError(f"gate={gate!r} is invalid: accepted values are {GATES}")
        self.gate_mode = gate
        G, F = feat_dim, state_dim
        self.G, self.F = G, F
        self.h = float(ode_step)
        self.unfolds = int(unfolds)
        self.leak_dominates_coupling = bool(leak_dominates_coupling)
        # A: Abar = A^T A; entries ~ N(0, 0.03^2) give row sums |Abar_q|_1 ~ 0.4 at F = 64.
        self.A = nn.Parameter(torch.randn(F, F) * (0.24 / F**0.5))
        self.A0 = nn.Parameter(torch.randn(F, G) / F**0.5)
        self.A1 = nn.Parameter(torch.randn(F, G) / F**0.5)
        self.b_x = nn.Parameter(torch.zeros(G))
        self.gate = nn.Linear(G, F)
        self.tau_raw = nn.Parameter(torch.zeros(F))  # softplus(0) = ln 2
        self.bf_raw = nn.Parameter(torch.randn(F))
        self._frozen: CellParams | None = None

    # ----- parameters of the ODE -------------------------------------------------------------
    def coupling(self) -> torch.Tensor:
        """``Abar = A^T A``, ``[F, F]``, symmetric PSD (paper's Remark)."""
        return self.A.t() @ self.A

    def leak(self, abar: torch.Tensor | None = None) -> torch.Tensor:
        """``tau``, ``[F]``, ``>= 0`` by construction (plus ``rowsum|Abar|`` if dominating)."""
        tau = F_.softplus(self.tau_raw)
        if self.leak_dominates_coupling:
            abar = self.coupling() if abar is None else abar
            tau = tau + abar.abs().sum(dim=-1)
        return tau

    def drive(self) -> torch.Tensor:
        """``B_f = tanh(raw) in (-1, 1)``, ``[F]`` (Assumption 1)."""
        return torch.tanh(self.bf_raw)

    def gate_of(self, phi: torch.Tensor) -> torch.Tensor:
        """``f_m = relu(W Phi_m + b)``: ``[..., G] -> [..., F]`` (the gate for a selection)."""
        return torch.relu(F_.linear(phi, self.gate.weight, self.gate.bias))

    def select(
        self, logits: torch.Tensor, gate_table: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor | None]:
        """The gate ``f [B, N, F]`` from the attention logits ``[B, N, M]`` and the table
        ``[B, M, F]``, the selection ``[B, N]`` (argmax) and, for ``'soft'``, Xi ``[B, N, M]``.

        ``'argmax'``: ``f_i = table[argmax_m logits_im]`` (no gradient to the logits; an input
        reaches the state only when the selection flips). ``'soft'``: ``f_i = sum_m Xi_im
        table_m``, a convex mix of non-negative rows, so ``f >= 0`` and every property of the
        module docstring holds unchanged. A per-agent table ``[B, N, k, F]`` (the rows of each
        agent's consumer view) goes with logits ``[B, N, k]``; the selection is then the
        position in the view."""
        sel = logits.argmax(dim=-1)
        per_agent = gate_table.dim() == 4
        if self.gate_mode == "soft":
            xi = torch.softmax(logits, dim=-1)
            if per_agent:
                return torch.matmul(xi.unsqueeze(-2), gate_table).squeeze(-2), sel, xi
            return torch.bmm(xi, gate_table), sel, xi
        if per_agent:
            idx = sel[..., None, None].expand(-1, -1, 1, self.F)
            return torch.gather(gate_table, 2, idx).squeeze(2), sel, None
        f = torch.gather(gate_table, 1, sel.unsqueeze(-1).expand(-1, -1, self.F))
        return f, sel, None

    # ----- the solver ------------------------------------------------------------------------
    def compute_derived(self) -> CellParams:
        """``CellParams`` from the current parameters (differentiable)."""
        abar = self.coupling()
        tau = self.leak(abar)
        eye = torch.eye(self.F, dtype=abar.dtype, device=abar.device)
        w_state = torch.cat([self.A0, eye, self.A1, abar * (-self.h)], dim=1)
        return CellParams(w_state, 1.0 + self.h * tau, self.h * self.drive())

    def derived(self) -> CellParams:
        """``CellParams`` reused by every unfold; the frozen copy inside ``frozen()``."""
        return self._frozen if self._frozen is not None else self.compute_derived()

    @contextmanager
    def frozen(self) -> Iterator[LGTCCell]:
        """Inference-only context: the parameter-derived tensors are computed once (detached)
        and reused by every call until exit. The parameters must not change inside."""
        with torch.no_grad():
            self._frozen = self.compute_derived()
        try:
            yield self
        finally:
            self._frozen = None

    def exchange(self, x: torch.Tensor, S: torch.Tensor | Neighbors, p: CellParams) -> torch.Tensor:
        """The unfold's one neighbour exchange (neighbours send ``x [A_1 | -h Abar]``).

        ``x [B, N, F], S [B, N, N] -> z [B, N, G + F] = [x A_0 + S x A_1, x - h S x Abar]``;
        ``S`` may be its neighbour lists (``models.graph.Neighbors``: the same product in
        O(N k), the network's ``graph_mode``).
        """
        za = x @ p.w_state
        k = self.G + self.F
        if isinstance(S, Neighbors):
            return za[..., :k] + propagate(S, za[..., k:])
        return torch.baddbmm(za[..., :k], S, za[..., k:])

    def advance(self, z: torch.Tensor, f: torch.Tensor, p: CellParams) -> torch.Tensor:
        """Fused semi-implicit Euler: ``(x - h S x Abar + h f o B_f) / (1 + h tau + h f)``."""
        return torch.addcmul(z[..., self.G :], f, p.h_drive) / torch.add(
            p.one_plus_htau, f, alpha=self.h
        )

    def unfold(
        self,
        x: torch.Tensor,
        S: torch.Tensor,
        delta_bx: torch.Tensor,
        phi_t: torch.Tensor,
        gate_table: torch.Tensor,
        p: CellParams,
        want_xi: bool = True,
        logit_bias: torch.Tensor | None = None,
    ) -> CellOutput:
        """One unfold (one neighbour exchange) of Eq. 6.

        Args:
            x: ``[B, N, F]`` state.
            S: ``[B, N, N]`` support (disabled agents already masked), or its ``Neighbors``.
            delta_bx: ``[B, N, G]``, ``Delta + b_x``.
            phi_t: ``[B, G, M]``, ``Phi^T`` (the paper), or per-agent keys ``[B, N, G, M]``
                (the agent-relative pair features ``P_i^T``, ``lgtc.models.relative``).
            gate_table: ``[B, M, F]``, ``relu(W Phi_m + b)`` for every consumer (or its rows
                on each agent's consumer view, ``[B, N, k, F]``: see ``select``).
            p: ``derived()``.
            want_xi: compute the softmax (only the last unfold's is returned).
            logit_bias: ``[B, N, M]`` added to the attention logits (the relative encoder's
                prior), or None.

        Returns:
            ``CellOutput`` (``xi`` is None when ``want_xi`` is False).
        """
        z = self.exchange(x, S, p)
        logits = attention_logits(torch.tanh(z[..., : self.G] + delta_bx), phi_t, logit_bias)
        f, sel, xi = self.select(logits, gate_table)
        x_next = self.advance(z, f, p)
        if want_xi and xi is None:
            xi = torch.softmax(logits, dim=-1)
        return CellOutput(x_next, xi if want_xi else None, f, sel)

    def forward(
        self,
        x: torch.Tensor,
        S: torch.Tensor,
        delta: torch.Tensor,
        phi: torch.Tensor,
        params: CellParams | None = None,
        keys: torch.Tensor | None = None,
        logit_bias: torch.Tensor | None = None,
        consumer_view: torch.Tensor | None = None,
    ) -> CellOutput:
        """One environment step: U unfolds from ``x``.

        Args:
            x: ``[B, N, F]`` state, entries in [-1, 1].
            S: ``[B, N, N]`` support (disabled agents masked out), or its ``Neighbors``.
            delta: ``[B, N, G]`` input Delta.
            phi: ``[B, M, G]`` consumer features (they drive the gate ``f``).
            params: ``derived()`` if the caller already has it (e.g. once per sequence).
            keys: ``[B, N, M, G]`` per-agent attention keys (None: ``phi``, the paper's).
            logit_bias: ``[B, N, M]`` added to the attention logits, or None.
            consumer_view: ``[B, N, k]`` consumer indices (``ModelConfig.consumer_topk``):
                ``keys`` and ``logit_bias`` are then ``[B, N, k, G]`` and ``[B, N, k]``, over
                agent i's view; the gate table is computed per consumer and gathered on it.

        Returns:
            ``CellOutput`` with the state after U unfolds and the last unfold's Xi (over the
            view if any), f, selection (global consumer indices).
        """
        p = self.derived() if params is None else params
        delta_bx = delta + self.b_x
        phi_t = (phi if keys is None else keys).transpose(-1, -2)
        gate_table = self.gate_of(phi)
        if consumer_view is not None:
            gate_table = gather_rows(gate_table, consumer_view)  # [B, N, k, F]
        out = None
        for u in range(self.unfolds):
            last = u == self.unfolds - 1
            out = self.unfold(x, S, delta_bx, phi_t, gate_table, p, last, logit_bias)
            x = out.x
        assert out is not None
        if consumer_view is not None:  # the position in the view -> the consumer's index
            out = out._replace(
                selected=consumer_view.gather(-1, out.selected.unsqueeze(-1))[..., 0]
            )
        return out

    # ----- the ODE with an exogenous gate (Theorems 1-2, tests) ------------------------------
    def rhs(self, x: torch.Tensor, S: torch.Tensor, f: torch.Tensor) -> torch.Tensor:
        """Continuous right-hand side ``-(tau + f) o x - S x Abar + f o B_f`` (f given)."""
        abar = self.coupling()
        return -(self.leak(abar) + f) * x - torch.bmm(S, x) @ abar + f * self.drive()

    def ode_step(self, x: torch.Tensor, S: torch.Tensor, f: torch.Tensor) -> torch.Tensor:
        """One fused semi-implicit Euler unfold with a given gate ``f [B, N, F] >= 0``: the same
        ``exchange`` and ``advance`` as ``unfold``, with the attention bypassed."""
        p = self.derived()
        return self.advance(self.exchange(x, S, p), f, p)
