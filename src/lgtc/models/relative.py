"""Agent-relative encoders: what consumer m is *to agent i*, and where i's neighbours are.

The paper's consumer features ``Phi_m`` (``encoders.ConsumerEncoder``) are computed from
absolute positions and are the same for every agent: what agent i carries meets what consumer
m wants only through the bilinear attention score, and the readout has to subtract absolute
coordinates itself. The 'relative' encoder (``ModelConfig.encoder``, docs/design.md) adds:

- **pair features** ``P_im = MLP(ctx_im, de_m, so_i, min(so_i, de_m), mode)`` with the pair
  context ``ctx_im = [d_m - p_i, |d_m - p_i|, |d_m - p_i| - R_m, R_m]``: what agent i can
  deliver to m and where m is from i. ``P [B, N, M, G]`` scores consumers for the attention
  Xi and is read out through it;
- **an attention prior** ``b_im = w . [match_im, deliverable_im, |d_m - p_i|, inside_im]`` with
  learned ``w`` (zero at init: no rule is hand-coded), added to the attention logits;
- **neighbour features** ``Nb_i`` from the offsets ``p_j - p_i`` to the agents within the
  communication radius (``S_ij > 0``; ``NeighborEncoder``): each neighbour sends its position,
  one hop, so the readout can learn to share a consumer's area without colliding.

Everything agent i computes uses its own observation, the consumers' (every agent observes
them, paper §II) and its neighbours' messages. All maps are shared across agents and
consumers, so the features are equivariant to permutations of agents and of consumers.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from functools import partial

import torch
from torch import nn

from lgtc.env.delivery import at_consumer
from lgtc.models.graph import Neighbors, gather_rows

#: Number of scalar pair cues fed to the attention prior (match, deliverable, dist, inside).
PRIOR_CUES = 4
#: Cues added with ``ModelConfig.coverage_features`` (spare match, spare deliverable).
COVERAGE_CUES = 2
#: Cues added with ``ModelConfig.rank_features`` (``carrier_rank``: first, log1p(closer)).
RANK_CUES = 2
#: Cues added with ``ModelConfig.presence_features`` (nobody but i is at m).
PRESENCE_CUES = 1
#: Cues added with ``ModelConfig.claim_features`` (``claim_cues``: lead, outbid).
CLAIM_CUES = 2


def pair_at(
    dist: torch.Tensor, radius: torch.Tensor, active: torch.Tensor, view: torch.Tensor | None = None
) -> torch.Tensor:
    """``at_im`` ``[B, N, M]`` (bool), the env's rule (``lgtc.env.delivery.at_consumer``), which
    agent i evaluates from its own position: from ``|p_i - d_m| [B, N, M]``, ``R [B, M]`` and
    ``active [B, N]``; with ``view [B, N, k]``, ``dist`` and the result are ``[B, N, k]``."""
    return at_consumer(dist, radius if view is None else viewer(view)(radius), active)


def others_present(
    present: torch.Tensor, at: torch.Tensor, view: torch.Tensor | None = None
) -> torch.Tensor:
    """``n_m - at_im`` ``[B, N, M (or k)]``: the active agents at consumer m other than i, from
    the count ``present [B, M]`` (``Obs.consumer_present``) and ``pair_at``'s ``at``."""
    return viewer(view)(present) - at.to(present.dtype)


