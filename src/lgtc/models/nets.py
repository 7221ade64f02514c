"""LGTCNet: encoders + LGTC cell (or the consensus-free IPPO baseline) + final MLP + a head.

Paper §III.B (docs/semantics.md §5): policy and value are two networks of this architecture
with separate parameters, ``LGTCNet(cfg, "policy")`` and ``LGTCNet(cfg, "value")``
(``"vector_value"`` for MOMAPPO). Parameters are shared across agents; agent i's output
depends only on its own observation (own p, so; the consumers' d, de, R; the kind modes), its
state, and what neighbours send through S. ``cfg.encoder`` picks the paper's encoders
(``encoders``) or the agent-relative one (``relative``: pair features that key the attention,
a learned attention prior, neighbour kernels on the positions the neighbours send).
Per environment step the 'lgtc' variant makes U exchanges (``cfg.unfolds``; the
first also carries the Psi filter's and the positions' messages), so agent i's outputs depend on agents
(observations and previous states) at most U hops away; 'ippo' makes one exchange (the Psi
filter), 1 hop. Over k steps the radius grows to k U hops (``cfg.hops_per_step``).

Disabled agents (``obs.active`` False): rows and columns of S are zeroed (``mask_support``;
S is not renormalized: the environment's S is already ``D^-1 A`` of the active graph), so they
neither send nor receive; their state is set to 0 after each step, their policy mean and
values are 0 (their log-std is left as is: the trainer masks their log-probs).

State handling is explicit: ``forward(obs, x) -> (out, x_next, aux)``; ``x`` is ``[B, N, F]``
(``[B, N, 0]`` for 'ippo'), starts at ``initial_state`` (zeros, in [-1, 1]) and is reset per
env with ``reset_state`` (or ``forward_sequence``'s ``reset``). ``forward_sequence`` replays
stored sequences (encoders and the MLP batched over time, only the cell sequential). For
rollouts and deployment (no gradient, fixed weights) call inside ``with net.frozen():``: the
parameter-derived tensors are then computed once instead of per call (same outputs).
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from contextlib import ExitStack, contextmanager
from typing import NamedTuple

import torch
import torch.nn.functional as F_
from torch import nn

from lgtc.env.graph import dense_support
from lgtc.env.obs import Obs
from lgtc.models.config import ModelConfig
from lgtc.models.encoders import AgentEncoder, ConsumerEncoder
from lgtc.models.graph import (
    GraphFilter,
    Neighbors,
    mask_support,
    obs_support_view,
    out_degree_weight,
    support_view,
)
from lgtc.models.lgtc_cell import LGTCCell, attention_logits
from lgtc.models.regularizer import contraction_penalty, contraction_rate
from lgtc.models.relative import (
    CLAIM_CUES,
    COVERAGE_CUES,
    PRESENCE_CUES,
    PRIOR_CUES,
    RANK_CUES,
    FlatAgentEncoder,
    NeighborEncoder,
    PairEncoder,
    carrier_rank,
    claim_cues,
    gather_consumers,
    nearest_consumers,
    neighbour_best_bid,
    scatter_consumers,
)

HEADS = ("policy", "value", "vector_value", "soft_q")
_ACT = {"tanh": torch.tanh, "relu": torch.relu, "elu": F_.elu, "silu": F_.silu}


class PolicyOutput(NamedTuple):
    """Diagonal Gaussian over raw velocity samples ``z``, and the two ways of turning ``z``
    into an action (the one place where the squash is written):

    - PPO family: ``u = clip_velocity(z)``; the PPO ratio uses ``log_prob(z)``.
    - SAC actors (``squash``): ``y = v_max tanh(z)`` per dimension into the box, then
      ``u = clip_velocity(y)``; ``squashed_log_prob(z)`` is ``log pi(y)`` by the change of
      variables ``log pi(y) = sum_d [log N(z_d) - log v_max - log(1 - tanh(z_d)^2)]`` with
      ``log(1 - tanh(z)^2) = 2 (log 2 - z - softplus(-2 z))`` (stable for large ``|z|``). The
      radial clip that follows is not invertible, so ``log pi(y)`` of the pre-clip action is
      the entropy estimate [choice].
    """

    mean: torch.Tensor
    """[B, N, n]."""
    log_std: torch.Tensor
    """[B, N, n] (broadcast of the learned vector in 'param' mode)."""

    @property
    def std(self) -> torch.Tensor:
        return self.log_std.exp()

    def distribution(self) -> torch.distributions.Normal:
        return torch.distributions.Normal(self.mean, self.std)

    def log_prob(self, z: torch.Tensor) -> torch.Tensor:
        """``[B, N, n] -> [B, N]``, summed over action dims."""
        return self.distribution().log_prob(z).sum(dim=-1)

    def entropy(self) -> torch.Tensor:
        """``[B, N]``."""
        return self.distribution().entropy().sum(dim=-1)

    def sample(self, noise: torch.Tensor) -> torch.Tensor:
        """The reparameterized raw sample ``z = mean + std noise``."""
        return self.mean + self.std * noise

    def action(
        self, v_max: float, squash: bool = False, noise: torch.Tensor | None = None
    ) -> torch.Tensor:
        """The velocity sent to the environment: of the mean (``noise=None``, deterministic)
        or of ``sample(noise)``, squashed by ``v_max tanh`` first if ``squash``."""
        z = self.mean if noise is None else self.sample(noise)
        return clip_velocity(v_max * torch.tanh(z) if squash else z, v_max)

    def squashed_log_prob(self, z: torch.Tensor, v_max: float) -> torch.Tensor:
        """``log pi(v_max tanh z)``, ``[B, N, n] -> [B, N]`` (see the class docstring)."""
        logp = self.log_prob(z)
        log_dtanh = 2.0 * (math.log(2.0) - z - F_.softplus(-2.0 * z))
        return logp - (log_dtanh + math.log(v_max)).sum(-1)

    def squashed_sample(
        self, noise: torch.Tensor, v_max: float
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Reparameterized SAC action and its log-probability: ``(clip_velocity(v_max tanh z)
        [B, N, n], log pi(v_max tanh z) [B, N])`` with ``z = sample(noise)``."""
        z = self.sample(noise)
        logp = self.squashed_log_prob(z, v_max)  # before the action: autograd sums in this order
        return clip_velocity(v_max * torch.tanh(z), v_max), logp


