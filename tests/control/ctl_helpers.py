"""Hand-built scenes and measurements for the controller tests."""

from __future__ import annotations

import math

import torch

from lgtc.env import EnvConfig, ResourceEnv
from lgtc.env.scenario import Scene
from lgtc.eval.rollout import Step, run_steps

F64 = torch.float64


def t64(x) -> torch.Tensor:
    return torch.as_tensor(x, dtype=F64)


def make_env(cfg: EnvConfig, sc: Scene) -> ResourceEnv:
    """An env of ``sc.agent_pos.shape[0]`` environments started from ``sc`` (float64)."""
    env = ResourceEnv(cfg, batch_size=sc.agent_pos.shape[0], dtype=F64, seed=0)
    env.set_scene(sc)
    return env


def matched_scene(cfg: EnvConfig, agent_pos, consumer_pos, q: float = 1.0) -> Scene:
    """N = M = K: agent i carries q of kind i, consumer i demands q of kind i."""
    n = cfg.n_agents
    eye = q * torch.eye(n, dtype=F64)[None]
    return Scene(
        t64(agent_pos)[None],
        eye,
        t64(consumer_pos)[None],
        eye.clone(),
        torch.full((1, n), cfg.consumer_radius, dtype=F64),
    )


def circle(n: int, r: float, phase: float = 0.0) -> torch.Tensor:
    """``n`` points evenly on a circle of radius ``r``, ``[n, 2]``."""
    ang = phase + torch.arange(n, dtype=F64) * 2 * math.pi / n
    return r * torch.stack([ang.cos(), ang.sin()], dim=-1)


def separated(gen: torch.Generator, b: int, n: int, min_dist: float, lim: float = 0.95):
    """``[b, n, 2]`` uniform points in ``[-lim, lim]^2``, pairwise ``>= min_dist`` apart."""
    out = torch.empty(b, n, 2, dtype=F64)
    for k in range(b):
        pts: list[torch.Tensor] = []
        while len(pts) < n:
            p = (torch.rand(2, generator=gen, dtype=F64) * 2 - 1) * lim
            if all((p - q).norm() >= min_dist for q in pts):
                pts.append(p)
        out[k] = torch.stack(pts)
    return out


def min_pair_distance(pos: torch.Tensor, active: torch.Tensor | None = None) -> float:
    """Smallest distance between two (active) agents over the batch."""
    n = pos.shape[1]
    d = (pos.unsqueeze(2) - pos.unsqueeze(1)).norm(dim=-1)
    mask = torch.eye(n, dtype=torch.bool).expand_as(d).clone()
    if active is not None:
        mask |= ~(active.unsqueeze(2) & active.unsqueeze(1))
    return float(d.masked_fill(mask, math.inf).min())


def rollout(env: ResourceEnv, policy, steps: int | None = None) -> dict:
    """Run ``policy`` for ``steps`` (default: the episode) with ``run_steps``; track safety
    and speeds."""
    steps = env.cfg.max_steps if steps is None else steps
    seen = {"dmin": math.inf, "vmax": 0.0}

    def on_step(s: Step) -> None:
        seen["vmax"] = max(seen["vmax"], float(s.action.norm(dim=-1).max()))
        seen["dmin"] = min(seen["dmin"], min_pair_distance(s.env.pos, s.env.active))

    _, _, info = run_steps(env, policy, steps, on_step)
    return {**seen, "info": info}
