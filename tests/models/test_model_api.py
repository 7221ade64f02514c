"""Shapes, variable team sizes, disabled agents, state handling, sequences, actions, config."""

from __future__ import annotations

import dataclasses

import pytest
import torch
from lgtc_testkit import net64, random_obs, replace

from lgtc.models import LGTCNet, ModelConfig, PolicyOutput, clip_velocity, normalized_adjacency

SMALL = {"state_dim": 8, "feat_dim": 8, "hidden": (16,)}
VARIANTS = ["lgtc", "ippo"]
HEADS = ["policy", "value", "vector_value"]


def _flat(out) -> list[torch.Tensor]:
    return list(out) if isinstance(out, tuple) else [out]


@pytest.mark.parametrize("variant", VARIANTS)
def test_same_weights_any_team_size(variant: str) -> None:
    gen = torch.Generator().manual_seed(0)
    torch.manual_seed(0)
    nets = {h: LGTCNet(ModelConfig(variant=variant), h) for h in HEADS}
    for N, M in [(10, 4), (5, 2), (40, 10), (3, 1)]:
        obs = random_obs(2, N, M, gen=gen, dtype=torch.float32)
        F = nets["policy"].cfg.state_features
        x = nets["policy"].initial_state(2, N)
        assert x.shape == (2, N, F) and not x.any()
        out, x1, aux = nets["policy"](obs, x)
        assert isinstance(out, PolicyOutput)
        assert out.mean.shape == out.std.shape == (2, N, 2)
        assert x1.shape == (2, N, F) and aux.xi.shape == (2, N, M)
        assert torch.allclose(aux.xi.sum(-1), torch.ones(2, N))
        assert aux.selected.shape == (2, N)
        assert out.log_prob(out.mean).shape == (2, N) and out.entropy().shape == (2, N)
        assert nets["value"](obs, x)[0].shape == (2, N)
        assert nets["vector_value"](obs, x)[0].shape == (2, N, M)


def test_wrong_state_or_kinds_are_rejected() -> None:
    gen = torch.Generator().manual_seed(0)
    net = LGTCNet(ModelConfig())
    obs = random_obs(2, 5, 2, gen=gen, dtype=torch.float32)
    with pytest.raises(ValueError, match="state has shape"):
        net(obs, torch.zeros(2, 6, 64))
    bad = random_obs(2, 5, 2, K=3, gen=gen, dtype=torch.float32)
    with pytest.raises(ValueError, match="kinds"):
        net(bad)
    with pytest.raises(ValueError, match="head"):
        LGTCNet(ModelConfig(), "q")


@pytest.mark.parametrize("head", HEADS)
@pytest.mark.parametrize("variant", VARIANTS)
def test_disabled_agents_are_masked_out(variant: str, head: str) -> None:
    """A disabled agent: zero state and outputs; the others behave as if it were absent."""
    gen = torch.Generator().manual_seed(1)
    net = net64(dataclasses.replace(ModelConfig(variant=variant), **SMALL), head)
    N, k = 7, 3
    obs = random_obs(1, N, 3, gen=gen, radius=1.2)
    active = torch.ones(1, N, dtype=torch.bool)
    active[0, k] = False
    S_env = normalized_adjacency(obs.agent_pos, 1.2, active)
    o_dis = replace(obs, active=active, S=S_env)
    keep = [i for i in range(N) if i != k]
    o_sub = replace(
        obs,
        agent_pos=obs.agent_pos[:, keep],
        agent_supply=obs.agent_supply[:, keep],
        S=normalized_adjacency(obs.agent_pos[:, keep], 1.2),
        active=active[:, keep],
    )
    F = net.cfg.state_features
    x = torch.rand(1, N, F, generator=gen, dtype=torch.float64) * 2 - 1
    out, x1, _ = net(o_dis, x)
    out_sub, _, _ = net(o_sub, x[:, keep])
    for t, t_sub in zip(_flat(out), _flat(out_sub)):
        assert torch.allclose(t[:, keep], t_sub, atol=1e-12)
    assert not x1[:, k].any()
    if head == "policy":
        assert not out.mean[:, k].any()
    else:
        assert not out[:, k].any()
    # even with an S that still lists it (not renormalized), nothing about the disabled agent
    # (state, position, supply) reaches the others
    o_raw = replace(o_dis, S=normalized_adjacency(obs.agent_pos, 1.2))
    ref_raw, _, _ = net(o_raw, x)
    pos, sup, x2 = obs.agent_pos.clone(), obs.agent_supply.clone(), x.clone()
    pos[:, k] += 0.05
    sup[:, k] = 0.7
    x2[:, k] = 0.9
    out_raw, _, _ = net(replace(o_raw, agent_pos=pos, agent_supply=sup), x2)
    for t, t_raw in zip(_flat(ref_raw), _flat(out_raw)):
        assert torch.equal(t[:, keep], t_raw[:, keep])


