"""Value mixers of the SAC baselines: VDN (Sunehag et al. 2018) and QMIX (Rashid et al. 2018).

A mixer maps the per-agent soft values ``q [B, N]`` (and the global state ``s [B, D]``) to a
team value ``Q_tot [B]``; ``mask [B, N]`` (bool, the agents in the game) removes disabled
agents: their ``q_i`` has no influence on ``Q_tot`` (zero gradient).

- ``VDNMixer``: ``Q_tot = sum_{i active} q_i``.
- ``QMixer``: ``Q_tot = w_L^T g( ... g(W_1^T q + b_1) ... ) + V(s)``, ``g = ELU``, with every
  weight matrix ``W_l = |h_l(s)|`` produced by a hypernetwork from the state and made
  non-negative by ``abs`` (monotonic: ``dQ_tot / dq_i >= 0``); biases come from unconstrained
  hypernetworks (the last, ``V(s)``, from a two-layer one, as in Rashid et al.). Masked agents'
  rows of ``W_1`` are zeroed. Hidden widths: Table I's MIX ``[32, 32]``.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F_
from torch import nn

from lgtc.env.config import EnvConfig
from lgtc.env.obs import Obs

MIXERS = ("vdn", "qmix")


def global_state(obs: Obs) -> torch.Tensor:
    """The state the QMIX hypernetworks see, ``[B, D]`` (``D = state_dim(cfg)``): the flat
    concatenation of every agent's position and supply (zeroed if disabled) and active flag,
    and every consumer's position, outstanding demand and radius. (The kinds' modes are
    constant over a run and left out.)"""
    B = obs.batch_size
    a = obs.active.to(obs.agent_pos.dtype).unsqueeze(-1)
    parts = (
        obs.agent_pos * a,
        obs.agent_supply * a,
        a,
        obs.consumer_pos,
        obs.consumer_demand,
        obs.consumer_radius.unsqueeze(-1),
    )
    return torch.cat([p.reshape(B, -1) for p in parts], dim=-1)


def state_dim(cfg: EnvConfig) -> int:
    """Length of ``global_state`` for a task: ``N (n + K + 1) + M (n + K + 1)``."""
    per = cfg.dim + cfg.n_kinds + 1
    return (cfg.n_agents + cfg.n_consumers) * per


class VDNMixer(nn.Module):
    """``Q_tot = sum_i mask_i q_i`` (no parameters)."""

    def forward(
        self, q: torch.Tensor, state: torch.Tensor | None, mask: torch.Tensor
    ) -> torch.Tensor:
        """``q [B, N], state (unused), mask [B, N] bool -> [B]``."""
        del state
        return (q * mask.to(q.dtype)).sum(-1)


class QMixer(nn.Module):
    """Monotonic mixing network conditioned on the global state.

    Args:
        n_agents: N (the mixer is built for one team size).
        state_dim: D, length of the state vector.
        hidden: widths of the mixing layers (Table I: (32, 32)).
        hyper_hidden: hidden width of the weight hypernetworks and of ``V(s)``.
    """

    def __init__(
        self,
        n_agents: int,
        state_dim: int,
        hidden: tuple[int, ...] = (32, 32),
        hyper_hidden: int = 64,
    ) -> None:
        super().__init__()
        if not hidden:
            raise ValueError("QMixer needs at least one hidden layer")
        self.n_agents, self.widths = n_agents, (n_agents, *hidden, 1)
        self.hyper_w = nn.ModuleList()
        self.hyper_b = nn.ModuleList()
        for l_in, l_out in zip(self.widths[:-1], self.widths[1:]):
            self.hyper_w.append(
                nn.Sequential(
                    nn.Linear(state_dim, hyper_hidden),
                    nn.ReLU(),
                    nn.Linear(hyper_hidden, l_in * l_out),
                )
            )
        for width in hidden:
            self.hyper_b.append(nn.Linear(state_dim, width))
        self.v = nn.Sequential(
            nn.Linear(state_dim, hyper_hidden), nn.ReLU(), nn.Linear(hyper_hidden, 1)
        )

    def weights(self, state: torch.Tensor, mask: torch.Tensor) -> list[torch.Tensor]:
        """The non-negative mixing matrices ``[B, in, out]`` of each layer (masked rows 0)."""
        B = state.shape[0]
        ws = []
        for layer, (l_in, l_out) in enumerate(zip(self.widths[:-1], self.widths[1:])):
            w = self.hyper_w[layer](state).abs().view(B, l_in, l_out)
            if layer == 0:
                w = w * mask.to(w.dtype).unsqueeze(-1)
            ws.append(w)
        return ws

    def forward(self, q: torch.Tensor, state: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        """``q [B, N], state [B, D], mask [B, N] bool -> Q_tot [B]``."""
        if q.shape[-1] != self.n_agents:
            raise ValueError(f"QMixer was built for N={self.n_agents} agents, got {q.shape[-1]}")
        ws = self.weights(state, mask)
        h = (q * mask.to(q.dtype)).unsqueeze(1)  # [B, 1, N]
        for layer, w in enumerate(ws[:-1]):
            h = F_.elu(torch.bmm(h, w) + self.hyper_b[layer](state).unsqueeze(1))
        return (torch.bmm(h, ws[-1]).squeeze(1) + self.v(state)).squeeze(-1)


def make_mixer(kind: str, env_cfg: EnvConfig, hidden=(32, 32), hyper_hidden: int = 64) -> nn.Module:
    """``'vdn'`` -> ``VDNMixer``; ``'qmix'`` -> ``QMixer`` for the task's N and state size."""
    if kind == "vdn":
        return VDNMixer()
    if kind == "qmix":
        return QMixer(env_cfg.n_agents, state_dim(env_cfg), tuple(hidden), hyper_hidden)
    raise ValueError(f"mixer={kind!r} is invalid: accepted values are {MIXERS}")
