"""Scripted greedy baseline: go to the nearest consumer that still wants what you carry.

Agent ``i`` considers the consumers ``m`` with outstanding demand (``obs.consumer_demand``)
on a kind ``l`` it carries (``so_il > 0``). A persistent kind's outstanding demand drops while
the agent itself covers it, so an agent *inside* the area of a consumer that demands (``de0``)
one of its persistent kinds also counts that consumer (else it would leave, the demand would
come back, and it would oscillate). It heads for the nearest such consumer's centre with a
proportional law saturated at ``v_max``, and stays where it is if there is none. No collision
avoidance, no coordination: two agents may chase the same demand.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from lgtc.control.common import is_number, p_control, require
from lgtc.env.config import PERSISTENT, EnvConfig
from lgtc.env.core import ResourceEnv
from lgtc.env.obs import Obs
from lgtc.env.targets import nearest_wanting


@dataclass(frozen=True)
class HeuristicConfig:
    """Greedy nearest-demand baseline."""

    gain: float = 10.0
    """Proportional gain (1/s) towards the consumer centre; gain * dt <= 1 avoids overshoot."""
    tol: float = 1e-6
    """Outstanding demand at or below this is treated as met."""

    def __post_init__(self) -> None:
        require(is_number(self.gain) and self.gain > 0, "HeuristicConfig.gain", "> 0", self.gain)
        require(is_number(self.tol) and self.tol >= 0, "HeuristicConfig.tol", ">= 0", self.tol)


class NearestDemandHeuristic:
    """Callable policy ``(env, obs) -> actions[B, N, n]`` (``env`` only for ``de0``'s kinds
    and the config). See the module docstring."""

    def __init__(self, env_cfg: EnvConfig, cfg: HeuristicConfig | None = None) -> None:
        self.env_cfg = env_cfg
        self.cfg = cfg if cfg is not None else HeuristicConfig()
        require(
            self.cfg.gain * env_cfg.dt <= 1,
            "HeuristicConfig.gain",
            f"a number in (0, 1/dt = {1 / env_cfg.dt:g}]",
            self.cfg.gain,
        )

    def targets(self, env: ResourceEnv, obs: Obs) -> tuple[torch.Tensor, torch.Tensor]:
        """Chosen consumer ``[B, N]`` (long) and whether there is one ``[B, N]`` (bool)."""
        pers = (obs.kind_mode == PERSISTENT).to(obs.agent_supply.device)  # [K]
        return nearest_wanting(
            obs.agent_pos, obs.agent_supply, obs.consumer_pos, obs.consumer_radius,
            obs.consumer_demand, env.demand0, pers, obs.active, self.cfg.tol,
        )  # fmt: skip

    def __call__(self, env: ResourceEnv, obs: Obs) -> torch.Tensor:
        target, has = self.targets(env, obs)
        n = obs.agent_pos.shape[-1]
        goal = obs.consumer_pos.gather(1, target.unsqueeze(-1).expand(-1, -1, n))
        u = p_control(obs.agent_pos, goal, self.cfg.gain, self.env_cfg.v_max)
        return u * has.unsqueeze(-1).to(u.dtype)
