"""Helpers for hand-built environment scenes (imported by the env tests)."""

from __future__ import annotations

import torch

from lgtc.env import EnvConfig, ResourceEnv
from lgtc.env.scenario import Scene


def scene(agent_pos, supply, consumer_pos, demand, radius) -> Scene:
    """A one-environment scene from nested lists (float64)."""

    def t(x):
        return torch.tensor([x], dtype=torch.float64)

    return Scene(t(agent_pos), t(supply), t(consumer_pos), t(demand), t(radius))


def make_env(cfg: EnvConfig, sc: Scene) -> ResourceEnv:
    env = ResourceEnv(cfg, batch_size=1, dtype=torch.float64, seed=0)
    env.set_scene(sc)
    return env


def act(*rows) -> torch.Tensor:
    return torch.tensor([rows], dtype=torch.float64)
