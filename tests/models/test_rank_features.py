"""``ModelConfig.rank_features`` (issue 21): whether an agent is the nearest carrier of a wanted
kind among its neighbours (``relative.carrier_rank``), and the switch."""

from __future__ import annotations

import pytest
import torch

from lgtc.env import EnvConfig, ResourceEnv
from lgtc.models import LGTCNet, ModelConfig
from lgtc.models.graph import normalized_adjacency
from lgtc.models.relative import carrier_rank


def test_carrier_rank_on_a_hand_made_line():
    # consumer 0 at x = 0 wants kind 0; consumer 1 at x = 1 wants kind 1
    cons = torch.tensor([[[0.0, 0.0], [1.0, 0.0]]])
    dem = torch.tensor([[[0.5, 0.0], [0.0, 0.5]]])
    pos = torch.tensor([[[0.2, 0.0], [0.4, 0.0], [0.3, 0.0], [0.9, 0.0]]])
    sup = torch.tensor([[[1.0, 0.0], [1.0, 0.0], [0.0, 1.0], [0.0, 1.0]]])
    S = normalized_adjacency(pos, 0.25)  # 0, 1 and 2 linked; 3 (0.5 from 1) alone
    r = carrier_rank(pos, sup, cons, dem, S)[0]  # [N, M, 2]
    first, closer = r[..., 0], torch.expm1(r[..., 1])
    # consumer 0: agents 0 and 1 carry kind 0; 0 is nearer; 1 sees 0 (a neighbour) closer
    torch.testing.assert_close(closer[:, 0], torch.tensor([0.0, 1.0, 1.0, 0.0]))
    assert first[:, 0].tolist() == [1.0, 0.0, 0.0, 0.0]  # 2 and 3 carry nothing it wants
    # consumer 1: agents 2 and 3 carry kind 1; 3 is nearest but nobody's neighbour; 2 (0.7
    # from it) is closer than 0 (0.8), not than 1 (0.6)
    torch.testing.assert_close(closer[:, 1], torch.tensor([1.0, 0.0, 0.0, 0.0]))
    assert first[:, 1].tolist() == [0.0, 0.0, 1.0, 1.0]
    # a consumer that wants nothing more: nobody is a carrier for it
    r2 = carrier_rank(pos, sup, cons, torch.zeros_like(dem), S)[0]
    assert r2.abs().sum() == 0


def test_carrier_rank_ignores_disabled_agents():
    env = ResourceEnv(EnvConfig(), batch_size=2, seed=3)
    obs = env.observe()
    net = LGTCNet(ModelConfig(rank_features=True))
    out, _, aux = net(obs, net.initial_state(2, obs.n_agents))
    assert torch.isfinite(out.mean).all() and aux.xi.shape == (2, 10, 4)
    env.disable(4)
    obs2 = env.observe()
    from lgtc.models.graph import mask_support

    S = mask_support(obs2.S, obs2.active)
    r = carrier_rank(obs2.agent_pos, obs2.agent_supply, obs2.consumer_pos,
                     obs2.consumer_demand, S)  # fmt: skip
    full = carrier_rank(obs2.agent_pos, obs2.agent_supply, obs2.consumer_pos,
                        obs2.consumer_demand, torch.ones_like(S))  # fmt: skip
    assert (r[..., 1] <= full[..., 1]).all()  # a masked agent is counted by nobody
    assert (S[:, :, 4] == 0).all()


def test_rank_features_change_the_network_and_are_validated():
    obs = ResourceEnv(EnvConfig(), batch_size=2, seed=0).observe()
    torch.manual_seed(0)
    net = LGTCNet(ModelConfig(rank_features=True, attention_prior=True))
    with torch.no_grad():
        net.prior.weight.zero_()
        net.prior.weight[0, -2] = 5.0  # the 'first' cue
    _, _, aux = net(obs, net.initial_state(2, 10))
    r = carrier_rank(obs.agent_pos, obs.agent_supply, obs.consumer_pos, obs.consumer_demand,
                     obs.S)  # fmt: skip
    # where an agent is the first carrier of exactly one consumer, the prior favours it
    one = r[..., 0].sum(-1) == 1
    picked = aux.xi.argmax(-1)
    first_of = r[..., 0].argmax(-1)
    assert one.any() and (picked[one] == first_of[one]).float().mean() > 0.5
    with pytest.raises(ValueError, match="rank_features"):
        ModelConfig(rank_features=True, encoder="paper")
