"""Permutation symmetries: agents (equivariant), consumers (invariant; vector value permutes),
kinds listed in any order (invariant encoders)."""

from __future__ import annotations

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from lgtc_testkit import net64, random_obs, replace

from lgtc.models import LGTCNet, ModelConfig

CFGS = [
    ModelConfig(state_dim=8, feat_dim=8, hidden=(16,), unfolds=2, encoder="paper"),
    ModelConfig(feat_dim=8, hidden=(16,), variant="ippo", encoder="paper"),
    ModelConfig(state_dim=8, feat_dim=8, hidden=(16,), unfolds=2, encoder="relative"),
    ModelConfig(feat_dim=8, hidden=(16,), variant="ippo", encoder="relative"),
]
HEADS = ["policy", "value", "vector_value"]
ATOL = 1e-12


def _flat(out) -> list[torch.Tensor]:
    return list(out) if isinstance(out, tuple) else [out]


def _run(net: LGTCNet, obs, x, steps: int = 3):
    outs = []
    for _ in range(steps):
        out, x, aux = net(obs, x)
        outs.append((_flat(out), x, aux))
    return outs


@pytest.mark.parametrize("head", HEADS)
@pytest.mark.parametrize("cfg", CFGS, ids=lambda c: f"{c.variant}-{c.encoder}")
@settings(max_examples=5, deadline=None)
@given(seed=st.integers(0, 10_000))
def test_permuting_agents_permutes_outputs(cfg: ModelConfig, head: str, seed: int) -> None:
    gen = torch.Generator().manual_seed(seed)
    B, N, M = 2, 7, 3
    net = net64(cfg, head)
    active = torch.rand(B, N, generator=gen) > 0.2  # some disabled agents too
    obs = random_obs(B, N, M, gen=gen, radius=0.9, active=active)
    x = torch.rand(B, N, cfg.state_features, generator=gen, dtype=torch.float64) * 2 - 1
    perm = torch.randperm(N, generator=gen)
    pobs = replace(
        obs,
        agent_pos=obs.agent_pos[:, perm],
        agent_supply=obs.agent_supply[:, perm],
        S=obs.S[:, perm][:, :, perm],
        active=obs.active[:, perm],
    )
    for (o1, x1, a1), (o2, x2, a2) in zip(_run(net, obs, x), _run(net, pobs, x[:, perm])):
        for t1, t2 in zip(o1, o2):
            assert torch.allclose(t1[:, perm], t2, atol=ATOL)
        assert torch.allclose(x1[:, perm], x2, atol=ATOL)
        assert torch.equal(a1.selected[:, perm], a2.selected)


@pytest.mark.parametrize("head", HEADS)
@pytest.mark.parametrize("cfg", CFGS, ids=lambda c: f"{c.variant}-{c.encoder}")
@settings(max_examples=5, deadline=None)
@given(seed=st.integers(0, 10_000))
def test_permuting_consumers_leaves_outputs_unchanged(
    cfg: ModelConfig, head: str, seed: int
) -> None:
    gen = torch.Generator().manual_seed(seed)
    B, N, M = 2, 6, 4
    net = net64(cfg, head)
    obs = random_obs(B, N, M, gen=gen, radius=0.9)
    x = torch.rand(B, N, cfg.state_features, generator=gen, dtype=torch.float64) * 2 - 1
    perm = torch.randperm(M, generator=gen)
    pobs = replace(
        obs,
        consumer_pos=obs.consumer_pos[:, perm],
        consumer_demand=obs.consumer_demand[:, perm],
        consumer_radius=obs.consumer_radius[:, perm],
    )
    for (o1, x1, a1), (o2, x2, a2) in zip(_run(net, obs, x), _run(net, pobs, x)):
        for t1, t2 in zip(o1, o2):
            want = t1[..., perm] if head == "vector_value" else t1
            assert torch.allclose(want, t2, atol=ATOL)
        assert torch.allclose(x1, x2, atol=ATOL)
        assert torch.allclose(a1.xi[..., perm], a2.xi, atol=ATOL)
        assert torch.equal(perm[a2.selected], a1.selected)


def test_kind_order_does_not_matter_to_the_encoders() -> None:
    gen = torch.Generator().manual_seed(0)
    net = net64(CFGS[0])
    obs = random_obs(2, 5, 3, gen=gen)
    perm = torch.randperm(4, generator=gen)
    for enc, ctx, q in [
        (net.agent_enc, obs.agent_pos, obs.agent_supply),
        (
            net.consumer_enc,
            torch.cat([obs.consumer_pos, obs.consumer_radius[..., None]], -1),
            obs.consumer_demand,
        ),
    ]:
        ref = enc(ctx, q, obs.kind_mode)
        got = enc(ctx, q[..., perm], obs.kind_mode[perm], kind_index=perm)
        assert torch.allclose(ref, got, atol=ATOL)


def test_only_demanded_kinds_enter_the_consumer_features() -> None:
    """A kind with zero demand is out of the set: its mode / identity cannot matter."""
    gen = torch.Generator().manual_seed(1)
    net = net64(CFGS[0])
    obs = random_obs(1, 4, 2, gen=gen)
    dem = obs.consumer_demand.clone()
    dem[..., 0] = 0.0
    ctx = torch.cat([obs.consumer_pos, obs.consumer_radius[..., None]], -1)
    ref = net.consumer_enc(ctx, dem, obs.kind_mode)
    mode = obs.kind_mode.clone()
    mode[0] = 1 - mode[0]
    assert torch.equal(ref, net.consumer_enc(ctx, dem, mode))
