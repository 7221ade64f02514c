"""The consensus auction (docs/auction.md): CBAA's convergence bound and its equality with the
sequential greedy allocation on random graphs, re-bidding after every kind of event, a lost
message, the batched policy equal to one ``AgentAuction`` per agent, bad configuration."""

from __future__ import annotations

import subprocess
import sys
from collections import deque

import numpy as np
import pytest
import torch

from lgtc.control.auction import (
    AgentAuction,
    AuctionConfig,
    Message,
    greedy_allocation,
    select_inbox,
)
from lgtc.control.auction_policy import AuctionPolicy, unpack
from lgtc.env import EnvConfig, ResourceEnv

# ---------------------------------------------------------------- a static graph, fixed bids


def random_graph(rng: np.random.Generator, n: int, radius: float) -> tuple[np.ndarray, int]:
    """A connected random geometric graph on ``n`` points of the unit square: ``(adjacency
    [n, n] bool, diameter in hops)``."""
    while True:
        p = rng.random((n, 2))
        adj = ((p[:, None] - p[None]) ** 2).sum(-1) <= radius**2
        np.fill_diagonal(adj, False)
        ecc = [bfs(adj, s) for s in range(n)]
        if all(e is not None for e in ecc):
            return adj, max(ecc)


def bfs(adj: np.ndarray, s: int) -> int | None:
    """Eccentricity of ``s`` (None: the graph is not connected)."""
    dist = {s: 0}
    q = deque([s])
    while q:
        u = q.popleft()
        for v in np.nonzero(adj[u])[0]:
            if int(v) not in dist:
                dist[int(v)] = dist[u] + 1
                q.append(int(v))
    return max(dist.values()) if len(dist) == len(adj) else None


def converged(agents: list[AgentAuction]) -> bool:
    """Every table holds the same winners and bids, and each winner claims its slot."""
    ref = agents[0]
    for a in agents:
        if not (np.array_equal(a.winner, ref.winner) and np.array_equal(a.bid, ref.bid)):
            return False
    return all(w < 0 or agents[w].claim == lot for lot, w in enumerate(ref.winner))


def run_rounds(agents, adj, bids, ticks, drop=None, open_=None, revalued=None) -> int | None:
    """``ticks`` rounds on fixed ``bids [N, L]`` over ``adj``; ``drop(t, i, j)``: the message
    from j to i is lost at tick t. Returns the first tick after which the tables are
    converged (None: never)."""
    L = bids.shape[1]
    open_ = np.ones(L, bool) if open_ is None else open_
    first = None
    for t in range(ticks):
        msgs = [a.message() for a in agents]
        for i, a in enumerate(agents):
            inbox = [msgs[j] for j in np.nonzero(adj[i])[0] if drop is None or not drop(t, i, j)]
            a.round(bids[i], open_, False, inbox)
        if first is None and converged(agents):
            first = t + 1
    return first


@pytest.mark.parametrize("seed", range(12))
def test_fixed_bids_converge_within_the_bound_to_the_sequential_greedy_allocation(seed):
    rng = np.random.default_rng(seed)
    n, L = int(rng.integers(4, 14)), int(rng.integers(3, 12))
    adj, diam = random_graph(rng, n, 0.35)
    bids = rng.integers(1, 1000, (n, L)) * (rng.random((n, L)) < 0.7)  # some slots unwanted
    cfg = AuctionConfig(slots_per_kind=1, inbox_size=None, bid_timeout_ticks=50)
    agents = [AgentAuction(i, L, 1, cfg) for i in range(n)]
    first = run_rounds(agents, adj, bids, diam * min(n, L) + 5)
    assert first is not None and first <= diam * min(n, L)  # CBAA: diameter x tasks
    claims = np.array([a.claim for a in agents])
    assert np.array_equal(claims, greedy_allocation(bids))
    assert run_rounds(agents, adj, bids, 5) == 1  # and it stays there


def test_ties_go_to_the_lower_agent_index():
    adj = ~np.eye(3, dtype=bool)
    bids = np.array([[5, 0], [5, 0], [5, 0]])
    agents = [AgentAuction(i, 2, 1, AuctionConfig(slots_per_kind=1)) for i in range(3)]
    run_rounds(agents, adj, bids, 4)
    assert [a.claim for a in agents] == [0, -1, -1]
    assert list(agents[2].winner) == [0, -1]


