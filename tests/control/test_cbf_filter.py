"""The decentralized CBF safety filter: exactness, safety, locality of information."""

from __future__ import annotations

import numpy as np
import pytest
import qpsolvers
import torch
from ctl_helpers import F64, circle, make_env, min_pair_distance, rollout, separated

from lgtc.control import CBFConfig, CBFFilter, NearestDemandHeuristic, SafePolicy
from lgtc.control.cbf import project
from lgtc.control.common import p_control
from lgtc.env import EnvConfig, ResourceEnv
from lgtc.env.graph import adjacency
from lgtc.env.scenario import Scene


def simulate(pos: torch.Tensor, goal: torch.Tensor, cbf: CBFFilter, steps: int = 200):
    """Integrate p+ = p + dt u with u = filter(P control to goal); return (min dist, final)."""
    c = cbf.cfg
    act = torch.ones(pos.shape[:2], dtype=torch.bool)
    dmin = min_pair_distance(pos)
    for _ in range(steps):
        u_ref = p_control(pos, goal, 10.0, c.v_max)
        u = cbf.filter(pos, u_ref, adjacency(pos, c.comm_radius, act), act)
        assert float(u.norm(dim=-1).max()) <= c.v_max * (1 + 1e-12)
        pos = pos + c.dt * u
        dmin = min(dmin, min_pair_distance(pos))
    return dmin, pos


def test_unchanged_when_no_constraint_is_active():
    cbf = CBFFilter(CBFConfig())
    pos = torch.tensor([[[-0.5, -0.5], [0.5, 0.5], [-0.5, 0.5], [0.2, -0.1]]], dtype=torch.float32)
    u_ref = torch.tensor([[[0.3, 0.1], [-0.2, 0.4], [0.0, -0.99], [0.5, 0.5]]], dtype=torch.float32)
    graph = torch.ones(1, 4, 4)
    assert torch.equal(cbf.filter(pos, u_ref, graph), u_ref)
    # Close neighbours, but the commands separate them: constraints present, none active.
    pos = torch.tensor([[[-0.06, 0.0], [0.06, 0.0]]], dtype=F64)
    u_ref = torch.tensor([[[-0.7, 0.2], [0.6, -0.1]]], dtype=F64)
    res = cbf.solve(pos, u_ref, torch.ones(1, 2, 2))
    assert torch.equal(res.u, u_ref) and res.feasible.all()
    assert (res.n_constraints == 1).all()


def test_matches_a_reference_qp_solver():
    gen = torch.Generator().manual_seed(0)
    P, C = 400, 6
    a = torch.randn(P, C, 2, generator=gen, dtype=F64)
    x0 = 0.3 * torch.randn(P, 2, generator=gen, dtype=F64)
    b = (a * x0[:, None]).sum(-1) - 0.5 * torch.rand(P, C, generator=gen, dtype=F64)
    u_ref = 1.5 * torch.randn(P, 2, generator=gen, dtype=F64)
    u, ok = project(u_ref, a, b, 1.0, 1e-9)
    assert ((a * u[:, None]).sum(-1) >= b - 1e-9).all()
    assert (u.norm(dim=-1) <= 1 + 1e-9).all()
    # An inner 4000-gon of the unit disk: its QP optimum is feasible for ours, so ours costs
    # no more (up to the reference solver's tolerance).
    ang = np.linspace(0, 2 * np.pi, 4000, endpoint=False)
    D = np.stack([np.cos(ang), np.sin(ang)], 1)
    checked = 0
    for i in range(0, P, 4):
        G = np.vstack([-a[i].numpy(), D])
        h = np.concatenate([-b[i].numpy(), np.full(len(D), np.cos(np.pi / 4000))])
        x = qpsolvers.solve_qp(np.eye(2), -u_ref[i].numpy(), G, h, solver="daqp")
        if x is None:
            continue
        assert bool(ok[i])
        mine = float(((u[i] - u_ref[i]) ** 2).sum())
        assert mine <= float(((x - u_ref[i].numpy()) ** 2).sum()) + 1e-5
        checked += 1
    assert checked > 50


@pytest.mark.parametrize("n", [2, 8])
def test_agents_commanded_into_each_other_keep_the_safe_distance(n):
    cbf = CBFFilter(CBFConfig())
    start = circle(n, 0.8)[None]
    dmin, _ = simulate(start, -start, cbf)
    assert dmin >= cbf.cfg.safe_distance - 1e-9


