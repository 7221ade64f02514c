"""``ModelConfig.coverage_features`` (issue 21): the spare delivery ``spare_im`` and the switch."""

from __future__ import annotations

import pytest
import torch

from lgtc.env import EnvConfig, ResourceEnv
from lgtc.models import LGTCNet, ModelConfig
from lgtc.models.relative import spare_delivery


def test_spare_delivery_tells_a_needed_agent_from_a_redundant_one():
    # one persistent kind; consumer 0 at x = 0 demands 1.0, consumer 1 at x = 1 demands 0.5
    cons = torch.tensor([[[0.0, 0.0], [1.0, 0.0]]])
    radius = torch.tensor([[0.15, 0.15]])
    de0 = torch.tensor([[[1.0], [0.5]]])
    pers = torch.ones(1, 1, 1)

    def spare(pos: list[float], sup: list[float]) -> torch.Tensor:
        p = torch.tensor([[[x, 0.0] for x in pos]])
        so = torch.tensor([[[s] for s in sup]])
        dist = torch.linalg.vector_norm(cons.unsqueeze(1) - p.unsqueeze(2), dim=-1)
        at = dist <= radius.unsqueeze(1)
        present = torch.einsum("bnm,bnk->bmk", at.float(), so)
        active = torch.ones(1, len(pos), dtype=torch.bool)
        return spare_delivery(so, dist, radius, active, de0, present, pers)[0, :, :, 0]

    s = spare([0.0, 0.05, 0.5], [0.6, 0.6, 0.3])  # two agents at consumer 0, one between
    # each of the two at 0 delivers 0.4 beyond the other; the third would deliver nothing at 0
    torch.testing.assert_close(s[:, 0], torch.tensor([0.4, 0.4, 0.0]))
    torch.testing.assert_close(s[:, 1], torch.tensor([0.5, 0.5, 0.3]))  # empty: min(so, de0)
    s = spare([0.0, 0.05, 0.02], [0.6, 0.6, 0.6])  # three at 0: each one is redundant
    torch.testing.assert_close(s[:, 0], torch.zeros(3))
    s = spare([0.0], [0.6])  # alone and covering: all of its supply is needed
    torch.testing.assert_close(s[:, 0], torch.tensor([0.6]))
    # an instantaneous kind has no spare delivery
    assert spare_delivery(
        torch.ones(1, 1, 1), torch.zeros(1, 1, 2), radius, torch.ones(1, 1, dtype=torch.bool),
        de0, torch.zeros(1, 2, 1), torch.zeros(1, 1, 1),
    ).abs().sum() == 0  # fmt: skip


def test_the_switch_needs_the_coverage_observation_and_the_relative_encoder():
    obs = ResourceEnv(EnvConfig(), batch_size=2, seed=0).observe()
    net = LGTCNet(ModelConfig(coverage_features=True))
    with pytest.raises(ValueError, match="observe_coverage=True"):
        net(obs, net.initial_state(2, obs.n_agents))
    cov = ResourceEnv(EnvConfig(observe_coverage=True), batch_size=2, seed=0).observe()
    out, _, aux = net(cov, net.initial_state(2, cov.n_agents))
    assert torch.isfinite(out.mean).all() and aux.xi.shape == (2, cov.n_agents, 4)
    # the default network ignores the added fields: the same outputs on both observations
    plain = LGTCNet(ModelConfig())
    a, b = plain(obs, plain.initial_state(2, 10))[0], plain(cov, plain.initial_state(2, 10))[0]
    assert torch.equal(a.mean, b.mean)
    with pytest.raises(ValueError, match="coverage_features"):
        ModelConfig(coverage_features=True, encoder="paper")


def test_the_spare_delivery_reaches_the_attention_through_the_prior():
    env = ResourceEnv(EnvConfig(observe_coverage=True), batch_size=1, seed=1)
    obs = env.observe()
    more = type(obs)(**{**obs.__dict__, "consumer_supply": obs.consumer_supply + 10.0})
    net = LGTCNet(ModelConfig(coverage_features=True))
    K = env.cfg.n_kinds
    with torch.no_grad():  # cut the MLP's reading of sp and spare: only the prior is left
        net.pair_enc.consumer_in.weight[:, 3 * K :] = 0.0
        net.pair_enc.pair_in.weight[:, -K:] = 0.0
    x = net.initial_state(1, obs.n_agents)

    def xi(o):
        return net(o, x)[2].xi

    assert torch.equal(xi(obs), xi(more))  # prior at zero (its init): no reading
    with torch.no_grad():
        net.prior.weight[0, -1] = 5.0  # the spare-sum cue
    assert not torch.allclose(xi(obs), xi(more))  # every consumer now has plenty: spare 0