def test_a_lost_message_delays_but_the_tables_converge_once_messages_flow():
    rng = np.random.default_rng(7)
    adj, diam = random_graph(rng, 10, 0.4)
    bids = rng.integers(1, 1000, (10, 6))
    cfg = AuctionConfig(slots_per_kind=1, inbox_size=None, bid_timeout_ticks=60)

    def lossy(t, i, j):  # the first 8 ticks: every message to agent 0, and a third at random
        return t < 8 and (i == 0 or (t * 31 + i * 7 + j) % 3 == 0)

    agents = [AgentAuction(i, 6, 1, cfg) for i in range(10)]
    first = run_rounds(agents, adj, bids, 8 + diam * 6 + 5, drop=lossy)
    assert first is not None and converged(agents)
    assert np.array_equal([a.claim for a in agents], greedy_allocation(bids))


# ---------------------------------------------------------------- events, through ``tick``

CFG1 = AuctionConfig(slots_per_kind=1, inbox_size=None, bid_timeout_ticks=5)


def team_ticks(agents, pos, supply, cpos, demand, ticks, alive=None) -> list[int]:
    """``ticks`` ticks of a complete graph of the ``alive`` agents; their won consumers."""
    alive = list(range(len(agents))) if alive is None else alive
    msgs = {i: None for i in alive}
    won = {}
    for _ in range(ticks):
        out = {}
        for i in alive:
            inbox = [m for j, m in msgs.items() if j != i and m is not None]
            won[i], out[i] = agents[i].tick(pos[i], supply[i], cpos, demand, inbox)
        msgs = out
    return [won.get(i, -1) for i in range(len(agents))]


def two_consumers():
    """Consumer 0 at (0, 0), consumer 1 at (1, 0), both wanting kind 0; agents on the line."""
    pos = np.array([[0.1, 0.0], [0.3, 0.0], [0.9, 0.0]])
    supply = np.array([[1.0], [1.0], [1.0]])
    cpos = np.array([[0.0, 0.0], [1.0, 0.0]])
    demand = np.array([[0.8], [0.8]])
    return pos, supply, cpos, demand


def test_rebid_when_a_consumer_is_served():
    pos, supply, cpos, demand = two_consumers()
    agents = [AgentAuction(i, 2, 1, CFG1) for i in range(3)]
    assert team_ticks(agents, pos, supply, cpos, demand, 6) == [0, -1, 1]
    demand[1] = 0.0  # consumer 1 served: its winner releases, the idle agent 1 stays idle
    assert team_ticks(agents, pos, supply, cpos, demand, 1) == [0, -1, -1]
    demand[0] = 0.0
    demand[1] = 0.5  # new demand at 1: the nearest free agent takes it
    assert team_ticks(agents, pos, supply, cpos, demand, 4) == [-1, -1, 1]


def test_rebid_when_the_winners_supply_drains():
    pos, supply, cpos, demand = two_consumers()
    agents = [AgentAuction(i, 2, 1, CFG1) for i in range(3)]
    team_ticks(agents, pos, supply, cpos, demand, 6)
    supply[0] = 0.0  # agent 0 drained: consumer 0 goes to agent 1
    assert team_ticks(agents, pos, supply, cpos, demand, 4) == [-1, 0, 1]


def test_a_vanished_agents_bids_time_out_then_the_slot_is_rebid():
    pos, supply, cpos, demand = two_consumers()
    agents = [AgentAuction(i, 2, 1, CFG1) for i in range(3)]
    team_ticks(agents, pos, supply, cpos, demand, 6)
    won = team_ticks(agents, pos, supply, cpos, demand, CFG1.bid_timeout_ticks - 1, [1, 2])
    assert won == [-1, -1, 1] and agents[1].winner[0] == 0  # within the timeout: still 0's
    won = team_ticks(agents, pos, supply, cpos, demand, 2, [1, 2])
    assert won == [-1, 0, 1] and agents[2].winner[0] == 1


def test_a_joining_agent_outbids_and_the_old_winner_releases():
    pos, supply, cpos, demand = two_consumers()
    agents = [AgentAuction(i, 2, 1, CFG1) for i in range(3)]
    team_ticks(agents, pos, supply, cpos, demand, 6, [1, 2])
    assert [a.claim for a in agents] == [-1, 0, 1]
    assert team_ticks(agents, pos, supply, cpos, demand, 4) == [0, -1, 1]  # 0 is nearer