class Aux(NamedTuple):
    """Diagnostics of one step: what the agents attended to and the quantities of Pi."""

    xi: torch.Tensor
    """[B, N, M] attention Xi (last unfold); with ``ModelConfig.consumer_topk`` a
    distribution on agent i's k consumers, 0 on the others."""
    selected: torch.Tensor
    """[B, N] long, argmax_m Xi_i (the consumer driving agent i's gate; a global index)."""
    f: torch.Tensor | None
    """[B, N, F] gate of the last unfold ('lgtc'), None for 'ippo'."""
    S: torch.Tensor | Neighbors
    """[B, N, N] the support in use (disabled agents masked out), or its neighbour lists where
    the network took the observation's (``Obs.neighbors``) without forming the matrix."""
    active: torch.Tensor
    """[B, N] bool."""

    @property
    def degree(self) -> torch.Tensor:
        """[B, N] d_i = sum_j |S_ij| (enters the contraction rate; of the lists' matrix where
        ``S`` holds lists: the same sum)."""
        if isinstance(self.S, Neighbors):
            return out_degree_weight(dense_support(self.S))
        return out_degree_weight(self.S)


class Encoded(NamedTuple):
    phi: torch.Tensor  # [B, M, G]
    delta: torch.Tensor  # [B, N, G]
    S: torch.Tensor | None  # [B, N, N] masked (None: from the observation's lists, graph)
    act: torch.Tensor  # [B, N, 1] float
    active: torch.Tensor  # [B, N] bool
    pos: torch.Tensor  # [B, N, n]
    pair: torch.Tensor | None = None  # [B, N, M, G] relative pair features P_im
    rel: torch.Tensor | None = None  # [B, N, M, n] d_m - p_i
    bias: torch.Tensor | None = None  # [B, N, M] attention prior
    nbr: torch.Tensor | None = None  # [B, N, Gn] neighbour features
    view: torch.Tensor | None = None  # [B, N, k] consumer view (consumer_topk): pair, rel,
    # bias then hold k in place of M
    graph: torch.Tensor | Neighbors | None = None  # S or its neighbour lists (graph_view)

    @property
    def support(self) -> torch.Tensor | Neighbors:
        """``S``, or the neighbour lists where it was not formed (``Aux.S``)."""
        assert self.S is not None or isinstance(self.graph, Neighbors)
        return self.S if self.S is not None else self.graph

    def time_slice(self, T: int, B: int, t: int) -> Encoded:
        """Step ``t`` of a flattened ``[T*B, ...]`` encoding (the cell's per-step inputs)."""

        def at(v: torch.Tensor) -> torch.Tensor:
            return v.view(T, B, *v.shape[1:])[t]

        return Encoded(*(
            None if v is None else Neighbors(*map(at, v)) if isinstance(v, Neighbors) else at(v)
            for v in self
        ))  # fmt: skip


