"""``ResourceEnv.delivery`` (issue 22): the per-agent ('sparse') delivery and collision penalty
give the dense step's results: the same quantities per agent bit for bit, the same discrete
state, and the per-consumer sums, rewards and metrics to rounding."""

from __future__ import annotations

from dataclasses import replace

import pytest
import torch

from lgtc.env import EnvConfig, ResourceEnv
from lgtc.env.core import SPARSE_DELIVERY_MIN_AGENTS
from lgtc.env.delivery import (
    at_consumer,
    consumer_index,
    ordered_release,
    ordered_release_at,
    per_consumer,
)
from lgtc.env.graph import pairwise_dist


def _random_case(B: int, N: int, M: int, K: int, dtype: torch.dtype, seed: int):
    g = torch.Generator().manual_seed(seed)
    pos = torch.rand(B, N, 2, generator=g, dtype=dtype) * 2 - 1
    cons = torch.rand(B, M, 2, generator=g, dtype=dtype) * 1.6 - 0.8
    radius = 0.2 + 0.3 * torch.rand(B, M, generator=g, dtype=dtype)  # overlapping areas
    active = torch.rand(B, N, generator=g) > 0.1
    supply = torch.rand(B, N, K, generator=g, dtype=dtype) * (
        torch.rand(B, N, K, generator=g) < 0.5
    )
    need = torch.rand(B, M, K, generator=g, dtype=dtype) * 3
    return pairwise_dist(pos, cons), radius, active, supply, need


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize(("N", "M"), [(6, 2), (60, 5), (400, 30)])
def test_release_at_a_consumer_is_the_dense_rule_bit_for_bit(N, M, dtype) -> None:
    dist, radius, active, supply, need = _random_case(3, N, M, 4, dtype, N)
    at = at_consumer(dist, radius, active)
    c = consumer_index(dist, radius, active)
    assert torch.equal(
        torch.nn.functional.one_hot(c.clamp_min(0), M).bool() & (c >= 0)[..., None], at
    )
    dense = ordered_release(at.unsqueeze(-1).to(dtype) * supply.unsqueeze(2), need)  # [B,N,M,K]
    q = ordered_release_at(c, supply, need)
    assert torch.equal(q, dense.sum(2))  # one consumer per agent: the sum is that entry
    assert int((c >= 0).sum(1).max()) > 2 or N < 60  # several agents share a consumer
    torch.testing.assert_close(per_consumer(c, q, M), dense.sum(1), rtol=0, atol=1e-5)
    none = torch.full_like(c, -1)
    assert torch.equal(ordered_release_at(none, supply, need), torch.zeros_like(supply))


def _controller(env: ResourceEnv, gen: torch.Generator) -> torch.Tensor:
    """Towards the assigned consumer, with noise: agents crowd there (shared consumers,
    collisions)."""
    tgt = env.consumer_pos.gather(1, env.assignment.clamp_min(0).unsqueeze(-1).expand(-1, -1, 2))
    u = 20 * (tgt - env.pos) + 0.3 * torch.randn(env.pos.shape, generator=gen, dtype=env.dtype)
    return u * (0.999 / u.norm(dim=-1, keepdim=True).clamp_min(1.0))


