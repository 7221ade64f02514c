"""Randomized reset of the task (docs/semantics.md §1): kinds, quantities and positions.

Guarantees, per environment and kind ``l``: ``sum_i so_il <= sum_m de_ml`` (the paper's
assumption, §II) and that every demanded kind is carried by at least one agent. Agents carry
only kinds that are demanded somewhere (an undemanded kind would be forced to zero supply).
All sampling uses one ``torch.Generator`` on the CPU, so an episode depends only on the seed.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from lgtc.env.config import EnvConfig


@dataclass(frozen=True)
class Scene:
    """A sampled initial state for ``b`` environments (float64 on the CPU)."""

    agent_pos: torch.Tensor  # [b, N, n]
    supply: torch.Tensor  # [b, N, K]
    consumer_pos: torch.Tensor  # [b, M, n]
    demand: torch.Tensor  # [b, M, K]
    radius: torch.Tensor  # [b, M]


def _uniform(gen: torch.Generator, shape: tuple[int, ...], lo: float, hi: float) -> torch.Tensor:
    return lo + (hi - lo) * torch.rand(shape, generator=gen, dtype=torch.float64)


def _top_mask(score: torch.Tensor, count: torch.Tensor) -> torch.Tensor:
    """Boolean mask of the ``count`` highest scores along the last dim (count broadcasts)."""
    rank = score.argsort(dim=-1, descending=True).argsort(dim=-1)
    return rank < count.unsqueeze(-1)


def sample_scene(cfg: EnvConfig, b: int, gen: torch.Generator) -> Scene:
    """Sample ``b`` initial states. Vectorized over environments and agents."""
    N, M, K, n = cfg.n_agents, cfg.n_consumers, cfg.n_kinds, cfg.dim
    # Consumers: r_c distinct kinds each, quantities in demand_range.
    dmask = _top_mask(torch.rand(b, M, K, generator=gen), torch.tensor(cfg.kinds_per_consumer))
    demand = _uniform(gen, (b, M, K), *cfg.demand_range) * dmask
    demanded = dmask.any(dim=1)  # [b, K]
    n_dem = demanded.sum(-1)  # [b]

    # Agents: a random ordering of the demanded kinds is dealt round-robin over a random
    # permutation of agents (round 0 wraps so every agent gets a kind; later rounds deal the
    # kinds left over when N < #demanded), so every demanded kind is covered; EnvConfig checks
    # N * r_a >= #demanded. The remaining carried kinds are drawn at random.
    kscore = torch.rand(b, K, generator=gen).masked_fill(~demanded, -1.0)
    korder = kscore.argsort(dim=-1, descending=True)  # demanded kinds first
    slot = torch.rand(b, N, generator=gen).argsort(dim=-1)  # agent -> position in the deal
    ascore = torch.rand(b, N, K, generator=gen).masked_fill(~demanded.unsqueeze(1), -1.0)
    for r in range(cfg.kinds_per_agent):
        s = slot % n_dem.unsqueeze(-1) if r == 0 else r * N + slot  # [b, N]
        valid = s < n_dem.unsqueeze(-1)
        kind = korder.gather(1, s.clamp(max=K - 1))
        forced = torch.nn.functional.one_hot(kind, K).bool() & valid.unsqueeze(-1)
        ascore = ascore.masked_fill(forced, 2.0)
    n_carry = torch.minimum(n_dem, torch.tensor(cfg.kinds_per_agent)).unsqueeze(-1)  # [b, 1]
    smask = _top_mask(ascore, n_carry) & demanded.unsqueeze(1)
    supply = _uniform(gen, (b, N, K), *cfg.supply_range) * smask
    # Scale each kind so that total supply <= total demand (paper §II assumption).
    tot_s, tot_d = supply.sum(1), demand.sum(1)  # [b, K]
    scale = torch.where(tot_s > tot_d, tot_d / tot_s.clamp_min(1e-12), torch.ones_like(tot_s))
    supply = supply * scale.unsqueeze(1)

    agent_pos = _separated(gen, (b, N, n), -1.0, 1.0, cfg.collision_eps)
    consumer_pos = _separated(gen, (b, M, n), -0.8, 0.8, cfg.min_consumer_separation)
    if cfg.consumer_radius_max is None:
        radius = torch.full((b, M), cfg.consumer_radius, dtype=torch.float64)
    else:
        radius = _uniform(gen, (b, M), cfg.consumer_radius, cfg.consumer_radius_max)
    return Scene(agent_pos, supply, consumer_pos, demand, radius)


def _separated(
    gen: torch.Generator,
    shape: tuple[int, int, int],
    lo: float,
    hi: float,
    sep: float,
    rounds: int = 64,
) -> torch.Tensor:
    """Points uniform in ``[lo, hi]^n``, the later point of each pair closer than ``sep``
    resampled for a fixed number of rounds (best effort; the result is a function of the
    seed). Agents start at least ``collision_eps`` apart, consumers ``min_consumer_separation``."""
    pos = _uniform(gen, shape, lo, hi)
    P = shape[1]
    if sep <= 0 or P < 2:
        return pos
    lower = torch.ones(P, P, dtype=torch.bool).tril(-1)  # pairs j < i
    for _ in range(rounds):
        d = (pos.unsqueeze(2) - pos.unsqueeze(1)).norm(dim=-1)
        bad = ((d < sep) & lower).any(dim=-1)  # [b, P]
        if not bad.any():
            break
        pos = torch.where(bad.unsqueeze(-1), _uniform(gen, shape, lo, hi), pos)
    return pos
