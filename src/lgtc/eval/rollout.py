"""The one episode loop of every evaluation: a policy in the batched env, measured.

A policy is any ``lgtc.env.Policy``, a callable ``(env, obs) -> actions [B, N, n]`` (a
``NetPolicy``, the expert, the heuristic, a ``SafePolicy``). ``run_steps`` steps it from an environment's current state;
``run_episodes`` builds seeded environments, ``batch_size`` episodes at a time, and returns
the metrics of docs/semantics.md §7. What an experiment needs beyond the metrics (a trace, a
snapshot, a count) it takes from the hooks: ``on_reset(env)`` after each batch is reset (it
may set a hand-made scene) and ``on_step(step)`` after every environment step.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

import torch

from lgtc.env import EnvConfig, Obs, Policy, ResourceEnv
from lgtc.validation import is_int, require


@dataclass(frozen=True)
class Step:
    """What ``on_step`` sees after one environment step."""

    env: ResourceEnv
    """The environments, after the step."""
    obs: Obs
    """The observation the policy acted on."""
    action: torch.Tensor
    """``[B, N, n]`` what the policy sent."""
    next_obs: Obs
    reward: torch.Tensor
    """``[B, N]``."""
    info: dict
    t: int
    """Index of the step in the loop (0 for the first)."""


OnStep = Callable[[Step], None]
OnReset = Callable[[ResourceEnv], None]


def batch_seeds(seed: int, episodes: int, batch_size: int) -> list[tuple[int, int]]:
    """``(env seed, batch size)`` of each batch: batch ``k`` uses ``seed + k``, the last one
    holds the remainder. Two policies run with the same arguments see the same episodes."""
    sizes = [batch_size] * (episodes // batch_size)
    if episodes % batch_size:
        sizes.append(episodes % batch_size)
    return [(seed + k, b) for k, b in enumerate(sizes)]


def run_steps(
    env: ResourceEnv, policy: Policy, steps: int, on_step: OnStep | None = None
) -> tuple[torch.Tensor, torch.Tensor, dict]:
    """``steps`` steps of ``policy`` from the env's current state, under ``torch.no_grad``
    (no reset: the caller starts the episode). Returns ``(return [B, N] float64, collisions
    [B] long, info of the last step)``: the sums over the steps of the reward and of
    ``info["collisions"]``."""
    obs = env.observe()
    ret = torch.zeros(env.B, env.cfg.n_agents, dtype=torch.float64)
    coll = torch.zeros(env.B, dtype=torch.long)
    info: dict = {}
    with torch.no_grad():
        for t in range(steps):
            action = policy(env, obs)
            nxt, reward, _, _, info = env.step(action)
            ret += reward.double().cpu()
            coll += info["collisions"].cpu()
            if on_step is not None:
                on_step(Step(env, obs, action, nxt, reward, info, t))
            obs = nxt
    return ret, coll, info


def run_episodes(
    env_cfg: EnvConfig,
    policy: Policy,
    episodes: int,
    seed: int = 0,
    batch_size: int = 25,
    *,
    steps: int | None = None,
    on_reset: OnReset | None = None,
    on_step: OnStep | None = None,
    device: str | torch.device = "cpu",
    dtype: torch.dtype = torch.float32,
) -> dict:
    """Run ``episodes`` episodes of ``steps`` steps (default: ``env_cfg.max_steps``, the full
    episode), ``batch_size`` at a time, batch ``k`` in ``ResourceEnv(env_cfg, b,
    seed=seed + k)`` (``batch_seeds``).

    Returns a dict with, averaged over episodes (and ``*_std``: population std over episodes):

    - ``return_per_agent``: sum over steps of the reward, averaged over the ``N`` agents;
    - ``demand_satisfied``: ``info["demand_satisfied"]`` at the episode's last step;
    - ``collisions``: sum over steps of ``info["collisions"]`` (pairs closer than eps);

    plus ``episodes``, ``steps``, ``wall_s`` and ``per_episode`` (lists of the three metrics).
    """
    steps = env_cfg.max_steps if steps is None else steps
    for name, v, lo in (("episodes", episodes, 1), ("batch_size", batch_size, 1), ("steps", steps, 1)):  # fmt: skip
        require(is_int(v) and v >= lo, name, f"an integer >= {lo}", v)
    require(steps <= env_cfg.max_steps, "steps", f"<= max_steps={env_cfg.max_steps}", steps)
    require(is_int(seed), "seed", "an integer", seed)
    if not callable(policy):
        raise ValueError(f"policy={policy!r} is invalid: accepted values are callables")
    rets, sats, colls = [], [], []
    t0 = time.perf_counter()
    for env_seed, b in batch_seeds(seed, episodes, batch_size):
        env = ResourceEnv(env_cfg, batch_size=b, device=device, dtype=dtype, seed=env_seed)
        if on_reset is not None:
            on_reset(env)
        ret, coll, info = run_steps(env, policy, steps, on_step)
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
    out.update(episodes=episodes, steps=steps, wall_s=wall)
    out["per_episode"] = {k: v.tolist() for k, v in per.items()}
    return out