def test_three_dimensional_head_on():
    cbf = CBFFilter(CBFConfig())
    start = torch.tensor([[[-0.6, 0.0, 0.1], [0.6, 0.0, 0.1], [0.0, 0.6, -0.1]]], dtype=F64)
    goal = torch.tensor([[[0.6, 0.0, 0.1], [-0.6, 0.0, 0.1], [0.0, -0.6, -0.1]]], dtype=F64)
    dmin, _ = simulate(start, goal, cbf, steps=80)
    assert dmin >= cbf.cfg.safe_distance - 1e-9


def test_uses_no_information_from_non_neighbours():
    cfg = CBFConfig(comm_radius=0.5)
    cbf = CBFFilter(cfg)
    pos = torch.tensor(
        [[[0.0, 0.0], [0.12, 0.02], [0.05, 0.3], [0.9, 0.9], [-0.9, 0.8], [0.95, -0.95]]],
        dtype=F64,
    )
    u_ref = torch.tensor(
        [[[1.0, 0.0], [-1.0, 0.0], [0.0, -1.0], [0.3, 0.3], [0.1, 0.0], [0.9, 0.0]]], dtype=F64
    )
    act = torch.ones(1, 6, dtype=torch.bool)
    base = cbf.filter(pos, u_ref, adjacency(pos, cfg.comm_radius, act), act)
    # Agents 3..5 are not neighbours of 0..2: move them (closer together, which changes the
    # number of constraints in the batch) and change their commands.
    pos2, u2 = pos.clone(), u_ref.clone()
    pos2[0, 3:] = torch.tensor([[0.8, -0.5], [0.85, -0.45], [0.8, -0.4]], dtype=F64)
    u2[0, 3:] = torch.tensor([[0.0, 1.0], [-1.0, 0.0], [0.5, -0.5]], dtype=F64)
    adj2 = adjacency(pos2, cfg.comm_radius, act)
    assert not adj2[0, :3, 3:].any()
    out = cbf.filter(pos2, u2, adj2, act)
    assert torch.equal(out[0, :3], base[0, :3])
    assert not torch.equal(base[0, :3], u_ref[0, :3])  # the filter did act on 0..2


def test_safe_policy_wraps_a_policy_in_the_env():
    cfg = EnvConfig(n_agents=20, n_consumers=4, max_steps=120)
    gen = torch.Generator().manual_seed(5)
    ref = ResourceEnv(cfg, batch_size=4, dtype=F64, seed=5)
    sc = Scene(separated(gen, 4, 20, 0.12), ref.supply, ref.consumer_pos, ref.demand0, ref.radius)
    env = make_env(cfg, sc)
    cbf = CBFFilter(CBFConfig.from_env(cfg))
    out = rollout(env, SafePolicy(NearestDemandHeuristic(cfg), cbf))
    assert out["dmin"] >= cbf.cfg.safe_distance - 1e-6
    assert int(env.collisions.sum()) == 0
    assert out["vmax"] <= cfg.v_max * (1 + 1e-9)
    assert float(out["info"]["demand_satisfied"].mean()) > 0.3  # it still does the task


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"gamma": 30.0}, "gamma"),
        ({"safe_distance": -0.1}, "safe_distance"),
        ({"comm_radius": 0.2}, "comm_radius"),
        ({"arena": 0.0}, "arena"),
        ({"v_max": float("nan")}, "v_max"),
    ],
)
def test_bad_config_names_the_field(kwargs, field):
    with pytest.raises(ValueError, match=field):
        CBFConfig(**kwargs)


def test_bad_shapes_raise():
    cbf = CBFFilter()
    pos = torch.zeros(1, 3, 2)
    with pytest.raises(ValueError, match="u_ref"):
        cbf.filter(pos, torch.zeros(1, 3, 3), torch.zeros(1, 3, 3))
    with pytest.raises(ValueError, match="graph"):
        cbf.filter(pos, torch.zeros(1, 3, 2), torch.zeros(1, 2, 2))


def _lag_step(p, v, u, tau: float, dt: float):
    """One tick of the first-order velocity loop v' = (u - v) / tau with u held, exactly."""
    a = np.exp(-dt / tau)
    return p + dt * u + tau * (1 - a) * (v - u), u + a * (v - u)


def test_stopping_point_of_a_velocity_lag_is_a_single_integrator():
    """z = p + tau v moves by dt u per tick with u held, whatever v is (docs/deploy.md §4)."""
    from lgtc.control.cbf import stopping_point

    rng = np.random.default_rng(0)
    p, v = rng.normal(size=(5, 2)), rng.normal(size=(5, 2))
    for _ in range(20):
        u = rng.uniform(-1, 1, size=(5, 2))
        z = stopping_point(p, v, 0.2)
        p, v = _lag_step(p, v, u, 0.2, 0.05)
        np.testing.assert_allclose(stopping_point(p, v, 0.2), z + 0.05 * u, atol=1e-12)


