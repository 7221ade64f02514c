"""``ModelConfig.claim_features`` (issue 21): one more message round, each agent's bids for
the consumers, read by its neighbours as a one-round auction."""

from __future__ import annotations

from dataclasses import replace

import pytest
import torch

from lgtc.env import EnvConfig, ResourceEnv
from lgtc.models import LGTCNet, ModelConfig
from lgtc.models.graph import neighbors_of
from lgtc.models.relative import claim_cues, neighbour_best_bid

# a chain 0 - 1 - 2 and agent 3 alone; rows are D^-1 A
S = torch.tensor([[[0.0, 1.0, 0.0, 0.0], [0.5, 0.0, 0.5, 0.0], [0.0, 1.0, 0.0, 0.0], [0.0] * 4]])
BID = torch.tensor([[[1.0, -2.0], [3.0, 0.5], [-1.0, 4.0], [9.0, 9.0]]])  # [B, N, M]


def test_best_bid_is_the_neighbours_max_by_hand_dense_and_on_lists():
    best, heard = neighbour_best_bid(BID, S)
    assert best[0].tolist() == [[3.0, 0.5], [1.0, 4.0], [3.0, 0.5], [0.0, 0.0]]
    assert heard[0].tolist() == [[True, True]] * 3 + [[False, False]]
    b2, h2 = neighbour_best_bid(BID, neighbors_of(S))
    assert torch.equal(b2, best) and torch.equal(h2, heard)
    cues = claim_cues(BID, best, heard)[0]  # [N, M, 2]: lead, outbid
    assert cues[0, 0].tolist() == pytest.approx([torch.tanh(torch.tensor(-2.0)).item(), 1.0])
    assert cues[1, 0].tolist() == pytest.approx([torch.tanh(torch.tensor(2.0)).item(), 0.0])
    assert cues[3].tolist() == [[1.0, 0.0], [1.0, 0.0]]  # nobody to outbid the lone agent


def test_best_bid_on_consumer_views_counts_only_what_was_sent():
    # 3 consumers; each agent bids on its two-consumer view only
    view = torch.tensor([[[0, 1], [1, 2], [2, 0], [0, 1]]])
    bid = torch.tensor([[[1.0, 2.0], [5.0, 6.0], [7.0, 8.0], [0.0, 0.0]]])
    with pytest.raises(ValueError, match="n_consumers"):
        neighbour_best_bid(bid, S, view)
    best, heard = neighbour_best_bid(bid, S, view, 3)
    # agent 0 (view 0, 1) hears agent 1 only, who bid 5 on consumer 1 and nothing on 0
    assert best[0, 0].tolist() == [0.0, 5.0] and heard[0, 0].tolist() == [False, True]
    # agent 1 (view 1, 2) hears agent 0 (2 on consumer 1) and agent 2 (7 on consumer 2)
    assert best[0, 1].tolist() == [2.0, 7.0] and heard[0, 1].all()


def _scene(net_kw: dict):
    env = ResourceEnv(EnvConfig(observe_presence=True), batch_size=1, seed=3)
    obs = env.observe()
    c0 = obs.consumer_pos[0, 0]
    pos = torch.full_like(obs.agent_pos, 0.0) + torch.linspace(-0.9, 0.9, 10).view(1, 10, 1)
    pos[0, 0], pos[0, 1] = c0 + torch.tensor([0.05, 0.0]), c0 + torch.tensor([0.3, 0.0])
    S2 = torch.zeros_like(obs.S)
    S2[0, 0, 1] = S2[0, 1, 0] = 1.0  # agents 0 and 1 are neighbours, the rest alone
    obs = replace(obs, agent_pos=pos, S=S2)
    net = LGTCNet(ModelConfig(presence_features=True, claim_features=True, **net_kw))
    return obs, net


@pytest.mark.parametrize("variant", ["lgtc", "ippo"])
def test_the_farther_neighbour_is_outbid_and_drops_the_consumer(variant):
    obs, net = _scene({"variant": variant})
    G = net.cfg.feat_dim
    with torch.no_grad():
        net.bid.weight.zero_()
        net.bid.weight[0, 2 * G + 2] = -5.0  # bid on the distance cue: the nearer bids more
    x = net.initial_state(1, obs.n_agents)
    before = net(obs, x)[2].xi[0]
    with torch.no_grad():
        net.prior.weight[0, -1] = -10.0  # the 'outbid' cue
    after = net(obs, x)[2].xi[0]
    assert after[1, 0] < 0.1 * before[1, 0]  # agent 1 is farther from consumer 0: outbid
    assert after[0, 0] >= before[0, 0]  # agent 0 is not outbid there
    assert torch.equal(after[2:], before[2:])  # the lone agents hear no bids


def test_claim_network_replays_a_sequence_as_its_steps_and_needs_the_relative_encoder():
    env = ResourceEnv(EnvConfig(observe_presence=True), batch_size=2, seed=0)
    net = LGTCNet(ModelConfig(presence_features=True, claim_features=True))
    with torch.no_grad():
        net.bid.weight.normal_()
    obs0 = env.observe()
    env.step(torch.zeros(2, 10, 2) + 0.1)
    obs1 = env.observe()
    x = net.initial_state(2, 10)
    o0, x1, _ = net(obs0, x)
    o1, _, _ = net(obs1, x1)
    seq, _, _ = net.forward_sequence(type(obs0).stack([obs0, obs1]), x)
    assert torch.allclose(seq.mean[0], o0.mean, atol=1e-6)
    assert torch.allclose(seq.mean[1], o1.mean, atol=1e-6)
    o0.mean.sum().backward()
    assert net.bid.weight.grad.abs().sum() > 0  # the bids are learned through the auction
    with pytest.raises(ValueError, match="claim_features"):
        ModelConfig(claim_features=True, encoder="paper")
