"""One agent's tick of a policy ``LGTCNet`` as two small torch modules (the graphs that
``lgtc.deploy.export`` writes as ONNX), and the team tick.

Message protocol (docs/deploy.md, docs/semantics.md §5). Per environment tick agent ``i``'s
action depends on its own observation (``p_i, so_i``), every consumer's (``d, de, R``, the
kind modes), its own state ``x_i``, and three things of each neighbour ``j`` (``S_ij > 0``)
computed from j's *current* observation and state: its position ``p_j`` (the relative
encoder's neighbour kernels and the CBF filter), its agent features ``Psi_j`` (the graph
filter, ``Delta = [Psi, S Psi] B + ...``) and its state ``x_j`` (the cell's exchange
``x A_0 + S x A_1`` and ``- h S x Abar``). So a tick has two phases:

1. ``AgentMessage``: ``(p_i, so_i, kind_mode, x_i) -> m_i = [p_i, Psi_i, x_i]``, the message
   agent i sends (``D = n + G + F`` floats; ``F = 0`` for the 'ippo' variant).
2. ``AgentStep``: after receiving its neighbours' messages of this tick (``J >= 0`` rows, any
   order, with their weights ``S_ij``), ``-> (action_i, x_i')``.

With ``U > 1`` unfolds (``ModelConfig.unfolds``) each unfold is one more exchange of the
updated state: the agent runs ``U`` rounds of (message, exchange, step) with the state
returned by the previous round, keeping the action of the last round (each round is exactly
one unfold of the team computation; ``AgentStep`` makes one unfold). Assembled over a team
(every agent's message, then every agent's step with the messages of its row of ``S``) this
is the batched team tick up to float rounding (``lgtc.deploy.export.assembled_tick``).

A disabled agent (``obs.active`` False) runs neither graph: it sends nothing, is in no
neighbour's list, and its action and state are 0.

``AgentStep`` places the agent, a neutral message (weight 0: it changes nothing, so that
``J = 0`` works in every runtime) and its ``J`` neighbours in a local team of ``L = J + 2``
rows whose support has only row 0 non-zero, and evaluates the network's own modules on it
(``GraphFilter``, ``NeighborEncoder``, ``LGTCCell.exchange``), keeping row 0.
"""

from __future__ import annotations

import torch
from torch import nn

from lgtc.env.obs import Obs
from lgtc.models.graph import gather_rows
from lgtc.models.lgtc_cell import attention_logits
from lgtc.models.nets import Encoded, LGTCNet
from lgtc.models.relative import nearest_consumers

#: The consumers' broadcasts a network may read, by ``ModelConfig`` switch (the
#: ``EnvConfig.observe_coverage`` / ``observe_presence`` fields of ``Obs``): each is an extra
#: input of the step and team graphs, in this order, after the state.
BROADCASTS = {
    "coverage_features": ("consumer_demand0", "consumer_supply"),  # [M, K] each
    "presence_features": ("consumer_present",),  # [M]
}


def broadcast_inputs(net: LGTCNet) -> tuple[str, ...]:
    """The names of the consumers' broadcasts that ``net`` reads (``BROADCASTS``), in the
    graphs' input order: ``consumer_demand0 [M, K]``, ``consumer_supply [M, K]`` (coverage),
    ``consumer_present [M]`` (presence)."""
    return tuple(f for sw, fs in BROADCASTS.items() if getattr(net.cfg, sw) for f in fs)


def _split(net: LGTCNet, rest: tuple) -> tuple:
    """``(state or None, {broadcast name: tensor})`` of a graph's trailing inputs."""
    F = net.cfg.state_features
    state, rest = (rest[0], rest[1:]) if F else (None, rest)
    names = broadcast_inputs(net)
    if len(rest) != len(names):
        raise ValueError(f"expected the inputs {names} after the state, got {len(rest)} tensors")
    return state, dict(zip(names, rest))


def message_dim(net: LGTCNet) -> int:
    """``D = n + G + F``: the floats of one message ``[p, Psi, x]``."""
    c = net.cfg
    return c.dim + c.feat_dim + c.state_features


