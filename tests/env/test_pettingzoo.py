"""The PettingZoo ParallelEnv wrapper: official API / seed tests, spaces, and fidelity."""

from __future__ import annotations

import numpy as np
import pytest
import torch

pytest.importorskip("pettingzoo", reason="the PettingZoo wrapper needs the lgtc[pettingzoo] extra")

from pettingzoo.test import parallel_api_test, parallel_seed_test

from lgtc.env import EnvConfig, flatten_obs
from lgtc.env.pettingzoo import ResourceParallelEnv, team_obs
from lgtc.env.rewards import TERMS

SHORT = EnvConfig(max_steps=30)


def test_parallel_api_runs_to_truncation():
    env = ResourceParallelEnv(SHORT)
    parallel_api_test(env, num_cycles=SHORT.max_steps + 5)
    assert env.agents == []  # truncated at max_steps


def test_parallel_api_discharging_removes_disabled_agents():
    cfg = EnvConfig(max_steps=40, discharging=True, drain_events=((5, 0), (12, 6), (20, 3)))
    env = ResourceParallelEnv(cfg)
    parallel_api_test(env, num_cycles=cfg.max_steps + 5)
    # Which agents carry a persistent kind (only those can be drained and disabled).
    env.reset(seed=3)
    pers = np.asarray(cfg.kind_modes) == 1
    carries = (env.env.supply0[0].numpy()[:, pers] > 0).any(-1)
    seen_term: dict[str, int] = {}
    t = 0
    while env.agents:
        acts = {a: np.zeros(cfg.dim, dtype=np.float32) for a in env.agents}
        _, _, term, trunc, info = env.step(acts)
        t += 1
        for a, done in term.items():
            if done:
                seen_term[a] = t
                assert not trunc[a] and not info[a]["active"] and a not in env.agents
    # Seed 3: agents 0 and 6 carry a persistent kind, agent 3 does not (not disabled).
    assert carries[0] and carries[6] and not carries[3]
    assert seen_term == {"agent_0": 6, "agent_6": 13}  # drained at step index 5 / 12


def test_parallel_seed_test():
    parallel_seed_test(lambda: ResourceParallelEnv(SHORT), num_cycles=SHORT.max_steps)


def test_reset_same_seed_same_episode():
    a, b = ResourceParallelEnv(SHORT), ResourceParallelEnv(SHORT)
    oa, _ = a.reset(seed=5)
    ob, _ = b.reset(seed=5)
    oc, _ = ResourceParallelEnv(SHORT).reset(seed=6)
    assert all(np.array_equal(oa[k], ob[k]) for k in oa)
    assert not all(np.array_equal(oa[k], oc[k]) for k in oa)


def test_observations_lie_in_their_space_and_match_env_tensors():
    cfg = EnvConfig(max_steps=60, consumer_radius_max=0.25)
    env = ResourceParallelEnv(cfg)
    obs, _ = env.reset(seed=1)
    rng = np.random.default_rng(0)
    space = env.observation_space("agent_0")
    assert space.shape == (cfg.obs_dim + cfg.n_agents,) and space.dtype == np.float32
    steps = 0
    while env.agents:
        team = env.env.observe()
        flat, S = flatten_obs(team)[0].numpy(), team.S[0].numpy()
        for a, o in obs.items():
            i = int(a.split("_")[1])
            assert o.dtype == np.float32 and o.shape == (cfg.obs_dim + cfg.n_agents,)
            assert env.observation_space(a).contains(o), (a, o)
            np.testing.assert_array_equal(o[: cfg.obs_dim], flat[i])
            np.testing.assert_array_equal(o[cfg.obs_dim :], S[i])  # the agent's neighbours
            # Layout spot checks against the raw tensors.
            np.testing.assert_array_equal(o[: cfg.dim], env.env.pos[0, i].numpy())
            modes = o[cfg.obs_dim - cfg.n_kinds : cfg.obs_dim]
            np.testing.assert_array_equal(modes, np.asarray(cfg.kind_modes, np.float32))
        assert env.state_space.contains(env.state())
        acts = {a: rng.uniform(-2, 2, cfg.dim).astype(np.float32) for a in env.agents}
        obs, rew, term, trunc, info = env.step(acts)
        steps += 1
        for a in rew:
            assert not term[a]
            assert rew[a] == pytest.approx(sum(info[a][k] for k in TERMS), abs=1e-5)
    assert steps == cfg.max_steps and all(trunc.values())


def test_space_bounds_are_exact_per_component():
    cfg = EnvConfig(
        n_agents=5, n_consumers=2, n_kinds=2, supply_range=(0.2, 0.7), demand_range=(0.5, 1.5)
    )
    box = ResourceParallelEnv(cfg).observation_space("agent_0")
    # [p(2), so(2), (d(2), de(2), R(1)) x 2, mode(2), S_i (5)]
    lo = [-1, -1, 0, 0] + [-1, -1, 0, 0, 0.15] * 2 + [0, 0] + [0] * 5
    hi = [1, 1, 0.7, 0.7] + [1, 1, 1.5, 1.5, 0.15] * 2 + [1, 1] + [1] * 5
    np.testing.assert_allclose(box.low, lo, rtol=1e-6)
    np.testing.assert_allclose(box.high, hi, rtol=1e-6)