@pytest.mark.parametrize("lag", [True, False])
def test_head_on_with_velocity_lag_keeps_the_distance_only_on_stopping_points(lag):
    """Two robots with a 0.2 s velocity lag fly head-on at v_max. Filtering the stopping
    points keeps every tick's distance >= d_s (the pair stays on one line, where the
    positions are a weighted average of past stopping points on the same side: exact); the
    single-integrator filter on the positions lets them close to well inside d_s."""
    from lgtc.control.cbf import stopping_point

    tau, c = 0.2, CBFConfig(arena=None)
    cbf = CBFFilter(c)
    p = np.array([[-0.6, 0.0], [0.6, 0.0]])
    v = np.zeros((2, 2))
    dmin = np.inf
    for _ in range(80):
        u_ref = torch.tensor([[[1.0, 0.0], [-1.0, 0.0]]], dtype=F64)
        q = stopping_point(p, v, tau) if lag else p
        u = cbf.filter(torch.tensor(q, dtype=F64)[None], u_ref, torch.ones(1, 2, 2, dtype=F64))[
            0
        ].numpy()
        for _k in range(10):  # the continuous lag, 10 sub-steps per tick
            p, v = _lag_step(p, v, u, tau, c.dt / 10)
            dmin = min(dmin, float(np.linalg.norm(p[0] - p[1])))
    if lag:
        assert dmin >= c.safe_distance * (1 - 1e-9)
        assert dmin < c.safe_distance + 0.02  # and they did come close
    else:
        assert dmin < 0.8 * c.safe_distance


@pytest.mark.parametrize("n_agents", [40, 300])  # the dense path and the grid's close pairs
def test_filter_obs_hears_every_agent_in_range_whatever_the_cap(n_agents: int) -> None:
    """``filter_obs`` (and ``SafePolicy``) filter against every active agent within the
    pruning radius, as a robot hears them: with a neighbour cap the commands are those of the
    uncapped radius graph (bit for bit), not those of the policy's capped graph; without a
    cap the observation's own graph, which gives those same commands."""
    from lgtc.control.cbf import radius_lists
    from lgtc.env.graph import pairwise_dist

    for cap in (None, 2):
        cfg = EnvConfig(n_agents=n_agents, n_consumers=4, assign_solver="auto",
                        comm_max_neighbors=cap, event_kinds=())  # fmt: skip
        env = ResourceEnv(cfg, batch_size=2, seed=3)
        obs = env.observe()
        obs.active[1, :5] = False  # inactive agents are nobody's neighbours
        heur = NearestDemandHeuristic(cfg)
        cbf = CBFFilter(CBFConfig.from_env(cfg))
        for _ in range(15):  # the team converges on the consumers: crowds
            u_ref = heur(env, obs)
            u = cbf.filter_obs(obs, u_ref, cap)
            d = pairwise_dist(obs.agent_pos, obs.agent_pos)
            full = cbf.filter(obs.agent_pos, u_ref, (d < cfg.comm_radius).to(d.dtype), obs.active)
            assert torch.equal(u, full)
            if cap is None:
                assert torch.equal(u, cbf.filter(obs.agent_pos, u_ref, obs.S, obs.active))
            assert torch.equal(SafePolicy(heur, cbf)(env, obs), u)
            obs = env.step(u)[0]
        if cap is not None:  # the policy's capped graph drops agents that constrain the filter
            capped = cbf.filter(obs.agent_pos, u_ref, obs.S, obs.active)
            assert not torch.equal(capped, cbf.filter_obs(obs, u_ref, cap))
    # the lists themselves: the dense rule, in increasing j, padded with j = i
    pos = torch.rand(2, 300, 2, generator=torch.Generator().manual_seed(0)) * 2 - 1
    act = torch.rand(2, 300, generator=torch.Generator().manual_seed(1)) > 0.2
    lists = radius_lists(pos, act, 0.2)
    adj = torch.zeros(2, 300, 300, dtype=torch.bool)
    adj.scatter_(2, lists.idx, lists.mask)
    d = pairwise_dist(pos, pos)
    want = (d < 0.2) & act.unsqueeze(1) & act.unsqueeze(2) & ~torch.eye(300, dtype=torch.bool)
    assert torch.equal(adj, want)
    own = torch.arange(300).view(1, 300, 1).expand_as(lists.idx)
    assert torch.equal(lists.idx[~lists.mask], own[~lists.mask])  # padding: j = i
    real = lists.idx.masked_fill(~lists.mask, 10**6)  # the neighbours first, j ascending
    assert bool(((real[..., 1:] > real[..., :-1]) | ~lists.mask[..., 1:]).all())
