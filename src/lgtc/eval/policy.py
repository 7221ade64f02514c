"""A trained network as a policy callable ``(env, obs) -> actions`` for rollouts and rendering."""

from __future__ import annotations

from pathlib import Path

import torch

from lgtc.algos.config import TrainConfig
from lgtc.checkpoint import load_checkpoint, unprefixed
from lgtc.configio import from_dict
from lgtc.env import Obs, ResourceEnv
from lgtc.models import Aux, LGTCNet, clip_velocity


def step_state(net: LGTCNet, x: torch.Tensor | None, env: ResourceEnv, obs: Obs) -> tuple:
    """One tick of ``net`` carrying its recurrent team state per environment: ``x`` is made at
    ``x(0)`` when missing or of another ``[B, N]``, and reset where ``env.steps == 0`` (a fresh
    episode). Returns ``net(obs, x)``: ``(output, next state [B, N, F], aux)``."""
    B, N = obs.active.shape
    if x is None or tuple(x.shape[:2]) != (B, N):
        x = net.initial_state(B, N, dtype=obs.agent_pos.dtype)
    fresh = env.steps == 0
    if fresh.any():
        x = LGTCNet.reset_state(x, fresh)
    return net(obs, x)


class NetPolicy:
    """Runs a policy ``LGTCNet`` at the environment rate with its recurrent team state.

    The state of environment ``b`` is reset to ``x(0)`` whenever ``env.steps[b] == 0`` (a
    fresh episode), so one object serves consecutive episodes. ``deterministic`` uses the
    Gaussian mean; otherwise samples with ``generator``. ``squash`` applies ``v_max tanh``
    (SAC actors) before the radial clip. Works for any N, M (same weights).
    """

    def __init__(
        self,
        net: LGTCNet,
        deterministic: bool = True,
        generator: torch.Generator | None = None,
        squash: bool = False,
    ) -> None:
        if net.head != "policy":
            raise ValueError(f"NetPolicy needs a 'policy' network, got head={net.head!r}")
        self.net, self.deterministic, self.gen, self.squash = (
            net.eval(),
            deterministic,
            generator,
            squash,
        )
        self.x: torch.Tensor | None = None
        self.aux: Aux | None = None

    @torch.no_grad()
    def __call__(self, env: ResourceEnv, obs: Obs) -> torch.Tensor:
        out, self.x, self.aux = step_state(self.net, self.x, env, obs)
        z = out.mean
        if not self.deterministic:
            z = z + out.std * torch.randn(z.shape, generator=self.gen, dtype=z.dtype)
        if self.squash:  # SAC actors are tanh-squashed Gaussians
            z = self.net.cfg.v_max * torch.tanh(z)
        return clip_velocity(z, self.net.cfg.v_max)


def policy_from_checkpoint(path: str | Path) -> tuple[NetPolicy, TrainConfig]:
    """The deterministic ``NetPolicy`` of a checkpoint (squashed for SAC runs) and its config."""
    net, cfg = load_policy(path)
    return NetPolicy(net, squash=cfg.tanh_squash), cfg


def load_policy(path: str | Path) -> tuple[LGTCNet, TrainConfig]:
    """The policy network and the run's config from a checkpoint (no code is executed)."""
    tensors, meta = load_checkpoint(path)
    cfg = from_dict(TrainConfig, meta["config"])
    net = LGTCNet(cfg.model_config, "policy")
    net.load_state_dict(unprefixed("policy", tensors))
    return net, cfg