def test_actions_are_clipped_radially_and_nan_raises():
    cfg = EnvConfig(max_steps=5)
    env = ResourceParallelEnv(cfg)
    env.reset(seed=0)
    p0 = env.env.pos[0].clone()
    acts = {a: np.zeros(2, np.float32) for a in env.agents}
    acts["agent_0"] = np.array([3.0, 4.0], np.float32)  # |u| = 5 -> (0.6, 0.8) * v_max
    env.step(acts)
    moved = (env.env.pos[0, 0] - p0[0]).numpy()
    raw = p0[0].numpy() + cfg.dt * np.array([0.6, 0.8]) * cfg.v_max
    if np.all(np.abs(raw) < 1):
        np.testing.assert_allclose(moved, cfg.dt * np.array([0.6, 0.8]), atol=1e-6)
    acts["agent_0"] = np.array([np.nan, 0.0], np.float32)
    with pytest.raises(ValueError, match="not finite"):
        env.step(acts)
    with pytest.raises(ValueError, match="no action"):
        env.step({"agent_0": np.zeros(2)})
    with pytest.raises(ValueError, match="not live"):
        env.step({**acts, "agent_0": np.zeros(2), "agent_99": np.zeros(2)})


def test_step_after_truncation_raises_and_render():
    env = ResourceParallelEnv(EnvConfig(max_steps=2), render_mode="rgb_array")
    env.reset(seed=0)
    frame = env.render()
    assert frame.ndim == 3 and frame.shape[2] == 3 and frame.dtype == np.uint8
    for _ in range(2):
        env.step({a: np.zeros(2) for a in env.agents})
    assert env.agents == []
    with pytest.raises(RuntimeError, match="reset"):
        env.step({})
    with pytest.raises(ValueError, match="render_mode"):
        ResourceParallelEnv(render_mode="human")


def test_float32_env_matches_torch_rollout():
    """The wrapper is a thin view: same rewards as driving ResourceEnv directly."""
    from lgtc.env import ResourceEnv

    cfg = EnvConfig(max_steps=20)
    pz, raw = ResourceParallelEnv(cfg), ResourceEnv(cfg, batch_size=1)
    pz.reset(seed=9)
    raw.reset(seed=9)
    gen = torch.Generator().manual_seed(0)
    for _ in range(cfg.max_steps):
        u = torch.rand(1, cfg.n_agents, cfg.dim, generator=gen) * 1.2 - 0.6
        _, r_pz, *_ = pz.step({a: u[0, i].numpy() for i, a in enumerate(pz.possible_agents)})
        _, r, *_ = raw.step(u)
        assert [r_pz[a] for a in pz.possible_agents] == pytest.approx(r[0].tolist(), abs=1e-6)


def test_reset_infos_have_the_keys_of_step_infos():
    env = ResourceParallelEnv(EnvConfig(max_steps=5))
    _, info0 = env.reset(seed=2)
    _, _, _, _, info1 = env.step({a: np.zeros(2) for a in env.agents})
    for a in env.possible_agents:
        assert set(info0[a]) == set(info1[a])
        assert all(type(info0[a][k]) is type(info1[a][k]) for k in info1[a])
        assert all(info0[a][k] == 0.0 for k in TERMS)


def test_the_papers_policy_runs_from_the_agents_observations():
    """``team_obs`` of the PettingZoo observations is the env's own ``Obs``: the LGTC policy
    acts on it exactly as it does on the batched env (neighbours included)."""
    from lgtc.env import ResourceEnv
    from lgtc.eval.policy import NetPolicy
    from lgtc.models import LGTCNet, ModelConfig

    cfg = EnvConfig(n_agents=6, n_consumers=3, max_steps=8, comm_radius=0.6)
    net = LGTCNet(ModelConfig(feat_dim=8, state_dim=8, encoder_hidden=8, hidden=(16,)))
    pz, raw = ResourceParallelEnv(cfg), ResourceEnv(cfg, batch_size=1)
    obs, _ = pz.reset(seed=4)
    o_raw = raw.reset(seed=4)
    pol_pz, pol_raw = NetPolicy(net), NetPolicy(net)
    links = []
    for _ in range(cfg.max_steps):
        team = team_obs(cfg, obs)
        for f in ("agent_pos", "agent_supply", "consumer_pos", "consumer_demand", "S", "active"):
            torch.testing.assert_close(getattr(team, f), getattr(o_raw, f), rtol=0, atol=0)
        links.append(float((team.S > 0).float().mean()))
        u_pz, u_raw = pol_pz(raw, team), pol_raw(raw, o_raw)
        torch.testing.assert_close(u_pz, u_raw, rtol=0, atol=0)
        obs, *_ = pz.step({a: u_pz[0, i].numpy() for i, a in enumerate(pz.possible_agents)})
        o_raw, *_ = raw.step(u_raw)
    assert int(raw.steps[0]) == cfg.max_steps
    assert min(links) > 0 and max(links) < 1  # some agents are neighbours, not all
    with pytest.raises(ValueError, match="empty"):
        team_obs(cfg, {})


def test_a_huge_action_moves_an_agent_at_v_max():
    env = ResourceParallelEnv(EnvConfig(max_steps=5))
    env.reset(seed=0)
    env.env.pos[0, 0] = torch.tensor([0.0, 0.0])
    acts = {a: np.zeros(2) for a in env.agents}
    acts["agent_0"] = np.array([1e20, 0.0])
    env.step(acts)
    torch.testing.assert_close(env.env.pos[0, 0], torch.tensor([env.cfg.dt * env.cfg.v_max, 0.0]))