def test_rebid_when_demand_grows_or_changes_kind():
    pos, supply, cpos, demand = two_consumers()
    supply = np.array([[1.0, 0.0], [0.0, 1.0], [1.0, 0.0]])
    demand = np.array([[0.8, 0.0], [0.8, 0.0]])
    agents = [AgentAuction(i, 2, 2, CFG1) for i in range(3)]
    assert team_ticks(agents, pos, supply, cpos, demand, 6) == [0, -1, 1]
    demand[1, 1] = 0.6  # consumer 1 now wants kind 1 too: agent 1 goes
    assert team_ticks(agents, pos, supply, cpos, demand, 4) == [0, 1, 1]
    demand[0, 0] = 0.1  # the value of agent 0's slot fell by more than revalue_tol: re-bid
    agents[0].tick(pos[0], supply[0], cpos, demand, [])
    assert agents[0].claim_value == pytest.approx(0.1)


def test_several_agents_per_kind_where_one_does_not_cover_the_demand():
    pos = np.array([[0.1, 0.0], [0.2, 0.0], [0.3, 0.0]])
    supply = np.array([[0.5], [0.5], [0.5]])
    agents = [
        AgentAuction(i, 1, 1, AuctionConfig(slots_per_kind=3, inbox_size=None)) for i in range(3)
    ]
    won = team_ticks(agents, pos, supply, np.zeros((1, 2)), np.array([[0.8]]), 8)
    assert won == [0, 0, -1]  # the second agent's value 0.3, the third's nothing
    assert [a.claim for a in agents] == [0, 1, -1]


def test_select_inbox_keeps_the_nearest_ties_to_the_lower_index():
    z = np.zeros(1, np.int64)
    msgs = [
        Message(j, np.array([d, 0.0]), z, z - 1, z)
        for j, d in ((5, 0.3), (2, 0.3), (9, 0.1), (1, 0.5))
    ]
    assert [m.sender for m in select_inbox(np.zeros(2), msgs, 2)] == [9, 2]


def test_message_round_trips_through_bytes_and_dicts():
    m = Message(3, np.array([0.25, -0.5]), np.array([7, 0, 2**40]), np.array([3, -1, 0]),
                np.array([0, 0, 4]))  # fmt: skip
    for back in (Message.from_bytes(m.to_bytes()), Message.from_dict(m.to_dict())):
        assert back.sender == 3 and np.array_equal(back.pos, m.pos)
        for f in ("bid", "winner", "age"):
            assert np.array_equal(getattr(back, f), getattr(m, f))
    with pytest.raises(ValueError, match="expected"):
        Message.from_bytes(m.to_bytes()[:-1])


@pytest.mark.parametrize(
    ("field", "value", "accepted"),
    [
        ("slots_per_kind", 0, "None or integers >= 1"),
        ("travel_weight", -1.0, "finite numbers >= 0"),
        ("bid_timeout_ticks", 255, r"integers in \[1, 254\]"),
        ("inbox_size", 0, "None or integers >= 1"),
        ("revalue_tol", float("nan"), "finite numbers >= 0"),
        ("park_radius", 1.0, r"numbers in \[0, 1\)"),
        ("gain", 0, "finite numbers > 0"),
    ],
)
def test_bad_configuration_names_the_field_and_the_accepted_values(field, value, accepted):
    with pytest.raises(
        ValueError, match=rf"AuctionConfig\.{field}=.*accepted values are {accepted}"
    ):
        AuctionConfig(**{field: value})


def test_the_default_slots_come_from_the_team_sizes():
    assert AuctionConfig().resolved(10, 4, 4).slots_per_kind == 2
    assert AuctionConfig().resolved(40, 4, 4).slots_per_kind == 5
    assert AuctionConfig(slots_per_kind=3).resolved(40, 4, 4).slots_per_kind == 3
    with pytest.raises(ValueError, match=r"AuctionConfig.slots_per_kind=None.*resolved"):
        AgentAuction(0, 4, 4, AuctionConfig())


def test_the_policys_gain_must_not_overshoot():
    with pytest.raises(ValueError, match=r"AuctionConfig.gain.*1/dt = 20"):
        AuctionPolicy(EnvConfig(), AuctionConfig(gain=25.0))