EXACT = ("supply", "contributed", "active", "assignment", "collisions", "steps", "pos")
CLOSE = ("remaining", "outstanding", "pers_met_sum", "pers_delivered")
CASES = {
    "default": (EnvConfig(), 4, 60),
    "N40-events": (
        replace(EnvConfig(), n_agents=40, n_consumers=10, assign_solver="auto",
                event_kinds=("drain", "loss", "join", "demand"), max_steps=80),
        2, 80,
    ),
    "N40-discharging-own-share": (
        replace(EnvConfig(), n_agents=40, n_consumers=10, assign_solver="auto", modes=(1, 1, 1, 0),
                discharging=True, discharge_rate=0.5, observe_coverage=True,
                reward=replace(EnvConfig().reward, global_share="own")),
        2, 60,
    ),
    "N150": (
        replace(EnvConfig(), n_agents=150, n_consumers=20, assign_solver="auto",
                assign_time_limit=0.01),
        1, 50,
    ),
}  # fmt: skip


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("case", list(CASES))
def test_sparse_and_dense_steps_agree(case: str, dtype: torch.dtype) -> None:
    cfg, B, steps = CASES[case]
    envs = []
    for mode in ("dense", "sparse"):
        env = ResourceEnv(cfg, batch_size=B, dtype=dtype, seed=11)
        env.delivery = mode
        envs.append(env)
    gen = torch.Generator().manual_seed(0)
    tol = {"rtol": 1e-5, "atol": 1e-5} if dtype == torch.float32 else {"rtol": 1e-12, "atol": 1e-12}
    n_coll = released = 0
    for _ in range(steps):
        u = _controller(envs[0], gen)
        (o0, r0, _, t0, i0), (o1, r1, _, t1, i1) = (env.step(u) for env in envs)
        for name in EXACT:
            assert torch.equal(getattr(envs[0], name), getattr(envs[1], name)), name
        for name in CLOSE:
            torch.testing.assert_close(getattr(envs[1], name), getattr(envs[0], name), **tol)
        assert torch.equal(o0.S, o1.S) and torch.equal(t0, t1)
        torch.testing.assert_close(o1.consumer_demand, o0.consumer_demand, **tol)
        torch.testing.assert_close(r1, r0, **tol)
        for k in i0["terms"]:
            torch.testing.assert_close(i1["terms"][k], i0["terms"][k], **tol)
        for k in ("released", "delivered_persistent", "collisions", "newly_disabled"):
            assert torch.equal(i1[k], i0[k]), k
        for k in ("released_at", "delivered_at", "demand_satisfied"):
            torch.testing.assert_close(i1[k], i0[k], **tol)
        n_coll += int(i0["collisions"].sum())
        released += int((i0["released"] > 0).sum())
    assert n_coll > 0 and released > 0  # the collision and delivery paths were exercised


def test_auto_mode_and_validation() -> None:
    env = ResourceEnv(EnvConfig(), seed=0)
    assert env.delivery == "auto" and not env._sparse()  # the default task: dense
    big = ResourceEnv(
        replace(EnvConfig(), n_agents=SPARSE_DELIVERY_MIN_AGENTS, n_consumers=4,
                assign_solver="auto", assign_time_limit=0.01), seed=0,
    )  # fmt: skip
    assert big._sparse()
    env.delivery = "csr"
    with pytest.raises(ValueError, match=r"delivery='csr'.*auto.*dense.*sparse"):
        env.step(torch.zeros(1, 10, 2))


def _capped_reference(pos, radius, active, k):
    """``adjacency``'s k-nearest rule as first written (kthvalue, then ties by index)."""
    N = pos.shape[1]
    d = pairwise_dist(pos, pos)
    adj = (
        (d <= radius) & active.unsqueeze(2) & active.unsqueeze(1) & ~torch.eye(N, dtype=torch.bool)
    )
    far = d.masked_fill(~adj, float("inf"))
    kth = far.kthvalue(k, dim=-1, keepdim=True).values
    less, tie = far < kth, adj & (far == kth)
    return adj & (less | (tie & (tie.cumsum(-1) <= k - less.sum(-1, keepdim=True))))


@pytest.mark.parametrize("grid", [None, 0.25])  # a grid of positions: many equal distances
def test_capped_adjacency_is_the_reference_rule(grid) -> None:
    from lgtc.env.graph import adjacency

    g = torch.Generator().manual_seed(2)
    pos = torch.rand(3, 300, 2, generator=g) * 2 - 1
    pos = pos if grid is None else (pos / grid).round() * grid
    active = torch.rand(3, 300, generator=g) > 0.1
    for k in (1, 4, 16):
        got = adjacency(pos, 0.6, active, max_neighbors=k)
        assert torch.equal(got.bool(), _capped_reference(pos, 0.6, active, k)), k
