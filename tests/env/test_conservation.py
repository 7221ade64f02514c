"""Conservation and invariants as property tests over generated configs and random actions."""

from __future__ import annotations

import pytest
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from lgtc.env import EnvConfig, ResourceEnv


@st.composite
def configs(draw):
    K = draw(st.integers(1, 5))
    M = draw(st.integers(1, 3))
    r_c = draw(st.integers(1, K))
    r_a = draw(st.integers(1, K))
    demanded = min(K, M * r_c)
    N = draw(st.integers(max(M, -(-demanded // r_a)), 6))
    modes = tuple(draw(st.lists(st.sampled_from([0, 1]), min_size=K, max_size=K)))
    discharging = draw(st.booleans())
    return EnvConfig(
        n_agents=N,
        n_consumers=M,
        n_kinds=K,
        kinds_per_consumer=r_c,
        kinds_per_agent=r_a,
        modes=modes,
        dim=draw(st.sampled_from([2, 3])),
        max_steps=30,
        consumer_radius=draw(st.floats(0.15, 0.6)),  # large areas: many deliveries, overlaps
        discharging=discharging,
        discharge_rate=0.5 if discharging else 0.0,
    )


@pytest.mark.parametrize("delivery", ["dense", "sparse"])  # ResourceEnv.delivery (issue 22)
@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(cfg=configs(), seed=st.integers(0, 2**31 - 1))
def test_conservation_and_invariants(cfg: EnvConfig, seed: int, delivery: str):
    B = 4
    env = ResourceEnv(cfg, batch_size=B, dtype=torch.float64, seed=seed)
    env.delivery = delivery
    inst = torch.tensor([m == 0 for m in cfg.kind_modes])
    pers = ~inst
    gen = torch.Generator().manual_seed(seed)
    for _ in range(cfg.max_steps):
        # Random actions, biased towards the consumers so that deliveries happen.
        tgt = env.consumer_pos.gather(
            1,
            torch.randint(0, cfg.n_consumers, (B, cfg.n_agents, 1), generator=gen).expand(
                -1, -1, cfg.dim
            ),
        )
        u = (tgt - env.pos) / 0.05 + torch.randn(env.pos.shape, generator=gen, dtype=torch.float64)
        u = u * (cfg.v_max / u.norm(dim=-1, keepdim=True).clamp_min(cfg.v_max))
        supply_before, rem_before, active_before = (
            env.supply.clone(),
            env.remaining.clone(),
            env.active.clone(),
        )
        pos_before = env.pos.clone()
        _, _, _, _, info = env.step(u)
        released = (supply_before - env.supply)[..., inst]  # instantaneous supply spent
        removed = (rem_before - env.remaining)[..., inst]
        assert torch.allclose(released.sum(1), removed.sum(1), atol=1e-12)
        assert torch.allclose(info["released_at"][..., inst], removed, atol=1e-12)
        assert torch.allclose(info["released"][..., inst], released, atol=1e-12)
        assert (env.remaining >= 0).all() and (env.supply >= 0).all()
        assert (env.outstanding >= 0).all()
        # Persistent outstanding demand is exactly what the agents present do not cover.
        expected = (env.demand0 - info["delivered_at"]).clamp_min(0)[..., pers]
        assert torch.allclose(env.outstanding[..., pers], expected, atol=1e-12)
        assert (env.pos.abs() <= 1).all()
        # Disabled agents deliver nothing, do not move, and are not in the graph.
        off = ~active_before
        assert (info["released"][off] == 0).all() and (info["delivered_persistent"][off] == 0).all()
        assert torch.equal(env.pos[off], pos_before[off])
        S = env.observe().S
        assert (S[~env.active] == 0).all() and (S.transpose(1, 2)[~env.active] == 0).all()


@settings(max_examples=15, deadline=None)
@given(cfg=configs(), seed=st.integers(0, 2**31 - 1))
def test_reset_guarantees_supply_below_demand(cfg: EnvConfig, seed: int):
    env = ResourceEnv(cfg, batch_size=16, dtype=torch.float64, seed=seed)
    tot_s, tot_d = env.supply.sum(1), env.demand0.sum(1)  # [B, K]
    assert (tot_s <= tot_d + 1e-12).all()
    demanded = env.demand0.sum(1) > 0
    carried = (env.supply > 0).any(1)
    assert torch.equal(demanded & carried, demanded)  # every demanded kind is carried
    assert ((env.demand0 > 0).sum(-1) == cfg.kinds_per_consumer).all()
    assert ((env.supply > 0).sum(-1) <= cfg.kinds_per_agent).all()
    d = (env.pos.unsqueeze(2) - env.pos.unsqueeze(1)).norm(dim=-1)
    d = d + 9.0 * torch.eye(cfg.n_agents, dtype=d.dtype)
    assert (d >= cfg.collision_eps).all()  # agents start apart


def test_persistent_demand_returns_when_agent_leaves():
    cfg = EnvConfig(n_agents=1, n_consumers=1, n_kinds=1, modes=(1,), kinds_per_consumer=1)
    env = ResourceEnv(cfg, batch_size=1, dtype=torch.float64, seed=3)
    env.pos[0, 0] = env.consumer_pos[0, 0]
    env.step(torch.zeros(1, 1, 2, dtype=torch.float64))
    inside = env.outstanding.clone()
    assert inside.sum() < env.demand0.sum()
    for _ in range(10):  # 0.5 units away: outside the 0.15 radius
        env.step(
            torch.tensor([[[1.0, 0.0]]], dtype=torch.float64)
            * (1 if env.consumer_pos[0, 0, 0] < 0 else -1)
        )
    assert torch.allclose(env.outstanding, env.demand0)
