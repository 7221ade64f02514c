"""Roll a policy out in the batched env and measure it (SPEC §7 metrics).

Generic: ``policy`` is any callable ``(env, obs) -> actions[B, N, n]``. (To move to
``lgtc.eval``.)
"""

from __future__ import annotations

import time
from collections.abc import Callable

import torch

from lgtc.control.common import require
from lgtc.env.config import EnvConfig
from lgtc.env.core import ResourceEnv
from lgtc.env.obs import Obs

Policy = Callable[[ResourceEnv, Obs], torch.Tensor]


def batch_seeds(seed: int, episodes: int, batch_size: int) -> list[tuple[int, int]]:
    """``(env seed, batch size)`` of each batch: batch ``k`` uses ``seed + k``, the last one
    holds the remainder. Two policies run with the same arguments see the same episodes."""
    sizes = [batch_size] * (episodes // batch_size)
    if episodes % batch_size:
        sizes.append(episodes % batch_size)
    return [(seed + k, b) for k, b in enumerate(sizes)]


def run_episodes(
    env_cfg: EnvConfig,
    policy: Policy,
    episodes: int,
    seed: int = 0,
    batch_size: int = 25,
    device: str | torch.device = "cpu",
    dtype: torch.dtype = torch.float32,
) -> dict:
    """Run ``episodes`` full episodes (``env_cfg.max_steps`` steps each), ``batch_size`` at a
    time, under ``torch.no_grad``.

    Returns a dict with, averaged over episodes (and ``*_std``: std over episodes):

    - ``return_per_agent``: sum over steps of the reward, averaged over the ``N`` agents;
    - ``demand_satisfied``: ``info["demand_satisfied"]`` at the episode's last step;
    - ``collisions``: sum over steps of ``info["collisions"]`` (pairs closer than eps);

    plus ``episodes``, ``steps``, ``wall_s`` and ``per_episode`` (lists of the three metrics).
    """
    require(
        isinstance(episodes, int) and not isinstance(episodes, bool) and episodes >= 1,
        "episodes",
        "an integer >= 1",
        episodes,
    )
    require(
        isinstance(batch_size, int) and not isinstance(batch_size, bool) and batch_size >= 1,
        "batch_size",
        "an integer >= 1",
        batch_size,
    )
    require(isinstance(seed, int) and not isinstance(seed, bool), "seed", "an integer", seed)
    if not callable(policy):
        raise ValueError(f"policy={policy!r} is invalid: accepted values are callables")
    rets, sats, colls = [], [], []
    t0 = time.perf_counter()
    with torch.no_grad():
        for env_seed, b in batch_seeds(seed, episodes, batch_size):
            env = ResourceEnv(env_cfg, batch_size=b, device=device, dtype=dtype, seed=env_seed)
            obs = env.reset(seed=env_seed)
            ret = torch.zeros(b, env_cfg.n_agents, dtype=torch.float64)
            coll = torch.zeros(b, dtype=torch.long)
            info: dict = {}
            for _ in range(env_cfg.max_steps):
                obs, reward, _, _, info = env.step(policy(env, obs))
                ret += reward.double().cpu()
                coll += info["collisions"].cpu()
            rets.append(ret.mean(-1))
            sats.append(info["demand_satisfied"].double().cpu())
            colls.append(coll.double())
    wall = time.perf_counter() - t0
    per = {
        "return_per_agent": torch.cat(rets),
        "demand_satisfied": torch.cat(sats),
        "collisions": torch.cat(colls),
    }
    out: dict = {}
    for k, v in per.items():
        out[k] = float(v.mean())
        out[f"{k}_std"] = float(v.std(unbiased=False))
    out["episodes"] = episodes
    out["steps"] = env_cfg.max_steps
    out["wall_s"] = wall
    out["per_episode"] = {k: v.tolist() for k, v in per.items()}
    return out
