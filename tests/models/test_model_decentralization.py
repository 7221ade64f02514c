"""Decentralization: agent i's outputs depend only on agents within ``cfg.hops_per_step`` hops
per environment step (U unfolds for 'lgtc', 1 for 'ippo'); exact, in float64."""

from __future__ import annotations

import pytest
import torch
from lgtc_testkit import net64, path_positions, random_obs, replace

from lgtc.models import LGTCNet, ModelConfig, normalized_adjacency

N, SPACING, C = 9, 0.25, 0.3  # path graph: hops(i, j) = |i - j|


def _outputs(out) -> list[torch.Tensor]:
    return list(out) if isinstance(out, tuple) else [out]


def _agent0(net: LGTCNet, obs, x) -> list[torch.Tensor]:
    out, x_next, aux = net(obs, x)
    return [t[:, 0] for t in _outputs(out)] + [x_next[:, 0], aux.xi[:, 0]]


def _perturb(obs, x, j: int, gen: torch.Generator, move: bool = True):
    """Change everything about agent j: position (small move), supply, state."""
    pos = obs.agent_pos.clone()
    if move:
        pos[:, j, 1] += 0.03
    sup = obs.agent_supply.clone()
    sup[:, j] = torch.rand(sup.shape[-1], generator=gen, dtype=sup.dtype)
    x2 = x.clone()
    if x.shape[-1]:
        x2[:, j] = torch.rand(x.shape[-1], generator=gen, dtype=x.dtype) * 2 - 1
    return replace(obs, agent_pos=pos, agent_supply=sup, S=normalized_adjacency(pos, C)), x2


def _setup(cfg: ModelConfig, head: str, seed: int = 0):
    gen = torch.Generator().manual_seed(seed)
    net = net64(cfg, head, seed)
    pos = path_positions(N, SPACING)
    obs = random_obs(1, N, 3, gen=gen, pos=pos, radius=C)
    x = torch.rand(1, N, cfg.state_features, generator=gen, dtype=torch.float64) * 2 - 1
    return gen, net, obs, x


CASES = [
    ModelConfig(state_dim=8, feat_dim=8, hidden=(16,), unfolds=1, encoder="paper"),
    ModelConfig(state_dim=8, feat_dim=8, hidden=(16,), unfolds=2, encoder="paper"),
    ModelConfig(state_dim=8, feat_dim=8, hidden=(16,), unfolds=3, encoder="paper"),
    ModelConfig(feat_dim=8, hidden=(16,), variant="ippo", encoder="paper"),
    ModelConfig(state_dim=8, feat_dim=8, hidden=(16,), unfolds=1, encoder="relative"),
    ModelConfig(state_dim=8, feat_dim=8, hidden=(16,), unfolds=2, encoder="relative"),
    ModelConfig(feat_dim=8, hidden=(16,), variant="ippo", encoder="relative"),
]


@pytest.mark.parametrize("head", ["policy", "value", "vector_value"])
@pytest.mark.parametrize("cfg", CASES, ids=lambda c: f"{c.variant}-{c.encoder}-U{c.unfolds}")
def test_non_neighbours_beyond_hop_radius_do_not_matter(cfg: ModelConfig, head: str) -> None:
    gen, net, obs, x = _setup(cfg, head)
    hops = cfg.hops_per_step
    ref = _agent0(net, obs, x)
    for j in range(hops + 1, N):
        obs2, x2 = _perturb(obs, x, j, gen)
        got = _agent0(net, obs2, x2)
        for a, b in zip(ref, got):
            assert torch.equal(a, b), (j, hops)
    # the radius is tight: the agent exactly `hops` away does matter
    obs2, x2 = _perturb(obs, x, hops, gen, move=False)
    got = _agent0(net, obs2, x2)
    assert not all(torch.equal(a, b) for a, b in zip(ref, got))


def test_disabling_a_far_agent_does_not_matter() -> None:
    cfg = CASES[1]
    _, net, obs, x = _setup(cfg, "policy")
    ref = _agent0(net, obs, x)
    active = obs.active.clone()
    active[:, cfg.hops_per_step + 1] = False
    obs2 = replace(obs, active=active, S=normalized_adjacency(obs.agent_pos, C, active))
    for a, b in zip(ref, _agent0(net, obs2, x)):
        assert torch.equal(a, b)


def test_dependency_radius_grows_by_hops_per_step_over_steps() -> None:
    """Two environment steps with U = 1: agent 0 depends on agents up to 2 hops away."""
    cfg = CASES[0]
    gen, net, obs, x = _setup(cfg, "policy")

    def two_steps(o, x0):
        _, x1, _ = net(o, x0)
        return _agent0(net, o, x1)

    ref = two_steps(obs, x)
    for j in range(3, N):
        obs2, x2 = _perturb(obs, x, j, gen)
        for a, b in zip(ref, two_steps(obs2, x2)):
            assert torch.equal(a, b)
    obs2, x2 = _perturb(obs, x, 2, gen, move=False)
    assert not all(torch.equal(a, b) for a, b in zip(ref, two_steps(obs2, x2)))
