"""VDN and QMIX mixers: the sum, monotonicity, masked agents, the global state."""

from __future__ import annotations

import pytest
import torch

from lgtc.algos.mixers import QMixer, VDNMixer, global_state, make_mixer, state_dim
from lgtc.env import EnvConfig, ResourceEnv


def _random_qmix(N: int, D: int, seed: int) -> QMixer:
    torch.manual_seed(seed)
    mix = QMixer(N, D, (32, 32), 16).double()
    with torch.no_grad():  # wider than the default init, so that signs of h(s) vary a lot
        for p in mix.parameters():
            p.mul_(3.0)
    return mix


def test_vdn_total_is_the_sum_of_active_agents_values():
    gen = torch.Generator().manual_seed(0)
    q = torch.randn(7, 5, generator=gen, dtype=torch.float64)
    mask = torch.rand(7, 5, generator=gen) < 0.7
    tot = VDNMixer()(q, None, mask)
    assert torch.allclose(tot, torch.tensor([sum(q[b, i] for i in range(5) if mask[b, i]) for b in range(7)], dtype=torch.float64))  # fmt: skip
    assert torch.equal(VDNMixer()(q, None, torch.ones_like(mask)), q.sum(-1))


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_qmix_is_monotonic_in_every_agents_value(seed):
    N, D, B = 6, 11, 64
    gen = torch.Generator().manual_seed(seed)
    mix = _random_qmix(N, D, seed)
    state = 2 * torch.randn(B, D, generator=gen, dtype=torch.float64)
    q = (5 * torch.randn(B, N, generator=gen, dtype=torch.float64)).requires_grad_(True)
    mask = torch.ones(B, N, dtype=torch.bool)
    tot = mix(q, state, mask)
    assert tot.shape == (B,)
    (grad,) = torch.autograd.grad(tot.sum(), q)
    assert (grad >= 0).all()
    assert (grad > 0).float().mean() > 0.5  # not trivially zero
    # a finite increase of one agent's value never lowers the total
    for i in range(N):
        bumped = q.detach().clone()
        bumped[:, i] += 0.7
        assert (mix(bumped, state, mask) >= tot.detach() - 1e-12).all()


def test_qmix_ignores_masked_agents():
    N, D, B = 5, 9, 32
    gen = torch.Generator().manual_seed(3)
    mix = _random_qmix(N, D, 3)
    state = torch.randn(B, D, generator=gen, dtype=torch.float64)
    mask = torch.rand(B, N, generator=gen) < 0.6
    mask[:, 0] = False  # agent 0 always disabled
    q = torch.randn(B, N, generator=gen, dtype=torch.float64).requires_grad_(True)
    tot = mix(q, state, mask)
    (grad,) = torch.autograd.grad(tot.sum(), q)
    assert torch.equal(grad[~mask], torch.zeros_like(grad[~mask]))
    q2 = q.detach().clone()
    q2[~mask] = 1e3 * torch.randn(int((~mask).sum()), generator=gen, dtype=torch.float64)
    assert torch.equal(mix(q2, state, mask), tot.detach())
    with pytest.raises(ValueError, match="N=5"):
        mix(q[:, :4], state, mask[:, :4])


def test_global_state_of_the_environment():
    cfg = EnvConfig(n_agents=4, n_consumers=2, n_kinds=2, kinds_per_consumer=1)
    env = ResourceEnv(cfg, batch_size=3, seed=0)
    obs = env.observe()
    s = global_state(obs)
    assert s.shape == (3, state_dim(cfg))
    env.active[1, 2] = False
    s2 = global_state(env.observe())
    N, per = cfg.n_agents, cfg.dim
    assert torch.equal(s2[0], s[0])
    assert (s2[1, 2 * per : 3 * per] == 0).all()  # disabled agent's position is hidden
    assert s2[1, N * (cfg.dim + cfg.n_kinds) + 2] == 0  # and its active flag is 0
    assert isinstance(make_mixer("vdn", cfg), VDNMixer)
    assert isinstance(make_mixer("qmix", cfg), QMixer)
    with pytest.raises(ValueError, match="accepted values"):
        make_mixer("qtran", cfg)
