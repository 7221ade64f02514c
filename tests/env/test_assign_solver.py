"""EnvConfig.assign_solver: 'auto' is 'exact' at the paper's sizes, bit for bit,
and 'bounded' for large teams, with the gap reported."""

from __future__ import annotations

from dataclasses import replace

import pytest
import torch

from lgtc.env import EnvConfig, ResourceEnv


def _rollout(cfg: EnvConfig, steps: int = 30) -> list[torch.Tensor]:
    env = ResourceEnv(cfg, batch_size=4, seed=3)
    gen = torch.Generator().manual_seed(1)
    out = [env.assignment.clone(), env.assign_optimal.clone()]
    for _ in range(steps):
        u = torch.rand(4, cfg.n_agents, cfg.dim, generator=gen) * 1.2 - 0.6
        _, rew, *_ = env.step(u)
        out += [env.assignment.clone(), env.pos.clone(), env.supply.clone(), rew.clone()]
    return out


def test_auto_default_is_bit_identical_to_exact() -> None:
    cfg = EnvConfig(assign_solver="auto")  # the default task's size: 'auto' runs 'exact'
    assert cfg.n_agents <= cfg.assign_exact_max_agents
    for a, b in zip(_rollout(cfg), _rollout(replace(cfg, assign_solver="exact")), strict=True):
        assert torch.equal(a, b)


def test_large_team_uses_the_bounded_solver_and_reports_its_gap() -> None:
    cfg = EnvConfig(n_agents=120, n_consumers=30, assign_solver="auto", assign_time_limit=0.2)
    env = ResourceEnv(cfg, batch_size=2, seed=0)
    a = env.assignment
    assert ((a >= 0) & (a < 30)).all()
    for b in range(2):
        assert torch.unique(a[b]).numel() == 30  # every consumer gets an agent
    assert (env.assign_gap > 0).all() and not env.assign_optimal.any()
    sd = env.state_dict()
    assert torch.equal(sd["assign_gap"], env.assign_gap)


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"assign_solver": "highs"}, r"assign_solver.*'bounded' or 'auto'"),
        ({"assign_exact_max_agents": -1}, "assign_exact_max_agents"),
        ({"assign_time_limit": 0.0}, "assign_time_limit"),
        ({"assign_rel_gap": float("nan")}, "assign_rel_gap"),
    ],
)
def test_bad_solver_fields_name_the_field(kwargs, field) -> None:
    with pytest.raises(ValueError, match=field):
        EnvConfig(**kwargs)


def test_comm_max_neighbors_keeps_the_nearest() -> None:
    """Each agent keeps its k nearest neighbours within the radius (a subset of the full
    graph), rows still sum to 1, and the cap changes nothing where degrees are <= k."""
    cfg = EnvConfig(n_agents=30, n_consumers=6)
    full = ResourceEnv(cfg, batch_size=2, dtype=torch.float64, seed=1).observe().S
    capped = ResourceEnv(
        replace(cfg, comm_max_neighbors=3), batch_size=2, dtype=torch.float64, seed=1
    )
    S = capped.observe().S
    assert ((S > 0).sum(-1) == torch.clamp((full > 0).sum(-1), max=3)).all()
    assert ((S > 0) <= (full > 0)).all()
    torch.testing.assert_close(S.sum(-1), torch.ones(2, 30, dtype=torch.float64))
    d = (capped.pos.unsqueeze(2) - capped.pos.unsqueeze(1)).norm(dim=-1)
    kept = d.masked_fill(S == 0, -1.0).amax(-1)  # farthest kept neighbour
    dropped = d.masked_fill((S > 0) | (full == 0), float("inf")).amin(-1)  # nearest dropped
    assert (kept <= dropped).all()
    loose = ResourceEnv(
        replace(cfg, comm_max_neighbors=29), batch_size=2, dtype=torch.float64, seed=1
    )
    assert torch.equal(loose.observe().S, full)
    with pytest.raises(ValueError, match="comm_max_neighbors"):
        EnvConfig(comm_max_neighbors=0)


def test_comm_max_neighbors_ties_go_to_the_lower_index() -> None:
    from lgtc.env.graph import adjacency

    pos = torch.tensor([[[0.0, 0.0], [0.5, 0.0], [-0.5, 0.0], [0.0, 0.5], [0.9, 0.0]]])
    A = adjacency(pos, 1.0, torch.ones(1, 5, dtype=torch.bool), max_neighbors=2)
    assert A[0, 0].nonzero().flatten().tolist() == [1, 2]  # 1, 2, 3 all at 0.5: lowest two
    assert A[0, 4].nonzero().flatten().tolist() == [0, 1]  # 1 at 0.4, 0 at 0.9 (2, 3: > C)