def test_reset_state_zeroes_only_the_given_envs() -> None:
    x = torch.ones(4, 3, 2)
    for envs in ([1, 3], torch.tensor([1, 3]), torch.tensor([False, True, False, True])):
        y = LGTCNet.reset_state(x, envs)
        assert not y[[1, 3]].any() and y[[0, 2]].eq(1).all()
        assert x.eq(1).all()  # not in place


@pytest.mark.parametrize("head", HEADS)
@pytest.mark.parametrize("variant", VARIANTS)
def test_forward_sequence_matches_step_by_step(variant: str, head: str) -> None:
    gen = torch.Generator().manual_seed(2)
    net = net64(dataclasses.replace(ModelConfig(variant=variant), **SMALL), head)
    T, B, N, M = 6, 3, 5, 2
    steps = [random_obs(B, N, M, gen=gen, radius=0.9) for _ in range(T)]
    reset = torch.rand(T, B, generator=gen) < 0.3
    x0 = torch.rand(B, N, net.cfg.state_features, generator=gen, dtype=torch.float64) * 2 - 1
    out_seq, x_seq, aux_seq = net.forward_sequence(type(steps[0]).stack(steps), x0, reset)
    x = x0
    for t, o in enumerate(steps):
        x = LGTCNet.reset_state(x, reset[t])
        out, x, aux = net(o, x)
        for a, b in zip(_flat(out), _flat(out_seq)):
            assert torch.allclose(a, b[t], atol=1e-12)
        assert torch.allclose(aux.xi, aux_seq.xi[t], atol=1e-12)
        assert torch.equal(aux.selected, aux_seq.selected[t])
    assert torch.allclose(x, x_seq, atol=1e-12)


@pytest.mark.parametrize("variant", VARIANTS)
def test_frozen_inference_gives_identical_outputs(variant: str) -> None:
    gen = torch.Generator().manual_seed(3)
    torch.manual_seed(3)
    net = LGTCNet(ModelConfig(variant=variant))
    obs = random_obs(2, 6, 3, gen=gen, dtype=torch.float32)
    with torch.no_grad():
        ref, x_ref, _ = net(obs)
        with net.frozen():
            got, x_got, _ = net(obs)
    for a, b in zip(_flat(ref), _flat(got)):
        assert torch.equal(a, b)
    assert torch.equal(x_ref, x_got)
    assert net.cell is None or net.cell._frozen is None


def test_state_dependent_log_std() -> None:
    gen = torch.Generator().manual_seed(4)
    cfg = ModelConfig(log_std_mode="state", log_std_init=-1.0, **SMALL)
    net = net64(cfg)
    out, _, _ = net(random_obs(2, 4, 2, gen=gen))
    assert out.log_std.shape == (2, 4, 2)
    assert (out.log_std >= cfg.log_std_min).all() and (out.log_std <= cfg.log_std_max).all()
    assert torch.allclose(out.log_std, torch.full_like(out.log_std, -1.0), atol=0.1)