def _agent_features(net: LGTCNet, pos: torch.Tensor, supply: torch.Tensor, mode: torch.Tensor):
    """``Psi`` of agents ``pos [..., P, n], supply [..., P, K]`` -> ``[..., P, G]``."""
    if net.cfg.relative:
        return net.agent_enc(pos, supply)
    return net.agent_enc.encode(pos, supply, mode)


def _action(net: LGTCNet, out, squash: bool) -> torch.Tensor:
    return out.action(net.cfg.v_max, squash)


class AgentMessage(nn.Module):
    """Phase 1 of a tick: the message ``[p_i, Psi_i, x_i]`` agent i sends (see the module
    docstring). ``forward(pos [n], supply [K], kind_mode [K] int64[, state [F]]) -> [D]``
    (``state`` only for the 'lgtc' variant)."""

    def __init__(self, net: LGTCNet) -> None:
        super().__init__()
        if net.head != "policy":
            raise ValueError(f"AgentMessage needs a 'policy' network, got head={net.head!r}")
        self.net = net

    def forward(self, pos, supply, kind_mode, state=None):
        mode = kind_mode.to(pos.dtype)
        psi = _agent_features(self.net, pos.unsqueeze(0), supply.unsqueeze(0), mode)[0]
        parts = [pos, psi] if state is None else [pos, psi, state]
        return torch.cat(parts, dim=-1)


class AgentStep(nn.Module):
    """Phase 2 of a tick (one unfold, see the module docstring).

    ``forward(pos [n], supply [K], consumer_pos [M, n], consumer_demand [M, K],
    consumer_radius [M], kind_mode [K] int64, nbr_msg [J, D], nbr_weight [J][, state [F]]
    [, consumer_demand0 [M, K], consumer_supply [M, K]][, consumer_present [M]]) -> (action
    [n][, new_state [F]])`` (the broadcasts that the network reads, ``broadcast_inputs``:
    ``consumer_supply`` and ``consumer_present`` count the active agents at each consumer, the
    agent itself included, as the env's ``Obs``). ``nbr_weight`` are the agent's row of ``S``
    (``1 / deg_i`` for a neighbour); rows with weight 0 are ignored. ``squash``: the SAC
    actors' ``v_max tanh`` squash before the radial clip.
    """

    def __init__(self, net: LGTCNet, squash: bool = False) -> None:
        super().__init__()
        if net.head != "policy":
            raise ValueError(f"AgentStep needs a 'policy' network, got head={net.head!r}")
        self.net, self.squash = net, bool(squash)

    def forward(
        self, pos, supply, consumer_pos, consumer_demand, consumer_radius, kind_mode,
        nbr_msg, nbr_weight, *rest,
    ):  # fmt: skip
        net, cfg = self.net, self.net.cfg
        state, bc = _split(net, rest)
        n, G = cfg.dim, cfg.feat_dim
        mode = kind_mode.to(pos.dtype)
        # the local team: [self, neutral message, neighbours]; only row 0 of S_loc is non-zero
        psi_i = _agent_features(net, pos.view(1, 1, n), supply.view(1, 1, -1), mode)[0, 0]
        own = torch.cat([pos, psi_i] if state is None else [pos, psi_i, state])  # [D]
        team = torch.cat([torch.stack([own, torch.zeros_like(own)]), nbr_msg])  # [L, D]
        row = torch.cat([nbr_weight.new_zeros(2), nbr_weight])  # [L]: S_i,self = S_i,neutral = 0
        e0 = torch.cat([torch.ones_like(row[:1]), torch.zeros_like(row[1:])])  # [L]
        S_loc = (e0.unsqueeze(1) * row.unsqueeze(0)).unsqueeze(0)  # [1, L, L]
        pos_loc = team[:, :n].unsqueeze(0)  # [1, L, n]
        psi_loc = team[:, n : n + G].unsqueeze(0)  # [1, L, G]

        cpos, cdem, crad = consumer_pos.unsqueeze(0), consumer_demand.unsqueeze(0), consumer_radius.unsqueeze(0)  # fmt: skip
        phi = net.consumer_enc.encode(cpos, crad, cdem, mode)  # [1, M, G]
        pooled = phi.sum(1, keepdim=True) if cfg.consumer_pool == "sum" else phi.mean(1, True)
        delta = net.psi_filter(S_loc, psi_loc)[:, :1] + pooled  # [1, 1, G]
        p1 = pos.view(1, 1, n)
        act = torch.ones_like(pos[:1]).view(1, 1, 1)
        enc = Encoded(phi, delta, S_loc[:, :1], act, act[..., 0] > 0, p1)
        if cfg.relative:
            k = cfg.consumer_topk  # the agent's consumer view (None: every consumer)
            view = None if k is None else nearest_consumers(p1, cpos, k)  # [1, 1, k]
            so = supply.view(1, 1, -1)
            one = act[..., 0] > 0  # [1, 1]: the agent itself, active
            cov = None
            if "consumer_demand0" in bc:
                cov = (bc["consumer_demand0"].unsqueeze(0), bc["consumer_supply"].unsqueeze(0), one)  # fmt: skip
            pres = None
            if "consumer_present" in bc:
                pres = (bc["consumer_present"].unsqueeze(0), one)
            pair, rel, cues = net.pair_enc(p1, so, cpos, crad, cdem, mode, cov, view,
                                           presence=pres)  # fmt: skip
            bias = None if net.prior is None else net.prior(cues).squeeze(-1)
            nbr = None if net.nbr_enc is None else net.nbr_enc(pos_loc, S_loc)[:, :1]
            enc = enc._replace(pair=pair, rel=rel, bias=bias, nbr=nbr, view=view)
        if net.cell is None:
            _, _, y_att = net._ippo_attention(enc)
            return _action(net, net.readout(enc, y_att), self.squash)[0, 0]
        cell = net.cell
        x_loc = team[:, n + G :].unsqueeze(0)  # [1, L, F]
        prm = cell.derived()
        z = cell.exchange(x_loc, S_loc, prm)[:, :1]  # [1, 1, G + F]: row 0 of the exchange
        keys = phi if enc.pair is None else enc.pair
        logits = attention_logits(
            torch.tanh(z[..., :G] + (delta + cell.b_x)), keys.transpose(-1, -2), enc.bias
        )
        table = cell.gate_of(phi)  # [1, M, F], on the view [1, 1, k, F] if any
        f, _, _ = cell.select(logits, table if enc.view is None else gather_rows(table, enc.view))
        x_next = cell.advance(z, f, prm)  # [1, 1, F]
        xi = torch.softmax(logits, dim=-1)
        out = net.readout(enc, [x_next, *net._state_attended(enc, xi)])
        return _action(net, out, self.squash)[0, 0], x_next[0, 0]


