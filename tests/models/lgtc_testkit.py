"""Shared builders for the model tests: random observations, graphs and randomized parameters."""

from __future__ import annotations

import torch

from lgtc.env.obs import Obs
from lgtc.models import LGTCCell, LGTCNet, ModelConfig, normalized_adjacency

MODES = torch.tensor([0, 0, 1, 1])


def random_obs(
    B: int,
    N: int,
    M: int,
    K: int = 4,
    *,
    gen: torch.Generator,
    dtype: torch.dtype = torch.float64,
    radius: float = 1.0,
    pos: torch.Tensor | None = None,
    active: torch.Tensor | None = None,
) -> Obs:
    """Random team observation; S = D^-1 A from the positions with communication radius C."""
    if pos is None:
        pos = torch.rand(B, N, 2, generator=gen, dtype=dtype) * 2 - 1
    if active is None:
        active = torch.ones(B, N, dtype=torch.bool)
    sup = torch.rand(B, N, K, generator=gen, dtype=dtype)
    sup = sup * (torch.rand(B, N, K, generator=gen) < 0.4)
    dem = torch.rand(B, M, K, generator=gen, dtype=dtype) + 0.1
    dem = dem * (torch.rand(B, M, K, generator=gen) < 0.6)
    return Obs(
        agent_pos=pos,
        agent_supply=sup,
        consumer_pos=torch.rand(B, M, 2, generator=gen, dtype=dtype) * 2 - 1,
        consumer_demand=dem,
        consumer_radius=0.1 + 0.1 * torch.rand(B, M, generator=gen, dtype=dtype),
        kind_mode=MODES[:K] if K <= 4 else torch.arange(K) % 2,
        S=normalized_adjacency(pos, radius, active),
        active=active,
    )


def replace(obs: Obs, **kw: torch.Tensor) -> Obs:
    """A copy of ``obs`` with some fields replaced."""
    d = {k: getattr(obs, k) for k in obs.__dataclass_fields__}
    d.update(kw)
    return Obs(**d)


def randomize_(module: torch.nn.Module, gen: torch.Generator, scale: float = 1.0) -> None:
    """Overwrite every parameter with random values (wider than the default init)."""
    with torch.no_grad():
        for p in module.parameters():
            p.copy_(scale * torch.randn(p.shape, generator=gen, dtype=p.dtype))


def random_cell(
    gen: torch.Generator, G: int = 16, F: int = 12, h: float = 0.25, coupling: float = 1.0
) -> LGTCCell:
    """A float64 cell with random parameters; ``coupling`` scales A (Abar = A^T A)."""
    cell = LGTCCell(G, F, h, 1).double()
    randomize_(cell, gen)
    with torch.no_grad():
        cell.A.mul_(coupling / F**0.5)
        cell.tau_raw.copy_(4 * torch.rand(F, generator=gen, dtype=torch.float64) - 3)
        cell.bf_raw.mul_(3.0)
    return cell


def net64(cfg: ModelConfig, head: str = "policy", seed: int = 0) -> LGTCNet:
    torch.manual_seed(seed)
    return LGTCNet(cfg, head).double()


def random_support(B: int, N: int, gen: torch.Generator, radius: float = 0.8) -> torch.Tensor:
    """D^-1 A of a random geometric graph (some agents may be isolated)."""
    pos = torch.rand(B, N, 2, generator=gen, dtype=torch.float64) * 2 - 1
    return normalized_adjacency(pos, radius)


def path_positions(N: int, spacing: float = 0.25) -> torch.Tensor:
    """``[1, N, 2]`` agents on a line: with C = 1.2 * spacing, hops between i and j = |i - j|."""
    x = torch.arange(N, dtype=torch.float64) * spacing - 1.0
    return torch.stack([x, torch.zeros_like(x)], dim=-1).unsqueeze(0)