def test_clip_velocity_keeps_speed_within_limit() -> None:
    gen = torch.Generator().manual_seed(5)
    for dtype in (torch.float32, torch.float64):
        z = torch.randn(1000, 2, generator=gen, dtype=torch.float64).to(dtype) * 3
        z[0] = 0.0
        u = clip_velocity(z, 1.5)
        norm = torch.linalg.vector_norm(u, dim=-1)
        assert (norm <= 1.5).all() and torch.isfinite(u).all()
        inside = torch.linalg.vector_norm(z, dim=-1) < 1.4
        assert torch.equal(u[inside], z[inside])
        out = ~inside & (torch.linalg.vector_norm(z, dim=-1) > 1.5)
        cos = (u[out] * z[out]).sum(-1) / (norm[out] * torch.linalg.vector_norm(z[out], dim=-1))
        assert torch.allclose(cos, torch.ones_like(cos))
        assert torch.allclose(norm[out], torch.full_like(norm[out], 1.5), rtol=1e-5)


def test_config_defaults_and_validation() -> None:
    cfg = ModelConfig()
    assert (cfg.encoder, cfg.feat_dim, cfg.state_dim, cfg.hidden) == (
        "relative",
        32,
        32,
        (128, 128),
    )
    # y = [x (F), Xi P (G), Xi (d - p) (n), Nb (3 scales (n + 1) + n + 2), Delta (G), p (n)]
    assert cfg.output_dim == 32 + 32 + 2 + (3 * 3 + 4) + 32 + 2 and cfg.trunk_dim == 128
    assert cfg.hops_per_step == cfg.unfolds and cfg.state_features == 32
    paper = ModelConfig(encoder="paper", feat_dim=64, state_dim=64, hidden=(256, 256))
    assert paper.output_dim == 64 + 2 * 64 + 2 and paper.trunk_dim == 256
    ippo = ModelConfig(variant="ippo", encoder="paper", feat_dim=64)
    assert ippo.state_features == 0 and ippo.hops_per_step == 1 and ippo.output_dim == 130
    for kw in ({}, {"variant": "ippo"}, {"encoder": "paper"}, {"neighbor_scales": ()}):
        net = LGTCNet(ModelConfig(**kw))  # the readout is sized by output_dim
        assert net.trunk[0].in_features == net.cfg.output_dim
    bad = [
        {"variant": "mappo"},
        {"encoder": "absolute"},
        {"neighbor_scales": (0.1, 0.0)},
        {"attention_prior": 1},
        {"unfolds": 0},
        {"ode_step": 0.0},
        {"ode_step": float("inf")},
        {"feat_dim": 0},
        {"hidden": [256]},
        {"v_max": -1.0},
        {"log_std_init": 3.0},
        {"log_std_min": 2.0},
        {"activation": "gelu"},
        {"reg_sharpness": 0.0},
        {"reg_tau_margin": -1.0},
        {"unfolds": True},
        {"leak_dominates_coupling": 1},
    ]
    for kw in bad:
        with pytest.raises(ValueError, match="ModelConfig"):
            ModelConfig(**kw)
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.unfolds = 3  # type: ignore[misc]


def test_clip_velocity_of_a_huge_sample_is_at_the_limit_in_its_direction() -> None:
    z = torch.tensor([[1e20, 0.0], [-3e38, 3e38], [0.3, 0.4]], dtype=torch.float32)
    u = clip_velocity(z, 1.0)
    vm = 1.0 - 8.0 * torch.finfo(torch.float32).eps
    torch.testing.assert_close(u[0], torch.tensor([vm, 0.0]))
    torch.testing.assert_close(u[1], torch.tensor([-(0.5**0.5), 0.5**0.5]) * vm)
    assert torch.equal(u[2], z[2])  # inside the ball: unchanged, bit for bit
