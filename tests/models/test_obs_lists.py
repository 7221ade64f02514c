"""The observation's neighbour lists (``Obs.neighbors``, where the env's capped graph is found
on the grid) against the dense support: the same observations, graph and actions of the
network, the CBF filter, the heuristic and the auction, bit for bit."""

from __future__ import annotations

from dataclasses import replace

import pytest
import torch

from lgtc.control.auction_policy import AuctionPolicy
from lgtc.control.cbf import CBFFilter, SafePolicy
from lgtc.control.heuristic import NearestDemandHeuristic
from lgtc.env import EnvConfig, ResourceEnv
from lgtc.env.graph import pairwise_dist
from lgtc.env.obs import Obs
from lgtc.eval.policy import NetPolicy
from lgtc.models import LGTCNet, ModelConfig
from lgtc.models.graph import Neighbors, obs_support_view, support_view

N, M, K_NBR = 300, 75, 12


def _env(seed: int = 0, **kw) -> ResourceEnv:
    cfg = EnvConfig(n_agents=N, n_consumers=M, comm_max_neighbors=K_NBR, assign_solver="auto", **kw)
    env = ResourceEnv(cfg, batch_size=2, seed=seed)
    env.disable(5, torch.tensor([True, False]))
    env.disable(17)
    return env


def _dense(obs: Obs) -> Obs:
    """The same observation with its dense support only."""
    return replace(obs, S=obs.S.clone(), neighbors=None)


@pytest.mark.grid_kernel
def test_env_gives_lists_whose_matrix_is_the_dense_rule():
    env = _env()
    obs = env.observe()
    assert obs.neighbors is not None and obs.stored_S is None
    assert obs.neighbors.idx.shape == (2, N, K_NBR)
    dense = env.observe(pairwise_dist(env.pos, env.pos))  # the [B, N, N] distances' rule
    assert dense.neighbors is None
    assert torch.equal(obs.S, dense.S)  # built on this first read...
    assert obs.stored_S is not None  # ...and kept
    for name in ("agent_pos", "agent_supply", "consumer_pos", "consumer_demand", "active"):
        assert torch.equal(getattr(obs, name), getattr(dense, name))
    # the lists are those of the masked dense support (support_view's kernels)
    _, graph = support_view(dense.S, dense.active, "sparse")
    got_S, got = obs_support_view(env.observe(), "sparse")
    assert got_S is None and isinstance(graph, Neighbors)
    for a, b in zip(got, graph, strict=True):
        assert torch.equal(a, b)
    assert (obs.S[~obs.active] == 0).all() and (obs.S[:, :, 17] == 0).all()


@pytest.mark.grid_kernel
def test_map_index_and_stack_keep_the_lists():
    env = _env(1)
    obs = env.observe()
    one = obs.index(1)
    assert one.stored_S is None and torch.equal(one.S, obs.S[1:2])
    obs2 = env.step(torch.zeros(2, N, 2))[0]
    seq = Obs.stack([env.observe(), obs2])
    assert seq.stored_S is None and seq.neighbors.idx.shape == (2, 2, N, K_NBR)
    assert torch.equal(seq.S, torch.stack([obs.S, obs2.S]))
    mixed = Obs.stack([_dense(obs), obs2])  # a dense one: the dense matrices are stacked
    assert mixed.neighbors is None and torch.equal(mixed.S, seq.S)


@pytest.mark.parametrize("topk", [None, 8])
@pytest.mark.grid_kernel
def test_network_actions_and_aux_are_the_same(topk):
    env = _env(2)
    torch.manual_seed(0)
    net = LGTCNet(ModelConfig(n_kinds=env.cfg.n_kinds, consumer_topk=topk), "policy").eval()
    obs = env.observe()
    with torch.no_grad():
        out_l, x_l, aux_l = net(obs, net.initial_state(2, N))
        assert obs.stored_S is None  # the network did not form S
        out_d, x_d, aux_d = net(_dense(obs), net.initial_state(2, N))
    assert isinstance(aux_l.S, Neighbors)
    assert torch.equal(out_l.mean, out_d.mean) and torch.equal(x_l, x_d)
    assert torch.equal(aux_l.xi, aux_d.xi) and torch.equal(aux_l.degree, aux_d.degree)
    pol = NetPolicy(net)
    assert torch.equal(pol(env, env.observe()), pol(env, _dense(env.observe())))


@pytest.mark.grid_kernel
def test_a_listed_agent_made_inactive_falls_back_to_the_masked_matrix():
    env = _env(3)
    obs = env.observe()
    j = int(obs.neighbors.idx[0, 0, 0])
    act = obs.active.clone()
    act[0, j] = False
    obs = replace(obs, active=act)
    S, graph = obs_support_view(obs, "auto")
    ref_S, ref = support_view(obs.S.clone(), act, "auto")
    assert S is not None and torch.equal(S, ref_S)
    for a, b in zip(graph, ref, strict=True):
        assert torch.equal(a, b)


@pytest.mark.grid_kernel
def test_cbf_heuristic_and_auction_act_the_same():
    env = _env(4)
    obs = env.observe()
    heur = NearestDemandHeuristic(env.cfg)
    u_ref = heur(env, obs)
    assert torch.equal(u_ref, heur(env, _dense(obs)))
    cbf = CBFFilter()
    a = cbf.solve(obs.agent_pos, u_ref, obs.neighbors, obs.active)
    b = cbf.solve(obs.agent_pos, u_ref, obs.S, obs.active)
    assert torch.equal(a.u, b.u) and torch.equal(a.n_constraints, b.n_constraints)
    assert int(a.n_constraints.max()) > 0  # neighbours inside the pruning radius
    safe = SafePolicy(heur, cbf)
    fresh = env.observe()
    assert torch.equal(safe(env, fresh), safe(env, _dense(fresh)))
    auction = {f: AuctionPolicy(env.cfg) for f in ("lists", "dense")}
    obs_l, obs_d = env.observe(), _dense(env.observe())
    for _ in range(3):  # its inbox reads S (built from the lists)
        u_l, u_d = auction["lists"](env, obs_l), auction["dense"](env, obs_d)
        assert torch.equal(u_l, u_d)


def test_small_teams_keep_the_dense_support():
    env = ResourceEnv(EnvConfig(comm_max_neighbors=3), batch_size=2, seed=0)
    assert env.observe().neighbors is None
    assert env.step(torch.zeros(2, 10, 2))[0].neighbors is None


def test_without_the_kernel_the_env_keeps_the_capped_dense_support(monkeypatch):
    """On a CPU where the distance kernel is not torch's norm bit for bit the env takes no
    grid and gives no lists: the capped graph as a dense ``S`` (rows of at most the cap's
    neighbours, each weight ``1 / deg``), before and after a step."""
    import lgtc.env.graph as graph

    monkeypatch.setattr(graph, "_kernel_is_norm", lambda dtype: False)
    env = _env()
    for obs in (env.observe(), env.step(torch.zeros(2, N, 2))[0]):
        assert obs.neighbors is None
        deg = (obs.S > 0).sum(-1)
        assert int(deg.max()) == K_NBR  # a crowded team: full rows, never more
        rows = obs.S.sum(-1)[deg > 0]
        assert torch.allclose(rows, torch.ones_like(rows))
