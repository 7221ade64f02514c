"""The SAC baselines' critic: a per-agent soft Q function on ``LGTCNet``'s pieces.

``SoftQNet`` is the consensus-free ('ippo') ``LGTCNet`` with the 'soft_q' head: the same
encoders, masked support and attention (``Phi``, ``Delta = sum_k S^k Psi B_k + sum_m Phi_m +
b_u``, ``Xi = softmax(tanh(Delta + b_x) Phi^T)``), and the same readout, whose input
``y = [(Xi o Phi)_argmax, Delta, p]`` gets the agent's action ``a_i / v_max`` appended before
the final MLP and a linear output. Parameters are shared across agents; disabled agents
neither send nor receive and get ``Q_i = 0``.
"""

from __future__ import annotations

from dataclasses import replace

import torch

from lgtc.env.obs import Obs
from lgtc.models.config import ModelConfig
from lgtc.models.nets import LGTCNet


class SoftQNet(LGTCNet):
    """Per-agent soft ``Q_i(z_i, a_i)``: ``(obs [B, N, ...], a [B, N, n]) -> [B, N]``."""

    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__(replace(cfg, variant="ippo"), "soft_q")

    def forward(self, obs: Obs, action: torch.Tensor) -> torch.Tensor:  # type: ignore[override]
        enc = self.encode(obs)
        _, _, y_att = self._ippo_attention(enc)
        return self.readout(enc, y_att, action)