def neighbour_best_bid(
    bid: torch.Tensor,
    graph: torch.Tensor | Neighbors,
    view: torch.Tensor | None = None,
    n_consumers: int | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """The best bid that agent i hears from its neighbours for each consumer: ``(best, heard)``,
    ``[B, N, M (or k)]`` each, from the agents' bids ``bid [B, N, M]`` (or ``[B, N, k]`` on
    their consumer views ``view``: each agent sends the bids of its view, on the global
    consumer indices; ``n_consumers`` M is then needed) and the masked support (dense ``S [B, N, N]``, neighbours ``S_ij > 0``,
    or its ``Neighbors``). ``heard`` is False where no neighbour sent a bid for m; ``best`` is
    then 0 (one message per neighbour, one hop; ``ModelConfig.claim_features``)."""
    if view is not None:  # the bids on the global indices, unsent off each sender's view
        if n_consumers is None:
            raise ValueError("neighbour_best_bid with a consumer view needs n_consumers")
        M = n_consumers
        sent = torch.zeros(*bid.shape[:-1], M, dtype=torch.bool, device=bid.device)
        sent = sent.scatter(-1, view, True)
        bid = bid.new_zeros(*bid.shape[:-1], M).scatter(-1, view, bid)
    else:
        sent = torch.ones_like(bid, dtype=torch.bool)
    if isinstance(graph, Neighbors):
        nb = gather_rows(bid, graph.idx)  # [B, N, k, M]: neighbour c's bids
        ok = gather_rows(sent.to(bid.dtype), graph.idx) > 0
        ok = ok & (graph.mask & (graph.w > 0)).unsqueeze(-1)
    else:
        nb = bid.unsqueeze(1).expand(-1, bid.shape[1], -1, -1)  # [B, i, j, M] j's bids
        ok = sent.unsqueeze(1) & (graph > 0).unsqueeze(-1)
    heard = ok.any(2)  # [B, N, M]
    low = torch.finfo(bid.dtype).min
    best = nb.masked_fill(~ok, low).amax(2)
    best = torch.where(heard, best, torch.zeros_like(best))
    if view is not None:  # back on each receiver's view
        best, heard = best.gather(-1, view), heard.gather(-1, view)
    return best, heard


def claim_cues(bid: torch.Tensor, best: torch.Tensor, heard: torch.Tensor) -> torch.Tensor:
    """``[lead_im, outbid_im]`` ``[B, N, M, 2]``: ``lead = tanh(bid_im - best_im)`` (1 where no
    neighbour bids for m) and ``outbid = 1`` where a neighbour's bid for m beats i's (a
    one-round auction on learned bids; ``neighbour_best_bid``)."""
    lead = torch.where(heard, torch.tanh(bid - best), torch.ones_like(bid))
    outbid = (heard & (best > bid)).to(bid.dtype)
    return torch.stack([lead, outbid], dim=-1)


def carrier_rank(
    agent_pos: torch.Tensor,
    agent_supply: torch.Tensor,
    consumer_pos: torch.Tensor,
    consumer_demand: torch.Tensor,
    S: torch.Tensor,
) -> torch.Tensor:
    """Where agent i stands among its neighbours as a carrier for consumer m, ``[B, N, M, 2]``:
    ``closer_im`` = the number of i's neighbours ``j`` (``S_ij > 0``: one message each, their
    position and supply) that carry a kind m still wants and are closer to m than i, as
    ``[first_im, log1p(closer_im)]`` with ``first_im = 1`` where i itself carries a wanted
    kind and no neighbour is closer (a one-round auction: the nearest carrier goes).

    ``agent_pos [B,N,n], agent_supply [B,N,K], consumer_pos [B,M,n], consumer_demand [B,M,K]``
    (outstanding), ``S [B, N, N]`` (masked support). O(B N^2 M): for the paper's sizes."""
    dist = torch.cdist(agent_pos, consumer_pos)  # [B, N, M]
    wants = (torch.minimum(agent_supply.unsqueeze(2), consumer_demand.unsqueeze(1)) > 0).any(-1)
    closer = dist.unsqueeze(1) < dist.unsqueeze(2)  # [B, i, j, M]: d_jm < d_im
    count = (closer & wants.unsqueeze(1) & (S != 0).unsqueeze(-1)).sum(2)  # [B, N, M]
    count = count.to(agent_pos.dtype)
    first = (wants & (count == 0)).to(agent_pos.dtype)
    return torch.stack([first, torch.log1p(count)], dim=-1)


class PairEncoder(nn.Module):
    """``P_im`` (see the module docstring): ``[B, N, M, G]`` plus the prior cues ``[B, N, M, 4]``.

    ``P_im = W_2 relu(W_1 [ctx_im, de_m, so_i, min(so_i, de_m), mode] + b_1) + b_2``: the kinds
    are laid out by index (kind l is the same resource in every episode; the kind vectors have
    K entries, so the weights are tied to the task's K, as the paper's kind embeddings are).
    The first layer is evaluated as an agent part, a consumer part and a pair part (only the
    pair part is computed per (i, m)).

    With ``coverage`` (``ModelConfig.coverage_features``) the consumer part also reads
    ``de0_m`` and the persistent supply ``sp_m`` present at m, and the pair part the *spare*
    delivery ``spare_im = min(so_i, (de0_m - (sp_m - at_im so_i))^+)`` on persistent kinds:
    what i delivers at m beyond the others at m (0 where i is redundant, ``min(so_i, de0_m)``
    at an empty consumer), whereas ``min(so_i, de_m)`` is 0 at a consumer that i itself
    covers. Two cues follow it (``COVERAGE_CUES``: ``spare > 0`` on some kind, its sum).

    With ``presence`` (``ModelConfig.presence_features``) the pair part also reads
    ``log1p(o_im)``, ``o_im = n_m - at_im`` the agents at m other than i (``others_present``),
    and one cue follows it: ``o_im = 0``, nobody else holds m.

    Args:
        dim: n, space dimension.
        n_kinds: K.
        hidden: width H of the first layer.
        out_dim: G.
        coverage: read the consumers' coverage (above).
    """

    def __init__(
        self,
        dim: int,
        n_kinds: int,
        hidden: int,
        out_dim: int,
        coverage: bool = False,
        rank: bool = False,
        presence: bool = False,
    ) -> None:
        super().__init__()
        K, c = n_kinds, int(coverage)
        self.coverage, self.rank, self.presence = coverage, rank, presence
        extra = (RANK_CUES if rank else 0) + int(presence)
        # [ctx, q, spare, rank, log1p(others)]
        self.pair_in = nn.Linear(dim + 3 + K * (1 + c) + extra, hidden)
        self.agent_in = nn.Linear(K, hidden, bias=False)  # so_i
        self.consumer_in = nn.Linear(2 * K * (1 + c), hidden, bias=False)  # [de, mode, de0, sp]
        self.out = nn.Linear(hidden, out_dim)

    def forward(
        self,
        agent_pos: torch.Tensor,
        agent_supply: torch.Tensor,
        consumer_pos: torch.Tensor,
        consumer_radius: torch.Tensor,
        consumer_demand: torch.Tensor,
        kind_mode: torch.Tensor,
        coverage: tuple[torch.Tensor, torch.Tensor, torch.Tensor] | None = None,
        view: torch.Tensor | None = None,
        rank: torch.Tensor | None = None,
        presence: tuple[torch.Tensor, torch.Tensor] | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """``[B,N,n], [B,N,K], [B,M,n], [B,M], [B,M,K], [K]`` and, with ``coverage``,
        ``(de0 [B,M,K], sp [B,M,K], active [B,N])`` -> ``(P [B, N, M, G],
        rel [B, N, M, n] = d_m - p_i, cues [B, N, M, PRIOR_CUES (+ COVERAGE_CUES + RANK_CUES)])``.

        ``view [B, N, k]`` (``ModelConfig.consumer_topk``): the pairs of agent i and the
        consumers ``view[b, i]`` only, so every output has ``k`` in place of ``M`` (the
        consumer part of the first layer is still evaluated once per consumer). ``rank``:
        ``carrier_rank`` on the same pairs, ``[B, N, M or k, 2]`` (``rank_features``).
        ``presence``: ``(n [B, M], active [B, N])`` (``presence_features``)."""
        per = viewer(view)  # [B, M, ...] -> [B, 1, M, ...] or [B, N, k, ...]
        rel = per(consumer_pos) - agent_pos.unsqueeze(2)  # [B, N, M, n]
        dist = torch.linalg.vector_norm(rel, dim=-1, keepdim=True)  # [B, N, M, 1]
        R = per(consumer_radius).unsqueeze(-1).expand_as(dist)  # [B, N, M, 1]
        q = torch.minimum(agent_supply.unsqueeze(2), per(consumer_demand))  # [B,N,M,K]
        mode = kind_mode.to(consumer_demand.dtype).expand_as(consumer_demand)  # [B, M, K]
        pair, cons = [rel, dist, dist - R, R, q], [consumer_demand, mode]
        at = None  # [B, N, M or k] pair_at, once for the coverage and the presence features
        if self.coverage:
            if coverage is None:
                raise ValueError(
                    "coverage_features=True needs the consumers' coverage in the observation "
                    "(EnvConfig.observe_coverage=True)"
                )
            demand0, present, active = coverage
            at = pair_at(dist.squeeze(-1), consumer_radius, active, view)
            spare = spare_delivery(agent_supply, dist.squeeze(-1), consumer_radius, active,
                                   demand0, present, mode[:, :1], view, at)  # fmt: skip
            pair, cons = [*pair, spare], [*cons, demand0, present]
        if self.rank:
            if rank is None:
                raise ValueError(
                    "rank_features=True needs the neighbours' carrier rank (carrier_rank); "
                    "the per-agent deploy runtime does not compute it"
                )
            pair = [*pair, rank]
        others = None
        if self.presence:
            if presence is None:
                raise ValueError(
                    "presence_features=True needs the consumers' presence count in the "
                    "observation (EnvConfig.observe_presence=True)"
                )
            if at is None:
                at = pair_at(dist.squeeze(-1), consumer_radius, presence[1], view)
            others = others_present(presence[0], at, view).unsqueeze(-1)
            pair = [*pair, torch.log1p(others.clamp_min(0.0))]
        h = self.pair_in(torch.cat(pair, dim=-1))  # [B, N, M, H]
        h = h + self.agent_in(agent_supply).unsqueeze(2)
        h = h + per(self.consumer_in(torch.cat(cons, -1)))
        P = self.out(torch.relu(h))  # [B, N, M, G]
        match = (q > 0).any(-1, keepdim=True).to(P.dtype)  # i carries a kind m still wants
        cues = [match, q.sum(-1, keepdim=True), dist, (dist <= R).to(P.dtype)]
        if self.coverage:
            cues += [(spare > 0).any(-1, keepdim=True).to(P.dtype), spare.sum(-1, keepdim=True)]
        if self.rank:
            cues.append(rank)
        if others is not None:
            cues.append((others <= 0).to(P.dtype))
        return P, rel, torch.cat(cues, -1)


def _broadcast(t: torch.Tensor) -> torch.Tensor:
    """A consumer tensor ``[B, M, ...]`` as seen by every agent: ``[B, 1, M, ...]``."""
    return t.unsqueeze(1)


def viewer(view: torch.Tensor | None) -> Callable[[torch.Tensor], torch.Tensor]:
    """How the agents see a consumer tensor ``[B, M, ...]``: all of it (``view`` None,
    ``[B, 1, M, ...]``) or on their views ``[B, N, k]`` (``[B, N, k, ...]``)."""
    return _broadcast if view is None else partial(gather_consumers, view=view)


def gather_consumers(t: torch.Tensor, view: torch.Tensor) -> torch.Tensor:
    """A consumer tensor ``t [B, M, ...]`` on each agent's view ``view [B, N, k]`` (consumer
    indices) -> ``[B, N, k, ...]``: entry ``(b, i, c)`` is ``t[b, view[b, i, c]]``."""
    B, M = t.shape[:2]
    flat = gather_rows(t.reshape(B, M, -1), view)  # [B, N, k, prod(...)]
    return flat.reshape(*view.shape, *t.shape[2:])


def nearest_consumers(agent_pos: torch.Tensor, consumer_pos: torch.Tensor, k: int) -> torch.Tensor:
    """Each agent's consumer view: the indices ``[B, N, min(k, M)]`` of its ``k`` nearest
    consumers by ``|d_m - p_i|``, nearest first (``ModelConfig.consumer_topk``). What agent i
    computes it from is its own position and the consumers' (which it observes).

    By ``topk`` of the squared distances ``[B, N, M]``. On the CPU (contiguous float32 /
    float64, 2 or 3 coordinates) by the kernel ``_kernels.nearest_view`` where
    ``_view_is_topk`` found it to reproduce this rule: the same indices, bit for bit; on the
    rows where ties could order the view, ``topk`` itself, on the kernel's distances (issue
    22). Indices only: no gradient flows through them, so the kernel serves training too."""
    M = consumer_pos.shape[-2]
    if _nearest_kernel_applies(agent_pos, consumer_pos, k) and _view_is_topk(agent_pos.dtype):
        return _nearest_kernel(agent_pos.detach(), consumer_pos.detach(), min(k, M))[0]
    return _nearest_topk(agent_pos, consumer_pos, k)


def _nearest_topk(agent_pos: torch.Tensor, consumer_pos: torch.Tensor, k: int) -> torch.Tensor:
    """``nearest_consumers`` as torch computes it: ``topk`` of the squared distances."""
    d2 = (consumer_pos.unsqueeze(1) - agent_pos.unsqueeze(2)).square().sum(-1)  # [B, N, M]
    return d2.topk(min(k, d2.shape[-1]), dim=-1, largest=False, sorted=True).indices


def _nearest_kernel(
    agent_pos: torch.Tensor, consumer_pos: torch.Tensor, k: int
) -> tuple[torch.Tensor, torch.Tensor]:
    """``(nearest_consumers [B, N, k], the squared distances [B, N, M])`` (``1 <= k <= M``)
    by ``_kernels.nearest_view``: its indices where they are the only answer, ``topk`` of its
    distances on the rows it flags (torch's ``topk`` takes each row on its own: the indices
    of the whole call)."""
    from lgtc.models._kernels import nearest_view  # numba: loaded on first use

    B, N, _ = agent_pos.shape
    d2 = torch.empty((B, N, consumer_pos.shape[1]), dtype=agent_pos.dtype)
    idx = torch.empty((B, N, k), dtype=torch.long)
    tied = torch.empty((B, N), dtype=torch.bool)
    nearest_view(agent_pos.numpy(), consumer_pos.numpy(), k, d2.numpy(), idx.numpy(), tied.numpy())
    if bool(tied.any()):
        rows = tied.nonzero(as_tuple=True)
        idx[rows] = d2[rows].topk(k, dim=-1, largest=False, sorted=True).indices
    return idx, d2


def _nearest_kernel_applies(agent_pos: torch.Tensor, consumer_pos: torch.Tensor, k: int) -> bool:
    """Whether ``nearest_consumers`` may take ``_nearest_kernel``: CPU, one float dtype,
    contiguous ``[B, N, n]`` and ``[B, M, n]`` with ``n`` 2 or 3 (the sums ``_view_is_topk``
    checks), ``M >= 1`` and ``k >= 1`` (else torch's empty view or error); not while torch
    traces or compiles the call (an ONNX export: the graph must hold torch's ops)."""
    return (
        not (torch.jit.is_tracing() or torch.compiler.is_compiling())
        and agent_pos.device.type == "cpu"
        and consumer_pos.device.type == "cpu"
        and agent_pos.dtype == consumer_pos.dtype
        and agent_pos.dtype in (torch.float32, torch.float64)
        and agent_pos.dim() == 3
        and consumer_pos.dim() == 3
        and agent_pos.shape[0] == consumer_pos.shape[0]
        and agent_pos.shape[2] == consumer_pos.shape[2]
        and agent_pos.shape[2] in (2, 3)
        and consumer_pos.shape[1] >= 1
        and agent_pos.shape[0] * agent_pos.shape[1] > 0
        and k >= 1
        and agent_pos.is_contiguous()
        and consumer_pos.is_contiguous()
    )


@functools.cache
def _view_is_topk(dtype: torch.dtype) -> bool:
    """Whether ``_nearest_kernel`` gives ``_nearest_topk``'s indices (and its distances torch's
    squared distances) bit for bit on a fixed tie-heavy probe in 2 and 3 dimensions: uniform,
    lattice (many equal distances) and repeated points, at ``k * 64 <= M`` and above (the two
    sorts of torch's ``topk``). Elsewhere ``topk`` is kept."""
    g = torch.Generator().manual_seed(22)
    for n in (2, 3):
        p = torch.rand(3, 150, n, generator=g, dtype=dtype) * 2 - 1
        c = torch.rand(3, 130, n, generator=g, dtype=dtype) * 2 - 1
        p[1], c[1] = (p[1] / 0.1).round() * 0.1, (c[1] / 0.1).round() * 0.1
        p[2], c[2] = p[2, torch.randint(0, 20, (150,), generator=g)], c[2, :13].repeat(10, 1)
        want = (c.unsqueeze(1) - p.unsqueeze(2)).square().sum(-1)
        bits = torch.int32 if dtype == torch.float32 else torch.int64
        for k in (1, 2, 8, 130):
            idx, d2 = _nearest_kernel(p, c, k)
            if not torch.equal(idx, _nearest_topk(p, c, k)):
                return False
            if not torch.equal(d2.view(bits), want.view(bits)):  # the distances, bit for bit
                return False
    return True


def scatter_consumers(x: torch.Tensor, view: torch.Tensor | None, M: int) -> torch.Tensor:
    """Values on each agent's view ``x [..., N, k]`` back to the global consumer indices,
    ``[..., N, M]`` (0 outside the view); ``x`` itself where ``view`` is None (the full
    network). Differentiable in ``x``."""
    if view is None:
        return x
    return x.new_zeros(*x.shape[:-1], M).scatter(-1, view, x)


def spare_delivery(
    supply: torch.Tensor,
    dist: torch.Tensor,
    radius: torch.Tensor,
    active: torch.Tensor,
    demand0: torch.Tensor,
    present: torch.Tensor,
    pers: torch.Tensor,
    view: torch.Tensor | None = None,
    at: torch.Tensor | None = None,
) -> torch.Tensor:
    """``spare_im = min(so_i, (de0_m - (sp_m - at_im so_i))^+)`` on persistent kinds (0 on the
    others), ``[B, N, M, K]``, from ``so [B,N,K]``, ``|p_i - d_m| [B,N,M]``, ``R [B,M]``,
    ``active [B,N]``, ``de0, sp [B,M,K]`` and ``pers [B|1, 1, K]`` (1 on persistent kinds).
    ``at_im`` is the env's rule (``lgtc.env.delivery.at_consumer``), which agent i evaluates
    from its own position and the consumers' areas. With ``view [B, N, k]`` (the agents'
    consumer views) ``dist`` is ``[B, N, k]`` and so is the result's third dim. ``at``:
    ``pair_at(dist, radius, active, view)`` if the caller has it."""
    per = viewer(view)
    at = pair_at(dist, radius, active, view) if at is None else at
    at = at.unsqueeze(-1).to(supply.dtype)  # [B, N, M, 1]
    so = (supply * pers).unsqueeze(2)  # [B, N, 1, K]
    others = per(present) - at * so  # [B, N, M, K] supply at m without i's
    need = (per(demand0 * pers) - others).clamp_min(0.0)
    return torch.minimum(so, need)


class FlatAgentEncoder(nn.Module):
    """``Psi_i = W_2 relu(W_1 [p_i, so_i] + b_1) + b_2``, ``[B, N, G]``: the relative encoder's
    agent features, kinds laid out by index as in ``PairEncoder`` (a quarter of the cost of
    the DeepSets ``AgentEncoder``, which builds a ``[B, N, K, H]`` tensor)."""

    def __init__(self, dim: int, n_kinds: int, hidden: int, out_dim: int) -> None:
        super().__init__()
        self.inp = nn.Linear(dim + n_kinds, hidden)
        self.out = nn.Linear(hidden, out_dim)

    def forward(self, agent_pos: torch.Tensor, agent_supply: torch.Tensor) -> torch.Tensor:
        return self.out(torch.relu(self.inp(torch.cat([agent_pos, agent_supply], -1))))


class NeighborEncoder(nn.Module):
    """What agent i gathers from its neighbours' positions (one message each, one hop).

    With ``r_ij = p_j - p_i`` over the neighbours ``j`` (``S_ij > 0``) and learned length
    scales ``sigma_s`` (one per entry of ``scales``, their initial values), kernel weights
    ``w_ijs = exp(-|r_ij|^2 / sigma_s^2)`` give, per scale, a crowding vector
    ``sum_j w_ijs r_ij / sigma_s`` and a density ``sum_j w_ijs``; plus the nearest
    neighbour's offset ``r_i*``, its distance and whether i has a neighbour (zeros if not).
    ``[B, N, N]`` work per scale only: no per-pair network.

    Args:
        dim: n.
        scales: initial length scales (> 0).
    """

    def __init__(self, dim: int, scales: tuple[float, ...]) -> None:
        super().__init__()
        self.log_scale = nn.Parameter(torch.tensor(scales, dtype=torch.float32).log())
        self.dim = dim

    def out_features(self) -> int:
        return len(self.log_scale) * (self.dim + 1) + self.dim + 2

    def forward(self, pos: torch.Tensor, S: torch.Tensor | Neighbors) -> torch.Tensor:
        """``pos [B, N, n], S [B, N, N]`` (masked support, or its ``Neighbors``: the same
        features from ``[B, N, k]`` lists) -> ``[B, N, out_features]``."""
        B, N, n = pos.shape
        if isinstance(S, Neighbors):  # column c of row i is neighbour S.idx[b, i, c]
            rel = gather_rows(pos, S.idx) - pos.unsqueeze(2)  # [B, N, k, n]
            nbr = S.mask & (S.w > 0)
        else:
            rel = pos.unsqueeze(1) - pos.unsqueeze(2)  # [B, N, N, n]: r_ij = p_j - p_i
            nbr = S > 0  # [B, N, N] j is i's neighbour (one hop)
        d2 = rel.pow(2).sum(-1)  # [B, N, N] (or [B, N, k])
        sigma = self.log_scale.exp().to(pos.dtype)  # [s]
        w = torch.exp(-d2.unsqueeze(-1) / sigma**2) * nbr.unsqueeze(-1)  # [B, N, N, s]
        push = torch.matmul(w.transpose(-1, -2), rel) / sigma.unsqueeze(-1)  # [B, N, s, n]
        far = d2.masked_fill(~nbr, float("inf"))
        j = far.argmin(dim=-1, keepdim=True)  # [B, N, 1]
        has = nbr.any(dim=-1, keepdim=True)  # [B, N, 1]
        r_nn = torch.gather(rel, 2, j.unsqueeze(-1).expand(-1, -1, 1, n)).squeeze(2) * has
        d_nn = torch.gather(d2, 2, j).sqrt() * has
        feats = [push.reshape(B, N, -1), w.sum(2), r_nn, d_nn, has.to(pos.dtype)]
        return torch.cat(feats, dim=-1)