class TeamTick(nn.Module):
    """The batched team tick ``LGTCNet.forward`` and the deterministic action.

    ``forward(agent_pos [B, N, n], agent_supply [B, N, K], consumer_pos [B, M, n],
    consumer_demand [B, M, K], consumer_radius [B, M], kind_mode [K] int64, S [B, N, N],
    active [B, N] bool[, state [B, N, F]][, the broadcasts ``broadcast_inputs``, ``[B, M,
    ...]``]) -> (action [B, N, n][, new_state [B, N, F]])``.
    """

    def __init__(self, net: LGTCNet, squash: bool = False) -> None:
        super().__init__()
        if net.head != "policy":
            raise ValueError(f"TeamTick needs a 'policy' network, got head={net.head!r}")
        self.net, self.squash = net, bool(squash)

    def forward(
        self, agent_pos, agent_supply, consumer_pos, consumer_demand, consumer_radius,
        kind_mode, S, active, *rest,
    ):  # fmt: skip
        state, bc = _split(self.net, rest)
        obs = Obs(agent_pos, agent_supply, consumer_pos, consumer_demand, consumer_radius,
                  kind_mode, S, active, **bc)  # fmt: skip
        if state is None:
            state = agent_pos[..., :0]  # [B, N, 0]: the 'ippo' variant carries no state
        out, x_next, _ = self.net(obs, state)
        action = _action(self.net, out, self.squash)
        return action if self.net.cell is None else (action, x_next)