def clip_velocity(z: torch.Tensor, v_max: float) -> torch.Tensor:
    """Radial clip of raw samples to the speed limit: ``u = z min(1, v' / |z|_2)``.

    ``v' = v_max (1 - 8 eps)`` (eps of the dtype) so that ``|u|_2 <= v_max`` survives rounding
    (the environment raises in strict mode). Direction is kept; ``z`` inside the ball is
    returned unchanged (up to the factor 1). ``[..., n] -> [..., n]``.
    """
    vm = v_max * (1.0 - 8.0 * torch.finfo(z.dtype).eps)
    norm = torch.linalg.vector_norm(z, dim=-1, keepdim=True)
    out = z / torch.clamp(norm / vm, min=1.0)
    big = ~torch.isfinite(norm)  # |z|_2 overflowed (z ~ 1e20 in float32): scale z first
    if big.any():
        unit = z / z.abs().amax(dim=-1, keepdim=True)
        out = torch.where(
            big, unit * (vm / torch.linalg.vector_norm(unit, dim=-1, keepdim=True)), out
        )
    return out


class LGTCNet(nn.Module):
    """Policy, value or vector-value network (paper §III.B, Eq. 4-6; docs/semantics.md §5).

    Args:
        cfg: architecture.
        head: 'policy' (PolicyOutput), 'value' (``[B, N]``), 'vector_value' (``[B, N, M]``,
            one value per consumer, any M: an MLP on the pair (trunk_i, Phi_m)) or 'soft_q'
            (``[B, N]``, the action appended to ``y``: the SAC critic,
            ``lgtc.models.critics.SoftQNet``; consensus-free variant only).
    """

    def __init__(self, cfg: ModelConfig, head: str = "policy") -> None:
        super().__init__()
        if head not in HEADS:
            raise ValueError(f"head={head!r} is invalid: accepted values are {HEADS}")
        if head == "soft_q" and cfg.has_state:
            raise ValueError("head='soft_q' is consensus-free: it needs variant='ippo'")
        self.cfg, self.head = cfg, head
        #: how the encoders evaluate neighbour products: 'auto', 'dense' or 'sparse'
        #: (``models.graph.graph_view``; the same results, a choice of speed, not in the config)
        self.graph_mode = "auto"
        G, H = cfg.feat_dim, cfg.encoder_hidden
        self.consumer_enc = ConsumerEncoder(cfg.dim, cfg.n_kinds, H, G)
        self.agent_enc: nn.Module = (
            FlatAgentEncoder(cfg.dim, cfg.n_kinds, H, G)
            if cfg.relative
            else AgentEncoder(cfg.dim, cfg.n_kinds, H, G)
        )
        self.psi_filter = GraphFilter(G, G)  # sum_k S^k Psi B_k + b_u
        if cfg.relative:
            self.pair_enc = PairEncoder(
                cfg.dim, cfg.n_kinds, H, G, cfg.coverage_features, cfg.rank_features,
                cfg.presence_features,
            )  # fmt: skip
            cues = PRIOR_CUES + (COVERAGE_CUES if cfg.coverage_features else 0)
            cues += RANK_CUES if cfg.rank_features else 0
            cues += PRESENCE_CUES if cfg.presence_features else 0
            self.bid = self.claim_in = None
            if cfg.claim_features:  # the claim round: bids from [P_im, max_m' P_im', cues_im]
                self.bid = nn.Linear(2 * G + cues, 1, bias=False)
                nn.init.zeros_(self.bid.weight)  # learned from zero, as the prior
                self.claim_in = nn.Linear(CLAIM_CUES, G, bias=False)
                cues += CLAIM_CUES
            self.prior = nn.Linear(cues, 1, bias=False) if cfg.attention_prior else None
            if self.prior is not None:
                nn.init.zeros_(self.prior.weight)  # learned from zero: no rule hand-coded
            scales = cfg.neighbor_scales
            self.nbr_enc = NeighborEncoder(cfg.dim, scales) if scales else None
        if cfg.has_state:
            self.cell: LGTCCell | None = LGTCCell(
                G,
                cfg.state_dim,
                cfg.ode_step,
                cfg.unfolds,
                cfg.leak_dominates_coupling,
                cfg.gate,
            )
        else:
            self.cell = None
            self.b_x = nn.Parameter(torch.zeros(G))
        self._act = _ACT[cfg.activation]
        gain = nn.init.calculate_gain("relu" if cfg.activation != "tanh" else "tanh")
        self.trunk = nn.ModuleList()
        width = cfg.output_dim + (cfg.dim if head == "soft_q" else 0)  # soft_q: y and a / v_max
        for h in cfg.hidden:
            lin = nn.Linear(width, h)
            if head != "soft_q":  # [choice] the SAC critic keeps torch's default init
                nn.init.orthogonal_(lin.weight, gain)
                nn.init.zeros_(lin.bias)
            self.trunk.append(lin)
            width = h
        if head == "policy":
            self.mean = nn.Linear(width, cfg.dim)
            nn.init.orthogonal_(self.mean.weight, 0.01)
            nn.init.zeros_(self.mean.bias)
            if cfg.log_std_mode == "param":
                self.log_std = nn.Parameter(torch.full((cfg.dim,), cfg.log_std_init))
            else:
                self.log_std_head = nn.Linear(width, cfg.dim)
                nn.init.orthogonal_(self.log_std_head.weight, 0.01)
                nn.init.constant_(self.log_std_head.bias, cfg.log_std_init)
        elif head == "value":
            self.value = nn.Linear(width, 1)
            nn.init.orthogonal_(self.value.weight, 1.0)
            nn.init.zeros_(self.value.bias)
        elif head == "soft_q":
            self.out = nn.Linear(width, 1)
        else:
            hv = cfg.vector_value_hidden
            self.pair_agent = nn.Linear(width, hv)
            self.pair_consumer = nn.Linear(G, hv, bias=False)
            self.pair_out = nn.Linear(hv, 1)
            nn.init.orthogonal_(self.pair_out.weight, 1.0)
            nn.init.zeros_(self.pair_out.bias)

    # ----- state -----------------------------------------------------------------------------
    def initial_state(
        self,
        batch_size: int,
        n_agents: int,
        device: torch.device | str | None = None,
        dtype: torch.dtype | None = None,
    ) -> torch.Tensor:
        """``x(0) = 0``, ``[B, N, F]`` (``[B, N, 0]`` for 'ippo')."""
        ref = self.consumer_enc.kind_emb
        return torch.zeros(
            batch_size,
            n_agents,
            self.cfg.state_features,
            device=ref.device if device is None else device,
            dtype=ref.dtype if dtype is None else dtype,
        )

    @staticmethod
    def reset_state(x: torch.Tensor, envs: torch.Tensor | list[int] | slice) -> torch.Tensor:
        """A copy of ``x [B, N, F]`` with the state of the given envs zeroed (episode reset).

        ``envs``: bool mask ``[B]``, index tensor / list, or slice. Not in place (autograd).
        """
        mask = torch.zeros(x.shape[0], dtype=torch.bool, device=x.device)
        mask[envs] = True
        return x.masked_fill(mask.view(-1, 1, 1), 0.0)

    @contextmanager
    def frozen(self) -> Iterator[LGTCNet]:
        """Inference-only context (deployment, rollouts under no_grad): tensors derived from the
        parameters alone are computed once and reused until exit; parameters must not change
        inside. Outputs are identical to the plain call."""
        with ExitStack() as stack:
            stack.enter_context(self.consumer_enc.frozen())
            if isinstance(self.agent_enc, AgentEncoder):
                stack.enter_context(self.agent_enc.frozen())
            if self.cell is not None:
                stack.enter_context(self.cell.frozen())
            yield self

    # ----- the pieces ------------------------------------------------------------------------
    def encode(self, obs: Obs) -> Encoded:
        """Encoders and the Psi graph filter: ``Phi [B, M, G]``, ``Delta [B, N, G]``."""
        if obs.agent_supply.shape[-1] != self.cfg.n_kinds:
            raise ValueError(
                f"obs has K={obs.agent_supply.shape[-1]} kinds, "
                f"the model was built for n_kinds={self.cfg.n_kinds}"
            )
        active = obs.active
        a = active.to((obs.neighbors.w if obs.stored_S is None else obs.S).dtype)
        # the masked S (kept in full: Aux.S, Aux.degree, carrier_rank) and its dense or
        # neighbour-list form (models.graph; on the CPU by kernels, the same tensors); from
        # the observation's lists without S where they apply (S None: Aux.degree reads them)
        if self.cfg.rank_features:  # (carrier_rank reads the dense S)
            S, graph = support_view(obs.S, active, self.graph_mode)
        else:
            S, graph = obs_support_view(obs, self.graph_mode)
        mode = obs.kind_mode.to(a.dtype)  # once for both encoders
        phi = self.consumer_enc.encode(
            obs.consumer_pos, obs.consumer_radius, obs.consumer_demand, mode
        )
        if self.cfg.relative:
            psi = self.agent_enc(obs.agent_pos, obs.agent_supply)
        else:
            psi = self.agent_enc.encode(obs.agent_pos, obs.agent_supply, mode)
        pooled = phi.sum(1, keepdim=True) if self.cfg.consumer_pool == "sum" else phi.mean(1, True)
        delta = self.psi_filter(graph, psi) + pooled
        enc = Encoded(phi, delta, S, a.unsqueeze(-1), active, obs.agent_pos, graph=graph)
        if not self.cfg.relative:
            return enc
        cov = None
        if obs.consumer_demand0 is not None and obs.consumer_supply is not None:
            cov = (obs.consumer_demand0, obs.consumer_supply, active)
        k = self.cfg.consumer_topk
        view = None if k is None else nearest_consumers(obs.agent_pos, obs.consumer_pos, k)
        rank = None
        if self.cfg.rank_features:
            rank = carrier_rank(
                obs.agent_pos, obs.agent_supply, obs.consumer_pos, obs.consumer_demand, S
            )  # [B, N, M, 2]
            if view is not None:
                rank = torch.gather(rank, 2, view.unsqueeze(-1).expand(-1, -1, -1, rank.shape[-1]))
        pres = None if obs.consumer_present is None else (obs.consumer_present, active)
        pair, rel, cues = self.pair_enc(
            obs.agent_pos, obs.agent_supply, obs.consumer_pos, obs.consumer_radius,
            obs.consumer_demand, mode, cov, view=view, rank=rank, presence=pres,
        )  # fmt: skip
        if self.bid is not None:
            pair, cues = self._claim(pair, cues, graph, view, obs.consumer_pos.shape[1])
        bias = None if self.prior is None else self.prior(cues).squeeze(-1)  # [B, N, M]
        nbr = None if self.nbr_enc is None else self.nbr_enc(obs.agent_pos, graph)
        return enc._replace(pair=pair, rel=rel, bias=bias, nbr=nbr, view=view)

    def _claim(
        self,
        pair: torch.Tensor,
        cues: torch.Tensor,
        graph: torch.Tensor | Neighbors,
        view: torch.Tensor | None,
        M: int,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """The claim round (``ModelConfig.claim_features``): bids ``[B, N, M or k]`` sent to
        the neighbours; ``(P + W_c claim, [cues, claim])`` with the ``claim_cues``."""
        best_p = pair.amax(-2, keepdim=True).expand_as(pair)  # [B, N, M, G] i's best pair
        bid = self.bid(torch.cat([pair, best_p, cues], -1)).squeeze(-1)  # [B, N, M]
        best, heard = neighbour_best_bid(bid, graph, view, M)
        claim = claim_cues(bid, best, heard)  # [B, N, M, 2]
        return pair + self.claim_in(claim), torch.cat([cues, claim], -1)

    @staticmethod
    def consumer_space(enc: Encoded, xi: torch.Tensor) -> torch.Tensor:
        """Attention ``xi`` as ``[.., N, M]`` on the global consumer indices (it is already
        unless ``enc`` has a consumer view ``[.., N, k]``: then scattered, 0 off the view)."""
        return scatter_consumers(xi, enc.view, enc.phi.shape[1])

    def attended(self, enc: Encoded, xi: torch.Tensor) -> list[torch.Tensor]:
        """The relative encoder's attended features ``[Xi P, Xi (d - p), Nb]`` (``xi [B, N, M]``)."""
        w = xi.unsqueeze(-1)  # [B, N, M, 1]
        out = [(w * enc.pair).sum(-2), (w * enc.rel).sum(-2)]
        return out if enc.nbr is None else [*out, enc.nbr]

    def _ippo_attention(self, enc: Encoded) -> tuple[torch.Tensor, torch.Tensor, list]:
        """``(Xi [B, N, M], selection [B, N], attended features)`` of the 'ippo' variant
        (Xi and the selection on the global consumer indices)."""
        keys = enc.phi if enc.pair is None else enc.pair
        logits = attention_logits(
            torch.tanh(enc.delta + self.b_x), keys.transpose(-1, -2), enc.bias
        )
        xi = torch.softmax(logits, dim=-1)
        sel = logits.argmax(dim=-1)
        if enc.view is not None:  # over the consumer view: back to the global indices
            y_att = self.attended(enc, xi)
            sel = enc.view.gather(-1, sel.unsqueeze(-1)).squeeze(-1)
            return self.consumer_space(enc, xi), sel, y_att
        if enc.pair is not None:
            return xi, sel, self.attended(enc, xi)
        G = self.cfg.feat_dim
        phi_sel = torch.gather(enc.phi, 1, sel.unsqueeze(-1).expand(-1, -1, G))
        xi_sel = torch.gather(xi, -1, sel.unsqueeze(-1))
        return xi, sel, [xi_sel * phi_sel]  # (Xi o Phi)_argmax, [B, N, G]

    def readout(
        self, enc: Encoded, y_state: list[torch.Tensor], action: torch.Tensor | None = None
    ):
        """Final MLP and head on ``y = [*y_state, Delta, p]`` (the 'soft_q' head: on
        ``[y, action / v_max]``)."""
        extra = [] if action is None else [action / self.cfg.v_max]
        h = torch.cat([*y_state, enc.delta, enc.pos, *extra], dim=-1)
        for lin in self.trunk:
            h = self._act(F_.linear(h, lin.weight, lin.bias))
        if self.head == "policy":
            mean = self.mean(h) * enc.act
            if self.cfg.log_std_mode == "param":
                log_std = self.log_std.clamp(self.cfg.log_std_min, self.cfg.log_std_max)
                log_std = log_std.expand_as(mean)
            else:
                log_std = self.log_std_head(h).clamp(self.cfg.log_std_min, self.cfg.log_std_max)
            return PolicyOutput(mean, log_std)
        if self.head == "value":
            return self.value(h).squeeze(-1) * enc.act.squeeze(-1)
        if self.head == "soft_q":
            return self.out(h).squeeze(-1) * enc.act.squeeze(-1)
        if enc.view is not None:  # the values on each agent's consumer view, 0 off it
            z = self.pair_agent(h).unsqueeze(-2) + gather_consumers(
                self.pair_consumer(enc.phi), enc.view
            )  # [B, N, k, hv]
            v = self.pair_out(torch.tanh(z)).squeeze(-1) * enc.act
            return self.consumer_space(enc, v)
        z = self.pair_agent(h).unsqueeze(-2) + self.pair_consumer(enc.phi).unsqueeze(-3)
        return self.pair_out(torch.tanh(z)).squeeze(-1) * enc.act  # [B, N, M]

    def _check_state(self, x: torch.Tensor | None, B: int, N: int, like: torch.Tensor):
        if x is None:
            return self.initial_state(B, N, like.device, like.dtype)
        want = (B, N, self.cfg.state_features)
        if tuple(x.shape) != want:
            raise ValueError(f"state has shape {tuple(x.shape)}, expected {want} (B, N, F)")
        return x

    # ----- one environment step --------------------------------------------------------------
    def forward(self, obs: Obs, x: torch.Tensor | None = None):
        """One environment step for all agents of all envs.

        Args:
            obs: team observation (``[B, N, ...]``).
            x: ``[B, N, F]`` state from the previous step (None: ``initial_state``).

        Returns:
            ``(out, x_next, aux)``: ``out`` is PolicyOutput (``[B, N, n]``), the value
            ``[B, N]`` or the vector value ``[B, N, M]``; ``x_next [B, N, F]``; ``aux`` an Aux.
        """
        enc = self.encode(obs)
        B, N = enc.active.shape
        x = self._check_state(x, B, N, enc.phi)
        if self.cell is None:
            xi, sel, y_att = self._ippo_attention(enc)
            out = self.readout(enc, y_att)
            return out, x, Aux(xi, sel, None, enc.support, enc.active)
        c = self.cell(x, enc.graph, enc.delta, enc.phi, None, enc.pair, enc.bias, enc.view)
        x_next = c.x * enc.act
        out = self.readout(enc, [x_next, *self._state_attended(enc, c.xi)])
        return (
            out,
            x_next,
            Aux(self.consumer_space(enc, c.xi), c.selected, c.f, enc.support, enc.active),
        )

    def _state_attended(self, enc: Encoded, xi: torch.Tensor) -> list[torch.Tensor]:
        """What the 'lgtc' readout takes through the attention: ``Xi Phi`` (paper) or
        ``attended`` (relative)."""
        return [torch.bmm(xi, enc.phi)] if enc.pair is None else self.attended(enc, xi)

    # ----- stored sequences ------------------------------------------------------------------
    def forward_sequence(
        self, obs: Obs, x0: torch.Tensor | None = None, reset: torch.Tensor | None = None
    ):
        """Replay a stored sequence: ``obs`` fields ``[T, B, ...]`` (``kind_mode [K]``).

        Args:
            x0: ``[B, N, F]`` state before step 0 (None: zeros).
            reset: ``[T, B]`` bool, True where ``obs[t]`` is the first step of a new episode
                (the state is zeroed before step t), or None.

        Returns:
            ``(out, x_last, aux)`` with every tensor of ``out``/``aux`` shaped ``[T, B, ...]``;
            equal to calling ``forward`` step by step (with ``reset_state`` on resets).
        """
        T, B = obs.agent_pos.shape[:2]
        enc = self.encode(obs.map(lambda v: v.reshape(T * B, *v.shape[2:])))
        N = enc.active.shape[-1]
        x = self._check_state(x0, B, N, enc.phi)
        if self.cell is None:
            xi, sel, y_att = self._ippo_attention(enc)
            out = self.readout(enc, y_att)
            aux = Aux(xi, sel, None, enc.support, enc.active)
            return _unflat(out, T, B), x, _unflat(aux, T, B)
        params = self.cell.derived()  # once for the whole sequence
        xs, xis, fs, sels = [], [], [], []
        for t in range(T):
            if reset is not None:
                x = x.masked_fill(reset[t].view(B, 1, 1), 0.0)
            e = enc.time_slice(T, B, t)
            c = self.cell(x, e.graph, e.delta, e.phi, params, e.pair, e.bias, e.view)
            x = c.x * e.act
            xs.append(x)
            xis.append(c.xi)
            fs.append(c.f)
            sels.append(c.selected)
        x_all, xi_all = torch.cat(xs), torch.cat(xis)
        out = self.readout(enc, [x_all, *self._state_attended(enc, xi_all)])
        xi_all = self.consumer_space(enc, xi_all)
        aux = Aux(xi_all, torch.cat(sels), torch.cat(fs), enc.support, enc.active)
        return _unflat(out, T, B), x, _unflat(aux, T, B)

    # ----- Theorem 1 -------------------------------------------------------------------------
    def regularizer(self, aux: Aux | None = None) -> torch.Tensor:
        """Pi (``regularizer.contraction_penalty``) with the config's margins; 0 for 'ippo'.

        ``aux`` (from ``forward`` or ``forward_sequence``) gives the data-dependent rate;
        None gives the parameter-only worst case.
        """
        if self.cell is None:
            return self.consumer_enc.kind_emb.new_zeros(())
        cfg = self.cfg
        return contraction_penalty(
            self.cell,
            None if aux is None else aux.f,
            None if aux is None else aux.degree,
            None if aux is None else aux.active,
            cfg.reg_rate_margin,
            cfg.reg_tau_margin,
            cfg.reg_sharpness,
        )

    def contraction_rate(self, aux: Aux, obs: Obs, discrete: bool = True) -> torch.Tensor:
        """``[B]`` rate of Theorem 1 for a step's gates and graph: the fused-Euler rate ``c_h``
        (``discrete``) or the continuous ``c``. See ``regularizer.contraction_rate``."""
        if self.cell is None or aux.f is None:
            raise ValueError("the 'ippo' variant has no state dynamics")
        S = mask_support(obs.S, obs.active)
        step = self.cfg.ode_step if discrete else None
        return contraction_rate(self.cell, aux.f, S, obs.active, step)


def _unflat(t, T: int, B: int):
    """Reshape the leading ``T*B`` dim of a tensor / NamedTuple of tensors to ``[T, B]``."""
    if t is None:
        return None
    if isinstance(t, torch.Tensor):
        return t.view(T, B, *t.shape[1:])
    return type(t)(*(_unflat(v, T, B) for v in t))
