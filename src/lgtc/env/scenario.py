"""Randomized reset of the task (docs/semantics.md §1): kinds, quantities and positions.

Guarantees, per environment and kind ``l``: ``sum_i so_il <= sum_m de_ml`` (the paper's
assumption, §II) and that every demanded kind is carried by at least one agent. Agents carry
only kinds that are demanded somewhere (an undemanded kind would be forced to zero supply).
All sampling uses one ``torch.Generator`` on the CPU, so an episode depends only on the seed.

Also the discharge scene of the paper's Figs. 6-7 (``discharge_task``, ``discharge_scene``), used by
``lgtc.experiments.discharge`` and by ``lgtc deploy sim --scenario discharge``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
import torch

from lgtc.env.config import PERSISTENT, EnvConfig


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

    agent_pos = _separated(gen, (b, N, n), -1.0, 1.0, cfg.collision_eps, lattice=True)
    consumer_pos = _separated(gen, (b, M, n), -0.8, 0.8, cfg.min_consumer_separation)
    if cfg.consumer_radius_max is None:
        radius = torch.full((b, M), cfg.consumer_radius, dtype=torch.float64)
    else:
        radius = _uniform(gen, (b, M), cfg.consumer_radius, cfg.consumer_radius_max)
    return Scene(agent_pos, supply, consumer_pos, demand, radius)


#: ``_separated`` finds the close pairs with a k-d tree from this many points per environment
#: (below, the dense ``[b, P, P]`` distances are faster; both give the same pairs).
SEPARATION_TREE_MIN_POINTS = 256


def _separated(
    gen: torch.Generator,
    shape: tuple[int, int, int],
    lo: float,
    hi: float,
    sep: float,
    rounds: int = 64,
    lattice: bool = False,
) -> torch.Tensor:
    """Points uniform in ``[lo, hi]^n``, the later point of each pair closer than ``sep``
    resampled for a fixed number of rounds. With ``lattice`` (the agents: two agents closer
    than ``collision_eps`` start in collision, which no safety filter undoes) an environment
    whose rounds jam (a crowded arena) is placed on a jittered lattice instead
    (``_jittered_lattice``), which separates them whenever ``lattice_spacing >= sep``; beyond
    that (more points than the box holds at ``sep``) the rounds' result stays, best effort, as
    it does for the consumers (``min_consumer_separation``), whose layout stays uniform. The
    result is a function of the seed.

    Each round draws a whole ``shape`` of new points and keeps those of the points to resample,
    whichever way the close pairs are found (``_too_close``), so the random stream and the
    result do not depend on it."""
    pos = _uniform(gen, shape, lo, hi)
    P = shape[1]
    if sep <= 0 or P < 2:
        return pos
    for _ in range(rounds):
        bad = _too_close(pos, sep)  # [b, P]
        if not bad.any():
            return pos
        pos = torch.where(bad.unsqueeze(-1), _uniform(gen, shape, lo, hi), pos)
    stuck = _too_close(pos, sep).any(-1)  # [b]: the rounds jammed (a crowded arena)
    if lattice and stuck.any():
        spacing = lattice_spacing(P, shape[2], lo, hi)
        if spacing >= sep:  # otherwise no placement can separate P points: best effort
            for e in stuck.nonzero().flatten().tolist():
                pos[e] = _jittered_lattice(gen, P, shape[2], lo, hi, spacing, sep)
    return pos


def lattice_spacing(P: int, n: int, lo: float, hi: float) -> float:
    """The spacing of the sparsest cubic lattice of ``[lo, hi]^n`` with at least ``P`` sites
    (``ceil(P^(1/n))`` sites a side): the largest separation ``_separated``'s fallback can
    guarantee for ``P`` points (``inf`` for one point)."""
    side = math.ceil(P ** (1.0 / n) - 1e-9)
    while side**n < P:
        side += 1
    return math.inf if side <= 1 else (hi - lo) / (side - 1)


def _jittered_lattice(
    gen: torch.Generator, P: int, n: int, lo: float, hi: float, spacing: float, sep: float
) -> torch.Tensor:
    """``[P, n]``: ``P`` distinct random sites of the cubic lattice of ``spacing`` in
    ``[lo, hi]^n``, each moved uniformly within ``+-j`` per axis, ``j`` such that two sites
    stay at least ``sep`` apart (``2 j sqrt(n) <= spacing - sep``) and inside the box.

    Random sequential placement jams near a covering fraction of 0.55 in 2-D (the arena's
    ``N pi (eps / 2)^2`` reaches it at ``N`` about 300 with the default ``collision_eps``);
    a lattice does not, up to its spacing (docs/semantics.md §1)."""
    side = round((hi - lo) / spacing) + 1 if math.isfinite(spacing) else 1
    axes = torch.arange(side, dtype=torch.float64) * (spacing if side > 1 else 0.0) + lo
    grid = torch.stack(torch.meshgrid(*[axes] * n, indexing="ij"), -1).reshape(-1, n)
    sites = grid[torch.randperm(grid.shape[0], generator=gen)[:P]]  # [P, n]
    j = 0.0 if not math.isfinite(spacing) else (spacing - sep) / (2 * math.sqrt(n))
    jitter = _uniform(gen, (P, n), -j, j)
    return (sites + jitter).clamp(lo, hi)


def _too_close(pos: torch.Tensor, sep: float) -> torch.Tensor:
    """``[b, P]`` bool: point i has a point ``j < i`` closer than ``sep``. From the dense
    distances, or (``P >= SEPARATION_TREE_MIN_POINTS``) from the candidate pairs a k-d tree
    finds within ``sep (1 + 1e-9)``, their distances computed as the dense ones (the same
    float64 norm of ``p_i - p_j``, bit for bit), so both give the same answer: O(P) pairs per
    round instead of O(P^2) when the points are spread out."""
    b, P = pos.shape[:2]
    if P < SEPARATION_TREE_MIN_POINTS:
        lower = torch.ones(P, P, dtype=torch.bool).tril(-1)  # pairs j < i
        d = (pos.unsqueeze(2) - pos.unsqueeze(1)).norm(dim=-1)
        return ((d < sep) & lower).any(dim=-1)
    from scipy.spatial import cKDTree

    bad = torch.zeros(b, P, dtype=torch.bool)
    for e in range(b):
        pairs = cKDTree(pos[e].numpy()).query_pairs(sep * (1 + 1e-9), output_type="ndarray")
        if len(pairs):
            j, i = torch.from_numpy(pairs.astype(np.int64)).unbind(-1)  # j < i: i is the later
            d = (pos[e, i] - pos[e, j]).norm(dim=-1)
            bad[e, i[d < sep]] = True
    return bad


# ----- the discharge scene (paper Figs. 6-7, docs/semantics.md §7) -----------------------------
def battery_kind_of(train_env: EnvConfig, battery_kind: int | None) -> int:
    """The kind used as the battery: ``battery_kind`` or the first persistent kind of the
    training task (kind 0 if none is persistent; the scenario then makes it persistent)."""
    K = train_env.n_kinds
    if battery_kind is None:
        pers = [k for k, m in enumerate(train_env.kind_modes) if m == PERSISTENT]
        return pers[0] if pers else 0
    if not isinstance(battery_kind, int) or not 0 <= battery_kind < K:
        raise ValueError(
            f"battery_kind={battery_kind!r} is invalid: accepted values are None or an int in [0, {K})"
        )
    return battery_kind


def discharge_task(
    train_env: EnvConfig,
    n_agents: int,
    n_consumers: int,
    steps: int,
    battery: int,
    drain: tuple[int, int] | None,
) -> EnvConfig:
    """The scenario's ``EnvConfig``: the training task with N, M, one carried / demanded kind,
    ``battery`` persistent, ``discharging=True``, ``max_steps=steps`` and the drain event
    (the scripted one only: no random drains even if the training task had them)."""
    modes = list(train_env.kind_modes)
    modes[battery] = PERSISTENT
    return replace(
        train_env, n_agents=n_agents, n_consumers=n_consumers, modes=tuple(modes),
        kinds_per_consumer=1, kinds_per_agent=1, discharging=True, discharge_rate=0.0,
        drain_events=() if drain is None else (drain,), random_drain_prob=0.0, max_steps=steps,
    )  # fmt: skip


def discharge_scene(cfg: EnvConfig, seed: int, battery: int, demand: float, supply: float) -> Scene:
    """Positions and radii from the env's sampler (seeded); every consumer demands ``demand``
    of the battery kind and every agent carries ``supply`` of it, nothing else."""
    for name, v in (("demand", demand), ("supply", supply)):
        if not (isinstance(v, (int, float)) and np.isfinite(v) and v > 0):
            raise ValueError(f"{name}={v!r} is invalid: accepted values are finite numbers > 0")
    if cfg.n_agents * supply > cfg.n_consumers * demand + 1e-12:
        raise ValueError(
            f"supply={supply} is invalid: accepted values satisfy N * supply <= M * demand "
            f"({cfg.n_agents} * supply <= {cfg.n_consumers * demand}), the paper's assumption"
        )
    base = sample_scene(cfg, 1, torch.Generator().manual_seed(int(seed)))
    so = torch.zeros_like(base.supply)
    de = torch.zeros_like(base.demand)
    so[..., battery], de[..., battery] = supply, demand
    return Scene(base.agent_pos, so, base.consumer_pos, de, base.radius)