def test_the_per_agent_core_imports_without_torch():
    code = "import sys, lgtc.control.auction; assert 'torch' not in sys.modules, 'torch'"
    subprocess.run([sys.executable, "-c", code], check=True)


# ---------------------------------------------------------------- batched == per agent


def _agent_inputs(pol: AuctionPolicy, env: ResourceEnv, obs, b: int):
    """What each agent of environment ``b`` knows (float64 numpy)."""
    dem = pol.demand(env, obs)[b].numpy()
    f = lambda t: t[b].double().cpu().numpy()  # noqa: E731
    return f(obs.agent_pos), f(obs.agent_supply), f(obs.consumer_pos), dem


def test_the_batched_policy_equals_one_agent_auction_per_agent():
    ev = {"event_kinds": ("loss", "join", "demand"), "event_prob": 1.0, "event_window": (0.1, 0.3)}
    env_cfg = EnvConfig(n_agents=12, n_consumers=4, max_steps=60, **ev)
    cfg = AuctionConfig(inbox_size=4, bid_timeout_ticks=6).resolved(12, 4, env_cfg.n_kinds)
    env = ResourceEnv(env_cfg, batch_size=3, dtype=torch.float64, seed=5)
    pol = AuctionPolicy(env_cfg, cfg)
    K, B, N = env_cfg.n_kinds, 3, 12
    agents = [[None] * N for _ in range(B)]
    msgs = [[None] * N for _ in range(B)]
    obs, changed = env.observe(), 0
    for _ in range(60):
        nxt_msgs = [[None] * N for _ in range(B)]
        for b in range(B):
            pos, sup, cpos, dem = _agent_inputs(pol, env, obs, b)
            S = obs.S[b].cpu().numpy()
            for i in range(N):
                if not bool(obs.active[b, i]):
                    agents[b][i] = None
                    continue
                if agents[b][i] is None or int(env.steps[b]) == 0:
                    agents[b][i] = AgentAuction(i, env_cfg.n_consumers, K, cfg)
                box = [msgs[b][j] for j in np.nonzero(S[i] > 0)[0] if msgs[b][j] is not None]
                _, nxt_msgs[b][i] = agents[b][i].tick(pos[i], sup[i], cpos, dem, box)
        before = pol.claim.clone() if pol.word is not None else None
        u = pol(env, obs)
        changed += int(before is not None and (pol.claim != before).any())
        for b in range(B):
            bid, win, age = (t[b].numpy() for t in unpack(pol.word))
            for i in range(N):
                a = agents[b][i]
                if a is None:
                    continue
                assert pol.claim[b, i] == a.claim, (b, i)
                assert np.array_equal(win[i], a.winner) and np.array_equal(bid[i], a.bid)
                assert np.array_equal(age[i], a.age)
        msgs = nxt_msgs
        obs, *_ = env.step(u)
    assert changed >= 3  # the events made the team re-bid
    assert bool(env.event_done.all())


def test_the_batched_policy_is_deterministic_and_converges_on_a_static_demand():
    # persistent kinds only: the demand allocated (de0) does not change, so the tables agree
    # from some tick on (released claims' copies far away die within bid_timeout_ticks)
    env_cfg = EnvConfig(n_agents=10, n_consumers=4, max_steps=60, modes=(1, 1, 1, 1))
    runs = []
    for _ in range(2):
        env = ResourceEnv(env_cfg, batch_size=2, seed=3)
        pol, obs, acts, agreed = AuctionPolicy(env_cfg), env.observe(), [], []
        for _ in range(60):
            u = pol(env, obs)
            assert torch.equal(u[pol.claim < 0], torch.zeros_like(u[pol.claim < 0]))
            assert (u.norm(dim=-1) <= env_cfg.v_max + 1e-6).all()
            acts.append(u)
            agreed.append(pol.agreed(obs.active))
            obs, *_ = env.step(u)
        agreed = torch.stack(agreed)  # [T, B]
        assert bool(agreed[-(60 - 1 - pol.cfg.bid_timeout_ticks) :].all())
        assert not bool(agreed[0].any())  # the first bids conflict
        runs.append(torch.stack(acts))
    assert torch.equal(runs[0], runs[1])
