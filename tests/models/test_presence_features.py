"""``ModelConfig.presence_features`` (issue 21): the agents at a consumer other than i, and the
switch."""

from __future__ import annotations

import pytest
import torch

from lgtc.env import EnvConfig, ResourceEnv
from lgtc.models import LGTCNet, ModelConfig
from lgtc.models.relative import others_present, pair_at


def test_others_present_leaves_the_agent_itself_out():
    cons = torch.tensor([[[0.0, 0.0], [1.0, 0.0]]])
    radius = torch.tensor([[0.15, 0.15]])
    p = torch.tensor([[[0.0, 0.0], [0.05, 0.0], [0.5, 0.0], [1.0, 0.0]]])
    active = torch.tensor([[True, True, True, False]])  # agent 3 is disabled
    dist = torch.linalg.vector_norm(cons.unsqueeze(1) - p.unsqueeze(2), dim=-1)  # [1, 4, 2]
    present = torch.tensor([[2.0, 0.0]])  # what the env counts: agents 0 and 1 at consumer 0
    o = others_present(present, pair_at(dist, radius, active))[0]
    # each of the two at consumer 0 sees one other there; the agent between sees both
    assert o.tolist() == [[1.0, 0.0], [1.0, 0.0], [2.0, 0.0], [2.0, 0.0]]
    view = torch.tensor([[[1, 0], [0, 1], [1, 0], [0, 1]]])  # each agent's consumer view
    at_v = pair_at(torch.gather(dist, 2, view), radius, active, view)
    ov = others_present(present, at_v, view)[0]
    assert ov.tolist() == [[0.0, 1.0], [1.0, 0.0], [0.0, 2.0], [2.0, 0.0]]


def test_the_switch_needs_the_presence_observation_and_the_relative_encoder():
    obs = ResourceEnv(EnvConfig(), batch_size=2, seed=0).observe()
    net = LGTCNet(ModelConfig(presence_features=True))
    with pytest.raises(ValueError, match="observe_presence=True"):
        net(obs, net.initial_state(2, obs.n_agents))
    pres = ResourceEnv(EnvConfig(observe_presence=True), batch_size=2, seed=0).observe()
    out, _, aux = net(pres, net.initial_state(2, pres.n_agents))
    assert torch.isfinite(out.mean).all() and aux.xi.shape == (2, pres.n_agents, 4)
    plain = LGTCNet(ModelConfig())  # the default network ignores the count
    a, b = plain(obs, plain.initial_state(2, 10))[0], plain(pres, plain.initial_state(2, 10))[0]
    assert torch.equal(a.mean, b.mean)
    with pytest.raises(ValueError, match="presence_features"):
        ModelConfig(presence_features=True, encoder="paper")


def test_the_count_reaches_the_attention_through_the_prior():
    env = ResourceEnv(EnvConfig(observe_presence=True), batch_size=1, seed=1)
    obs = env.observe()
    count = obs.consumer_present.clone()
    count[:, 0] += 3.0  # consumer 0 now held by others
    held = type(obs)(**{**obs.__dict__, "consumer_present": count})
    net = LGTCNet(ModelConfig(presence_features=True))
    with torch.no_grad():  # cut the MLP's reading of the count: only the prior is left
        net.pair_enc.pair_in.weight[:, -1] = 0.0
    x = net.initial_state(1, obs.n_agents)

    def xi(o):
        return net(o, x)[2].xi

    assert torch.equal(xi(obs), xi(held))  # prior at zero (its init): no reading
    with torch.no_grad():
        net.prior.weight[0, -1] = 5.0  # the 'nobody else holds m' cue
    assert not torch.allclose(xi(obs), xi(held))  # consumer 0 loses its cue
